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


# a noise-textured box seen by a skewed camera, for the faces tests
A_BOX = np.array([[800.0, 2.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
BOX_SIZE = (640, 480)


def box_turn(n: int, start_deg: float, end_deg: float):
    """(box, poses, images): ``n`` views of a turn round the box (sim.render_box.turn_poses),
    rendered with A_BOX, noise σ = 1 grey level, seeds 100 + k."""
    from uvs_cli.sim.render_box import Box, noise_textures, render_box, turn_poses

    box = Box(textures=noise_textures())
    poses = turn_poses(n, start_deg, end_deg, box=box)
    images = [render_box(box, A_BOX, R, t, BOX_SIZE, 1.0, np.random.default_rng(100 + k), 2)
              for k, (R, t) in enumerate(poses)]
    return box, poses, images
