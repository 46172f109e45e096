"""Shared scene of the kind: points tests: the textured cube of sim.render_box at 320×240 through
a skewed A, a smooth camera motion, and a target file written from the first frame's true pixels
with a 'click' error of up to 1 px (so re-centring is exercised)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from uvs_cli.sim.render_box import (Box, orbit_poses, point_depths, project_points,
                                    reference_target_dict, render_box)
from uvs_cli.vision.target import load_target

SIZE = (320, 240)
A = np.array([[400.0, 2.0, 160.0], [0.0, 390.0, 120.0], [0.0, 0.0, 1.0]])
BOX = Box()
NOISE = 1.0


def poses(n: int):
    return orbit_poses(n, sweep_deg=12, rise=0.05, approach=0.1)


@dataclass
class Scene:
    poses: list
    target_path: Path

    def target(self):
        return load_target(self.target_path)

    def truth(self, k: int, names) -> np.ndarray:
        return project_points(BOX, list(names), A, *self.poses[k])

    def depths(self, k: int, names) -> np.ndarray:
        return point_depths(BOX, list(names), *self.poses[k])

    def render(self, k: int, rng, occluders=()) -> np.ndarray:
        return render_box(BOX, A, *self.poses[k], SIZE, NOISE, rng, supersample=3, occluders=occluders)


def make_scene(tmp: Path, n: int, families: list[str] | None = None, name: str = "box.yaml",
               frame_index: int = 0, frame: str | float = "first") -> Scene:
    ps = poses(n)
    d = reference_target_dict(BOX, A, *ps[frame_index], click_error_px=1.0,
                              rng=np.random.default_rng(7), families=families, frame=frame)
    p = Path(tmp) / name
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return Scene(ps, p)


def rot_error_deg(rbar: np.ndarray, R_true: np.ndarray) -> float:
    """Angle between the SO(3) projection of A⁻¹ R̄ A and the true R."""
    from uvs_testing import rotation_error_deg

    return rotation_error_deg(rbar, R_true, A)
