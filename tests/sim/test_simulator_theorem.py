"""Theorem 1 on rendered images (issue 6, "Must show").

Five seeds, each with a random true A inside the config's bounds (skew included) and a random
start 15–30° and 0.1–0.2 m from the desired pose, σ = 1 image noise, the approach config's gains
(which satisfy (31)) and duration (10 s at 10 Hz). The controller sees only images.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from uvs_cli.config import load_config
from uvs_cli.sim.study import theorem1_run
from uvs_cli.workers import forkserver_context

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "fixtures" / "configs" / "approach.yaml"
SEEDS = (0, 1, 2, 3, 4)
# the default: the camera learned from the desired image and the frames so far (approach.yaml
# pins per-frame only so that its shipped recording stays what it was simulated with)
CALIBRATION = "causal"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("theorem1")
    with ProcessPoolExecutor(2, mp_context=forkserver_context()) as ex:
        n = len(SEEDS)
        return list(ex.map(theorem1_run, SEEDS, [str(CONFIG)] * n, [str(out)] * n, [False] * n,
                           [False] * n, [CALIBRATION] * n))


def _within_bounds(A: np.ndarray, cfg) -> bool:
    b = cfg.bounds
    return (b.a11[0] < A[0, 0] < b.a11[1] and b.a22[0] < A[1, 1] < b.a22[1]
            and abs(A[0, 1]) < b.a12_max and abs(A[0, 2]) < b.a13_max and abs(A[1, 2]) < b.a23_max)


@pytest.mark.slow
def test_theorem1_regulates_the_true_pose(runs):
    cfg = load_config(CONFIG)
    assert cfg.simulation.camera.noise == 1.0 and cfg.gains.safe
    table = []
    for r in runs:
        A = np.array(r.A)
        assert _within_bounds(A, cfg) and A[0, 1] != 0  # skew included
        assert 15 <= r.start_angle_deg <= 30 and 0.1 <= r.start_distance_m <= 0.2
        table.append(f"seed {r.seed}: start {r.start_angle_deg:.1f}° {r.start_distance_m * 1000:.0f} mm -> "
                     f"final {r.final_angle_deg:.3f}° {r.final_distance_m * 1000:.2f} mm")
    print("\n".join(table))
    for r in runs:
        assert r.valid == r.frames, f"seed {r.seed}: {r.frames - r.valid} invalid frames"
        assert r.final_angle_deg <= 0.2, table[r.seed]
        assert r.final_distance_m <= 0.003, table[r.seed]


@pytest.mark.slow
def test_errors_decrease_to_the_noise_floor(runs):
    """‖e‖ and ‖q̄_v‖ fall steadily (their 1-s envelope decreases second after second during the
    approach) and then stay at the noise floor: over the last 3 s, below 0.5 (pixels and -ln α
    mixed, SPEC §2) and 2e-3 (≈ 0.23°), and under 2 % of the first second's."""
    n = 10  # frames per second at 10 Hz
    for r in runs:
        e, q = np.asarray(r.e_norm), np.asarray(r.qv_norm)
        env_e = np.array([np.max(e[k:k + n]) for k in range(0, len(e) - 1, n)])
        env_q = np.array([np.max(q[k:k + n]) for k in range(0, len(q) - 1, n)])
        assert np.all(np.diff(env_e[:4]) < 0) and np.all(np.diff(env_q[:4]) < 0), (r.seed, env_e, env_q)
        tail_e, tail_q = np.max(e[-3 * n:]), np.max(q[-3 * n:])
        assert tail_e < 0.5 and tail_e < 0.02 * env_e[0], (r.seed, tail_e, env_e[0])
        assert tail_q < 2e-3 and tail_q < 0.02 * env_q[0], (r.seed, tail_q, env_q[0])
