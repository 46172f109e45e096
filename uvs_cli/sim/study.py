"""Theorem 1 on rendered images: one closed-loop run per seed with a random true A and start pose.

Used by tests/sim/test_simulator_theorem.py and bench/bench_theorem1.py. Each run is a plain
function of picklable arguments so seeds can run in parallel processes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uvs_cli.sim.scenario import pose_errors, random_intrinsics, random_start

__all__ = ["TheoremRun", "theorem1_run", "norms_from_log", "approach_run"]

# what the desired camera looks at in the approach scene (SPEC §5 example `desired.look_at`)
AIM = np.array([0.08, 0.0, 0.08])


@dataclass
class TheoremRun:
    seed: int
    A: list[list[float]]
    start_angle_deg: float
    start_distance_m: float
    final_angle_deg: float         # from /sim/camera_pose of the last frame
    final_distance_m: float
    frames: int
    valid: int
    e_norm: list[float]            # ‖e‖ per frame (NaN when invalid)
    qv_norm: list[float]           # ‖q̄_v‖ per frame
    log: str


def norms_from_log(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(valid, ‖e‖, ‖q̄_v‖) per frame of /uvs/state."""
    from uvs_cli.logs.readback import read_derived

    st = read_derived(Path(path))["/uvs/state"]
    valid = np.array([bool(s["valid"]) for s in st])
    e = np.array([np.linalg.norm(s["e"]) if s["valid"] else np.nan for s in st])
    q = np.array([np.linalg.norm(s["qv"]) if s["valid"] else np.nan for s in st])
    return valid, e, q


def theorem1_run(seed: int, config_path: str, out_dir: str, allow_unsafe_gains: bool = False,
                 compressed: bool = False, calibration: str | None = None) -> TheoremRun:
    """Simulate the config's scene with a random A (skew included) and a random start 15–30°
    and 0.1–0.2 m from the desired pose, σ from the config, for its duration; ``calibration``
    overrides the config's (where the camera matrix measuring R̄ comes from)."""
    from uvs_cli.config import load_config
    from uvs_cli.sim.simulator import read_camera_poses, rig_visible, run_simulation, setup_from_config

    cfg = load_config(config_path, allow_unsafe_gains=allow_unsafe_gains)
    if calibration is not None:
        cfg = dataclasses.replace(cfg, calibration=calibration)
    setup = setup_from_config(cfg)
    rng = np.random.default_rng(10_000 + seed)
    A = random_intrinsics(rng, setup.size)
    setup = dataclasses.replace(setup, A=A)
    start = random_start(rng, setup.desired, AIM, lambda pose: rig_visible(setup, pose, 20.0))
    setup = dataclasses.replace(setup, start=start)
    from uvs_cli.sim.scenario import relative_pose

    a0, d0 = pose_errors(*relative_pose(start, setup.desired))
    out = Path(out_dir) / f"theorem1_seed{seed}.mcap"
    summary = run_simulation(setup, cfg, out, seed=seed, compressed=compressed)
    _, R_dc, c = read_camera_poses(out)
    a1, d1 = pose_errors(R_dc[-1].T, -R_dc[-1].T @ c[-1])
    valid, e, q = norms_from_log(out)
    return TheoremRun(seed=seed, A=A.tolist(), start_angle_deg=a0, start_distance_m=d0,
                      final_angle_deg=a1, final_distance_m=d1, frames=summary.frames,
                      valid=int(valid.sum()), e_norm=e.tolist(), qv_norm=q.tolist(), log=str(out))


def approach_run(config_path: str, out: str, allow_unsafe_gains: bool = False,
                 seed: int = 0) -> tuple[float, float, int, int]:
    """The config's own scene (its true A, start and desired poses): final (angle °, distance m)
    from /sim/camera_pose, and (valid, frames)."""
    from uvs_cli.config import load_config
    from uvs_cli.sim.simulator import read_camera_poses, run_simulation, setup_from_config

    cfg = load_config(config_path, allow_unsafe_gains=allow_unsafe_gains)
    summary = run_simulation(setup_from_config(cfg), cfg, Path(out), seed=seed)
    _, R_dc, c = read_camera_poses(Path(out))
    a, d = pose_errors(R_dc[-1].T, -R_dc[-1].T @ c[-1])
    return a, d, summary.valid, summary.frames
