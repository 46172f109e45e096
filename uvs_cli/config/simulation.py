"""The ``simulation:`` section of a configuration (uvs simulate): camera, rig, poses, faults."""

from __future__ import annotations

from typing import Any

import numpy as np

from uvs_cli.config.fields import Ctx, integer, mapping, nonneg, number, optional, positive, require, string, vector
from uvs_cli.config.records import CameraPoseSpec, RigPlacement, SimCamera, SimFaults, SimulationConfig

def _intrinsics(ctx: Ctx, key: str, raw: Any) -> np.ndarray:
    if not isinstance(raw, (list, tuple)) or len(raw) != 3:
        raise ctx.err(key, "must be a 3×3 matrix (a list of 3 rows)")
    A = np.array([vector(ctx, f"{key}[{i}]", row, 3) for i, row in enumerate(raw)])
    if A[1, 0] != 0 or A[2, 0] != 0 or A[2, 1] != 0 or A[2, 2] != 1:
        raise ctx.err(key, "must be upper triangular with last row [0, 0, 1] (5)")
    if not (A[0, 0] > 0 and A[1, 1] > 0):
        raise ctx.err(key, "a11 and a22 must be > 0")
    return A


def _unit_axis(ctx: Ctx, key: str, raw: Any) -> np.ndarray:
    v = vector(ctx, key, raw, 3)
    n = float(np.linalg.norm(v))
    if abs(n - 1.0) > 0.01:
        raise ctx.err(key, f"must be a unit vector (norm {n:.4g})")
    return v / n


def _rig(ctx: Ctx, raw: Any) -> dict[str, RigPlacement]:
    key = "simulation.rig"
    if not isinstance(raw, dict) or not raw:
        raise ctx.err(key, "must map every board name of the target to {center, x_axis, y_axis}")
    out = {}
    for name, placement in raw.items():
        k = f"{key}.{name}"
        m = mapping(ctx, k, placement, ("center", "x_axis", "y_axis"))
        center = vector(ctx, f"{k}.center", require(ctx, k, m, "center"), 3)
        x = _unit_axis(ctx, f"{k}.x_axis", require(ctx, k, m, "x_axis"))
        y = _unit_axis(ctx, f"{k}.y_axis", require(ctx, k, m, "y_axis"))
        if abs(float(x @ y)) > 0.01:
            raise ctx.err(f"{k}.y_axis", f"must be orthogonal to x_axis (x·y = {float(x @ y):.4g})")
        y = y - (x @ y) * x  # exact orthonormal frame from the rounded numbers people write
        out[str(name)] = RigPlacement(center=center, x_axis=x, y_axis=y / np.linalg.norm(y))
    return out


def _camera_pose(ctx: Ctx, key: str, raw: Any) -> CameraPoseSpec:
    m = mapping(ctx, key, raw, ("eye", "look_at", "roll"))
    eye = vector(ctx, f"{key}.eye", require(ctx, key, m, "eye"), 3)
    look_at = vector(ctx, f"{key}.look_at", require(ctx, key, m, "look_at"), 3)
    z = look_at - eye
    if np.linalg.norm(z) < 1e-9:
        raise ctx.err(f"{key}.look_at", "must differ from eye")
    if np.linalg.norm(np.cross(z / np.linalg.norm(z), [0.0, 0.0, 1.0])) < 1e-6:
        raise ctx.err(key, "view direction is vertical: x = unit(z × up) is undefined (up is world +z)")
    roll = number(ctx, f"{key}.roll", m.get("roll", 0.0))
    return CameraPoseSpec(eye=eye, look_at=look_at, roll=roll)


def _intervals(ctx: Ctx, key: str, raw: Any, width: int) -> tuple[tuple[float, ...], ...]:
    """A list of [t0, t1] (width 2) or [t0, t1, sigma] (width 3), 0 <= t0 < t1, sigma > 0."""
    if not isinstance(raw, (list, tuple)):
        raise ctx.err(key, f"must be a list of [t0, t1{', sigma' if width == 3 else ''}]")
    out = []
    for i, item in enumerate(raw):
        v = vector(ctx, f"{key}[{i}]", item, width)
        if not 0 <= v[0] < v[1]:
            raise ctx.err(f"{key}[{i}]", f"needs 0 <= t0 < t1, got [{v[0]:g}, {v[1]:g}]")
        if width == 3 and not v[2] > 0:
            raise ctx.err(f"{key}[{i}]", f"sigma must be > 0, got {v[2]:g}")
        out.append(tuple(float(x) for x in v))
    return tuple(out)


def _faults(ctx: Ctx, raw: Any) -> SimFaults:
    key = "simulation.faults"
    m = mapping(ctx, key, raw, ("gaps", "blur", "corrupt"))
    corrupt = m.get("corrupt", [])
    if not isinstance(corrupt, (list, tuple)):
        raise ctx.err(f"{key}.corrupt", "must be a list of times (s)")
    return SimFaults(
        gaps=_intervals(ctx, f"{key}.gaps", m.get("gaps", []), 2),  # type: ignore[arg-type]
        blur=_intervals(ctx, f"{key}.blur", m.get("blur", []), 3),  # type: ignore[arg-type]
        corrupt=tuple(nonneg(ctx, f"{key}.corrupt[{i}]", t) for i, t in enumerate(corrupt)),
    )


def read_simulation(ctx: Ctx, raw: Any) -> SimulationConfig | None:
    if raw is None:
        return None
    key = "simulation"
    m = mapping(ctx, key, raw, ("camera", "rig", "start", "desired", "rate", "duration", "seed",
                                 "faults", "image_format"))  # fmt: skip
    cam = mapping(ctx, f"{key}.camera", require(ctx, key, m, "camera"), ("intrinsics", "size", "noise"))
    size_raw = require(ctx, f"{key}.camera", cam, "size")
    if not isinstance(size_raw, (list, tuple)) or len(size_raw) != 2:
        raise ctx.err(f"{key}.camera.size", "must be [width, height]")
    size = tuple(integer(ctx, f"{key}.camera.size[{i}]", v) for i, v in enumerate(size_raw))
    if min(size) <= 0:
        raise ctx.err(f"{key}.camera.size", f"must be positive, got {list(size)}")
    camera = SimCamera(
        intrinsics=_intrinsics(ctx, f"{key}.camera.intrinsics", require(ctx, f"{key}.camera", cam, "intrinsics")),
        size=(size[0], size[1]),
        noise=nonneg(ctx, f"{key}.camera.noise", cam.get("noise", 0.0)),
    )
    seed = m.get("seed")
    if seed is not None:
        seed = integer(ctx, f"{key}.seed", seed)
        if seed < 0:
            raise ctx.err(f"{key}.seed", f"must be >= 0, got {seed}")
    return SimulationConfig(
        camera=camera,
        rig=_rig(ctx, require(ctx, key, m, "rig")),
        start=_camera_pose(ctx, f"{key}.start", require(ctx, key, m, "start")),
        desired=_camera_pose(ctx, f"{key}.desired", require(ctx, key, m, "desired")),
        rate=positive(ctx, f"{key}.rate", require(ctx, key, m, "rate")),
        duration=positive(ctx, f"{key}.duration", require(ctx, key, m, "duration")),
        seed=seed,
        faults=_faults(ctx, optional(m, "faults")),
        image_format=_image_format(ctx, m.get("image_format", "png")),
    )


def _image_format(ctx: Ctx, raw: Any) -> str:
    s = string(ctx, "simulation.image_format", raw)
    if s not in ("png", "jpeg"):
        raise ctx.err("simulation.image_format", f"must be png or jpeg, got {s!r}")
    return s
