"""Shared scene for the vision tests: the reference rig seen by a skewed camera."""

from pathlib import Path

import numpy as np
import pytest

from uvs_cli.sim.render import look_at, reference_placements
from uvs_cli.vision.target import load_target

ROOT = Path(__file__).resolve().parents[2]
TARGET = ROOT / "fixtures" / "targets" / "two_face_charuco.yaml"
# non-zero skew a12 on purpose: nothing may assume a rectangular pixel grid
A_SKEW = np.array([[800.0, 6.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="session")
def target():
    return load_target(TARGET)


@pytest.fixture(scope="session")
def rig():
    return reference_placements()


@pytest.fixture(scope="session")
def poses():
    """(R_cur, t_cur), (R_des, t_des): the SPEC §5 start and desired cameras."""
    return look_at([0.75, 0.18, 0.55], [0.05, 0.03, 0.10]), look_at([0.62, 0.0, 0.62], [0.08, 0.0, 0.08])
