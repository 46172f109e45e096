"""The comparison study: COMPARE.yaml -> independent closed-loop runs -> one CSV row per run.

A run is one (controller, calibration error, start pose, seed). Each run simulates the camera
from its start pose towards the desired pose: every 1/rate seconds the rig's corners are seen
(``features: exact``: the 3-D corners projected with the true A plus Gaussian pixel noise, corners
outside the image or behind the camera unseen; ``features: rendered``: the rig rendered with
sim.render.render_rig and detected with vision.detect_corners), the controller returns (v_c, ω_c)
and the true pose moves by se3.integrate_pose over the frame period (SPEC §1).

The seed fixes the direction of the calibration error (signs of the focal errors, direction of the
principal-point shift, sign of the skew), which the level then scales, and the pixel/image noise;
the same seed gives every controller the same Â and the same noise, so they are compared in pairs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..errors import ConfigError, first_key
from .rig import BoardModel, RigModel, look_at, project

__all__ = [
    "CalibrationError",
    "ControllerSpec",
    "Study",
    "Case",
    "RunResult",
    "load_study",
    "perturbed_intrinsics",
    "cases",
    "run_case",
    "CSV_COLUMNS",
]

CONTROLLER_TYPES = ("uncalibrated", "pbvs", "2.5d", "ibvs")
_CONTROLLER_KEYS = {
    "uncalibrated": ("phi0", "bounds", "gains", "feature_index", "max_gap"),
    "pbvs": ("goal", "lambda_v", "lambda_w"),
    "2.5d": ("feature_index", "lambda_v", "lambda_w"),
    "ibvs": ("lambda", "interaction"),
}


@dataclass(frozen=True)
class CalibrationError:
    """Magnitudes of the error in Â: relative focal error, principal-point shift (px), skew error (px)."""

    name: str
    focal: float
    principal_point: float
    skew: float


@dataclass(frozen=True)
class ControllerSpec:
    name: str
    type: str
    params: dict


@dataclass(frozen=True)
class Pose:
    """A camera by SPEC §5 eye/look_at, then rolled by ``roll_deg`` about its own optical axis."""

    eye: np.ndarray
    look_at: np.ndarray
    roll_deg: float = 0.0

    def world(self) -> tuple[np.ndarray, np.ndarray]:
        R, t = look_at(self.eye, self.look_at)
        c, s = np.cos(np.radians(self.roll_deg)), np.sin(np.radians(self.roll_deg))
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return Rz.T @ R, Rz.T @ t


@dataclass(frozen=True)
class Study:
    path: Path
    features: str
    A: np.ndarray
    size: tuple[int, int]
    pixel_noise: float
    image_noise: float
    rig: RigModel
    desired: Pose
    starts: tuple[Pose, ...]
    rate: float
    duration: float
    controllers: tuple[ControllerSpec, ...]
    calibration_errors: tuple[CalibrationError, ...]
    seeds: tuple[int, ...]
    rotation_tol_deg: float
    translation_tol_mm: float
    trajectory_case: tuple[int, int, int]  # (calibration index, start index, seed)
    target: Path | None = None


@dataclass(frozen=True)
class Case:
    index: int
    controller: int
    calibration: int
    start: int
    seed: int


@dataclass
class RunResult:
    row: dict
    t: np.ndarray = field(repr=False)  # (K,)
    rot_deg: np.ndarray = field(repr=False)  # (K,)
    trans_m: np.ndarray = field(repr=False)  # (K,)
    points: np.ndarray = field(repr=False)  # (K,4,2) true pixels of O_1..O_4


CSV_COLUMNS = (
    "controller", "calibration", "focal_err", "principal_point_err_px", "skew_err_px", "start", "seed",
    "converged", "diverged", "time_to_1pct_s", "final_rot_deg", "final_trans_mm",
    "initial_rot_deg", "initial_trans_mm", "max_excursion_px", "left_image", "invalid_frames",
)


# ----------------------------------------------------------------------------- config

class _Ctx:
    def __init__(self, path: Path) -> None:
        self.path = path

    def err(self, key: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.path}: {key}: {problem}")

    def get(self, m: Any, key: str, name: str, default: Any = ..., ) -> Any:
        if not isinstance(m, dict):
            raise self.err(key, "must be a mapping")
        if name not in m:
            if default is ...:
                raise self.err(f"{key}.{name}" if key else name, "missing")
            return default
        return m[name]

    def number(self, key: str, v: Any, positive: bool = False, nonneg: bool = False) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.err(key, f"must be a number, got {v!r}")
        if positive and not v > 0:
            raise self.err(key, f"must be > 0, got {v!r}")
        if nonneg and v < 0:
            raise self.err(key, f"must be >= 0, got {v!r}")
        return float(v)

    def vector(self, key: str, v: Any, n: int) -> np.ndarray:
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise self.err(key, f"must be a list of {n} numbers")
        return np.array([self.number(f"{key}[{i}]", x) for i, x in enumerate(v)])


def _unit(ctx: _Ctx, key: str, v: Any) -> np.ndarray:
    a = ctx.vector(key, v, 3)
    n = np.linalg.norm(a)
    if n < 1e-9:
        raise ctx.err(key, "must not be zero")
    return a / n


def _board(ctx: _Ctx, key: str, raw: Any) -> BoardModel:
    name = ctx.get(raw, key, "name")
    sq = ctx.get(raw, key, "squares")
    if not (isinstance(sq, list) and len(sq) == 2 and all(isinstance(s, int) and s >= 3 for s in sq)):
        raise ctx.err(f"{key}.squares", "must be two integers >= 3")
    x = _unit(ctx, f"{key}.x_axis", ctx.get(raw, key, "x_axis"))
    y = ctx.vector(f"{key}.y_axis", ctx.get(raw, key, "y_axis"), 3)
    y = y - x * (x @ y)  # same orthonormalisation as sim.render.BoardPlacement
    if np.linalg.norm(y) < 1e-6:
        raise ctx.err(f"{key}.y_axis", "must not be parallel to x_axis")
    return BoardModel(str(name), (sq[0], sq[1]),
                      ctx.number(f"{key}.square_length", ctx.get(raw, key, "square_length"), positive=True),
                      ctx.vector(f"{key}.center", ctx.get(raw, key, "center"), 3), x, y / np.linalg.norm(y))


def _rig(ctx: _Ctx, raw: Any) -> RigModel:
    boards_raw = ctx.get(raw, "rig", "boards")
    if not isinstance(boards_raw, list) or len(boards_raw) < 2:
        raise ctx.err("rig.boards", "must list at least two boards (four vanishing points)")
    boards = tuple(_board(ctx, f"rig.boards[{i}]", b) for i, b in enumerate(boards_raw))
    cop = ctx.get(raw, "rig", "coplanar_points")
    names = [b.name for b in boards]
    bname = ctx.get(cop, "rig.coplanar_points", "board")
    if bname not in names:
        raise ctx.err("rig.coplanar_points.board", f"no board named {bname!r} (boards: {', '.join(names)})")
    bi = names.index(bname)
    ids = ctx.get(cop, "rig.coplanar_points", "corner_ids")
    if not (isinstance(ids, list) and len(ids) == 4 and all(isinstance(i, int) and 0 <= i < boards[bi].n_corners for i in ids)):
        raise ctx.err("rig.coplanar_points.corner_ids", f"must be four corner ids in 0..{boards[bi].n_corners - 1}")
    return RigModel(boards, bi, tuple(ids))


def _pose(ctx: _Ctx, key: str, raw: Any) -> Pose:
    return Pose(ctx.vector(f"{key}.eye", ctx.get(raw, key, "eye"), 3),
                ctx.vector(f"{key}.look_at", ctx.get(raw, key, "look_at"), 3),
                ctx.number(f"{key}.roll_deg", ctx.get(raw, key, "roll_deg", 0.0)))


def _controller(ctx: _Ctx, key: str, raw: Any) -> ControllerSpec:
    typ = ctx.get(raw, key, "type")
    if typ not in CONTROLLER_TYPES:
        raise ctx.err(f"{key}.type", f"must be one of {', '.join(CONTROLLER_TYPES)}, got {typ!r}")
    params = {k: v for k, v in raw.items() if k not in ("name", "type")}
    unknown = set(params) - set(_CONTROLLER_KEYS[typ])
    if unknown:
        raise ctx.err(f"{key}.{first_key(unknown)}", f"unknown key for a {typ} controller (allowed: {', '.join(_CONTROLLER_KEYS[typ])})")
    fi = params.get("feature_index", 1)
    if not (isinstance(fi, int) and not isinstance(fi, bool) and 1 <= fi <= 4):
        raise ctx.err(f"{key}.feature_index", "must be 1, 2, 3 or 4 (O_1..O_4)")
    if typ == "uncalibrated":
        from ..config import controller_gains

        controller_gains(ctx.get(raw, key, "bounds"), params.get("gains"), str(ctx.path), key)
        ctx.number(f"{key}.max_gap", params.get("max_gap", 0.5), positive=True)
        if params.get("phi0", "estimate") not in ("estimate", "zero"):
            raise ctx.err(f"{key}.phi0", "must be estimate or zero")
    if typ == "pbvs" and params.get("goal", "pose") not in ("pose", "image"):
        raise ctx.err(f"{key}.goal", "must be pose (the desired pose is given in 3-D) or image (taught by the desired image)")
    if typ == "ibvs" and params.get("interaction", "mean") not in ("desired", "current", "mean"):
        raise ctx.err(f"{key}.interaction", "must be desired, current or mean")
    for k in ("lambda", "lambda_v", "lambda_w"):
        if k in params:
            ctx.number(f"{key}.{k}", params[k], positive=True)
    return ControllerSpec(str(raw.get("name", typ)), typ, params)


STUDY_KEYS = ("features", "camera", "rig", "desired", "starts", "rate", "duration", "convergence",
              "controllers", "calibration_errors", "seeds", "trajectory_case", "target")


def load_study(path: Path) -> Study:
    """Parse and check COMPARE.yaml; ConfigError("compare.yaml: key: problem") on bad input."""
    path = Path(path)
    ctx = _Ctx(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: must be a YAML mapping")
    unknown = set(raw) - set(STUDY_KEYS)
    if unknown:  # a misspelt optional key would otherwise fall back to its default unnoticed
        raise ctx.err(first_key(unknown), f"unknown key (allowed: {', '.join(STUDY_KEYS)})")
    features = ctx.get(raw, "", "features", "exact")
    if features not in ("exact", "rendered"):
        raise ctx.err("features", f"must be exact or rendered, got {features!r}")
    cam = ctx.get(raw, "", "camera")
    A_raw = ctx.get(cam, "camera", "intrinsics")
    if not (isinstance(A_raw, list) and len(A_raw) == 3):
        raise ctx.err("camera.intrinsics", "must be a 3x3 matrix")
    A = np.array([ctx.vector(f"camera.intrinsics[{i}]", r, 3) for i, r in enumerate(A_raw)])
    if not (A[1, 0] == A[2, 0] == A[2, 1] == 0 and A[2, 2] == 1 and A[0, 0] > 0 and A[1, 1] > 0):
        raise ctx.err("camera.intrinsics", "must be upper triangular with a11, a22 > 0 and a33 = 1 (5)")
    size = ctx.vector("camera.size", ctx.get(cam, "camera", "size"), 2)
    ctrls = ctx.get(raw, "", "controllers")
    if not isinstance(ctrls, list) or not ctrls:
        raise ctx.err("controllers", "must be a non-empty list")
    controllers = tuple(_controller(ctx, f"controllers[{i}]", c) for i, c in enumerate(ctrls))
    if len({c.name for c in controllers}) != len(controllers):
        raise ctx.err("controllers", "names must be unique")
    cal_raw = ctx.get(raw, "", "calibration_errors")
    if not isinstance(cal_raw, list) or not cal_raw:
        raise ctx.err("calibration_errors", "must be a non-empty list")
    cals = []
    for i, c in enumerate(cal_raw):
        key = f"calibration_errors[{i}]"
        f = ctx.number(f"{key}.focal", ctx.get(c, key, "focal", 0.0), nonneg=True)
        pp = ctx.number(f"{key}.principal_point", ctx.get(c, key, "principal_point", 0.0), nonneg=True)
        sk = ctx.number(f"{key}.skew", ctx.get(c, key, "skew", 0.0), nonneg=True)
        if f >= 1:
            raise ctx.err(f"{key}.focal", "relative focal error must be < 1")
        cals.append(CalibrationError(str(c.get("name", f"f{f:.0%} c{pp:g}px s{sk:g}px")), f, pp, sk))
    seeds_raw = ctx.get(raw, "", "seeds", 1)
    if isinstance(seeds_raw, int) and not isinstance(seeds_raw, bool) and seeds_raw > 0:
        seeds = tuple(range(seeds_raw))
    elif isinstance(seeds_raw, list) and seeds_raw and all(isinstance(s, int) and s >= 0 for s in seeds_raw):
        seeds = tuple(seeds_raw)
    else:
        raise ctx.err("seeds", "must be a count > 0 or a list of non-negative integers")
    starts_raw = ctx.get(raw, "", "starts")
    if not isinstance(starts_raw, list) or not starts_raw:
        raise ctx.err("starts", "must be a non-empty list of {eye, look_at}")
    conv = ctx.get(raw, "", "convergence", {})
    traj = ctx.get(raw, "", "trajectory_case", {})
    tc = (ctx.get(traj, "trajectory_case", "calibration", len(cals) - 1),
          ctx.get(traj, "trajectory_case", "start", 0),
          ctx.get(traj, "trajectory_case", "seed", seeds[0]))
    if not (all(isinstance(v, int) for v in tc) and 0 <= tc[0] < len(cals) and 0 <= tc[1] < len(starts_raw)
            and tc[2] in seeds):
        raise ctx.err("trajectory_case", "calibration/start must index the lists and seed be one of seeds")
    target = ctx.get(raw, "", "target", None)
    if features == "rendered" and target is None:
        raise ctx.err("target", "features: rendered needs a target file to render and detect")
    study = Study(
        path=path, features=features, A=A, size=(int(size[0]), int(size[1])),
        pixel_noise=ctx.number("camera.pixel_noise", ctx.get(cam, "camera", "pixel_noise", 0.0), nonneg=True),
        image_noise=ctx.number("camera.noise", ctx.get(cam, "camera", "noise", 0.0), nonneg=True),
        rig=_rig(ctx, ctx.get(raw, "", "rig")),
        desired=_pose(ctx, "desired", ctx.get(raw, "", "desired")),
        starts=tuple(_pose(ctx, f"starts[{i}]", s) for i, s in enumerate(starts_raw)),
        rate=ctx.number("rate", ctx.get(raw, "", "rate", 30.0), positive=True),
        duration=ctx.number("duration", ctx.get(raw, "", "duration", 10.0), positive=True),
        controllers=controllers, calibration_errors=tuple(cals), seeds=seeds,
        rotation_tol_deg=ctx.number("convergence.rotation_deg", ctx.get(conv, "convergence", "rotation_deg", 1.0), positive=True),
        translation_tol_mm=ctx.number("convergence.translation_mm", ctx.get(conv, "convergence", "translation_mm", 10.0), positive=True),
        trajectory_case=tc,
        target=(path.parent / str(target)).resolve() if target is not None else None,
    )
    _check_views(study, ctx)
    if study.features == "rendered":
        _matching_target(study)
    return study


def _check_views(study: Study, ctx: _Ctx) -> None:
    """Every corner must be in front of and inside the image at the desired and start poses."""
    X = study.rig.points_world()
    w, h = study.size
    for key, pose in [("desired", study.desired)] + [(f"starts[{i}]", s) for i, s in enumerate(study.starts)]:
        try:
            R, t = pose.world()
        except (ValueError, FloatingPointError):
            raise ctx.err(key, "eye and look_at give no camera (viewing direction along world up?)") from None
        p, z = project(study.A, R, t, X)
        if np.any(z <= 0) or np.any((p < 0) | (p > [w - 1, h - 1])):
            raise ctx.err(key, "some rig corners are behind the camera or outside the image")


# ----------------------------------------------------------------------------- runs

def perturbed_intrinsics(A: np.ndarray, err: CalibrationError, seed: int) -> np.ndarray:
    """Â: focal terms scaled by (1 ± focal), principal point moved by ``principal_point`` px in a
    seeded direction, a12 moved by ± ``skew`` px. The direction depends on the seed only, so the
    levels of one seed lie on one ray and the trend with the level is not blurred by direction."""
    rng = np.random.default_rng([seed, 17])
    s1, s2, s3 = rng.choice([-1.0, 1.0], size=3)
    psi = rng.uniform(0.0, 2.0 * np.pi)
    A_hat = np.array(A, dtype=float)
    A_hat[0, 0] *= 1.0 + s1 * err.focal
    A_hat[1, 1] *= 1.0 + s2 * err.focal
    A_hat[0, 2] += err.principal_point * np.cos(psi)
    A_hat[1, 2] += err.principal_point * np.sin(psi)
    A_hat[0, 1] += s3 * err.skew
    return A_hat


def cases(study: Study) -> list[Case]:
    """Every (controller, calibration, start, seed), in CSV order."""
    out = []
    for ci in range(len(study.controllers)):
        for ki in range(len(study.calibration_errors)):
            for si in range(len(study.starts)):
                for seed in study.seeds:
                    out.append(Case(len(out), ci, ki, si, seed))
    return out


class _ExactCamera:
    """Corner pixels by projection with the true A, Gaussian pixel noise, unseen outside the image."""

    def __init__(self, study: Study, rng: np.random.Generator) -> None:
        self.A, self.size, self.sigma, self.rng = study.A, study.size, study.pixel_noise, rng
        self.X = study.rig.points_world()

    def corners(self, R_cam_world: np.ndarray, t_cam_world: np.ndarray) -> np.ndarray:
        p, z = project(self.A, R_cam_world, t_cam_world, self.X)
        if self.sigma > 0:
            p = p + self.rng.normal(0.0, self.sigma, p.shape)
        w, h = self.size
        lost = (z <= 0.01) | (p[:, 0] < 0) | (p[:, 0] > w - 1) | (p[:, 1] < 0) | (p[:, 1] > h - 1)
        p[lost] = np.nan
        return p


def _matching_target(study: Study):
    """The target file of a rendered study, checked against the rig's boards (names, squares, size)."""
    from ..vision.target import load_target

    target = load_target(study.target)
    names = [b.name for b in target.boards]
    for b in study.rig.boards:
        spec = target.boards[names.index(b.name)] if b.name in names else None
        if spec is None or tuple(spec.squares) != b.squares or abs(spec.square_length - b.square_length) > 1e-12:
            raise ConfigError(f"{study.path}: rig.boards: board {b.name!r} does not match the target file {study.target.name}")
    return target


class _RenderedCamera:
    """Corner pixels detected (vision.detect_corners) in the rig rendered by sim.render.render_rig."""

    def __init__(self, study: Study, rng: np.random.Generator) -> None:
        from ..sim.render import BoardPlacement

        self.target = _matching_target(study)
        self.study, self.rng = study, rng
        names = [b.name for b in self.target.boards]
        self.placements = {b.name: BoardPlacement(tuple(b.center), tuple(b.x_axis), tuple(b.y_axis)) for b in study.rig.boards}
        self.order = [names.index(b.name) for b in study.rig.boards]

    def corners(self, R_cam_world: np.ndarray, t_cam_world: np.ndarray) -> np.ndarray:
        from ..sim.render import render_rig
        from ..vision.detect import detect_corners

        gray = render_rig(self.target, self.placements, self.study.A, R_cam_world, t_cam_world,
                          self.study.size, self.study.image_noise, self.rng)
        fc = detect_corners(self.target, gray)
        out = []
        for bi, b in zip(self.order, self.study.rig.boards):
            p = np.full((b.n_corners, 2), np.nan)
            bc = fc.boards[bi]
            if len(bc.ids):
                p[np.asarray(bc.ids, int)] = bc.xy
            out.append(p)
        return np.vstack(out)


def _true_depths(study: Study) -> np.ndarray:
    """z_i* of every rig corner in the desired camera frame (the 'desired depth' baselines are given)."""
    R, t = study.desired.world()
    return (study.rig.points_world() @ R.T + t)[:, 2]


def build_controller(study: Study, spec: ControllerSpec, A_hat: np.ndarray, view_des):
    """The controller of ``spec`` with intrinsics estimate Â and the desired view."""
    from . import baselines as bl

    rig, p = study.rig, spec.params
    z_des = _true_depths(study)
    fi = int(p.get("feature_index", 1))
    if spec.type == "pbvs":
        R_d, t_d = study.desired.world()
        ctl = bl.PBVS(A_hat, rig, R_d, t_d, float(p.get("lambda_v", 1.0)), float(p.get("lambda_w", 1.0)))
        if p.get("goal", "pose") == "image":
            # teach by showing: the goal is the pose PnP estimates (with the same Â) in the desired image
            ctl.R_des_world, ctl.t_des_world = ctl.estimate_pose(view_des)
        return ctl
    if spec.type == "2.5d":
        return bl.TwoHalfD(A_hat, rig, view_des, float(z_des[rig.coplanar_index[fi - 1]]), fi,
                           float(p.get("lambda_v", 1.0)), float(p.get("lambda_w", 1.0)))
    if spec.type == "ibvs":
        return bl.IBVS(A_hat, rig, view_des, z_des[rig.coplanar_index], float(p.get("lambda", 1.0)),
                       str(p.get("interaction", "mean")))
    return bl.Uncalibrated(_paper_controller(p, A_hat, float(z_des[rig.coplanar_index[fi - 1]])), rig, view_des)


def _paper_controller(p: dict, A_hat: np.ndarray, z_des: float):
    """control.Controller from the spec's bounds and gains (SPEC §5 keys), φ̂(0) from Â or zero."""
    from ..config import controller_gains
    from ..control.controller import Controller, ControllerConfig
    from ..control.regressors import true_phi

    _, gains = controller_gains(p["bounds"], p.get("gains"), "study", "controller")  # checked at load
    cfg = ControllerConfig(gains=gains.rotation, kv=gains.kv, gamma=gains.gamma,
                           feature_index=int(p.get("feature_index", 1)), max_gap=float(p.get("max_gap", 0.5)))
    phi0 = true_phi(A_hat, z_des) if p.get("phi0", "estimate") == "estimate" else None
    return Controller(cfg, phi0=phi0)


def _excursion(points: np.ndarray, p_des: np.ndarray) -> float:
    """Largest distance (px) of O_1..O_4 from the straight segment between start and desired pixel."""
    a, b = points[0], p_des
    d = b - a
    L2 = np.maximum((d * d).sum(axis=1), 1e-12)
    s = np.clip(((points - a) * d).sum(axis=2) / L2, 0.0, 1.0)
    closest = a + s[..., None] * d
    return float(np.nanmax(np.linalg.norm(points - closest, axis=2)))


def _time_to(t: np.ndarray, rot: np.ndarray, trans: np.ndarray, frac: float) -> float:
    """First time after which both errors stay within frac of their initial values (NaN if never)."""
    ok = (rot <= frac * rot[0]) & (trans <= frac * trans[0])
    if not ok[-1]:
        return float("nan")
    bad = np.flatnonzero(~ok)
    return float(t[bad[-1] + 1]) if len(bad) else float(t[0])


def run_case(study: Study, case: Case) -> RunResult:
    """One closed-loop run (independent: everything it needs is in ``study`` and ``case``)."""
    import cv2

    from ..geometry.se3 import integrate_pose

    cv2.setNumThreads(1)
    spec = study.controllers[case.controller]
    err = study.calibration_errors[case.calibration]
    A_hat = perturbed_intrinsics(study.A, err, case.seed)
    rng = np.random.default_rng([case.seed, case.start, 29])
    camera = (_RenderedCamera if study.features == "rendered" else _ExactCamera)(study, rng)
    from .baselines import View

    R_d, t_d = study.desired.world()
    view_des = View(camera.corners(R_d, t_d))
    R_s, t_s = study.starts[case.start].world()
    R_cur_des = R_s @ R_d.T
    x_f = t_s - R_cur_des @ t_d
    ctrl = build_controller(study, spec, A_hat, view_des)
    dt = 1.0 / study.rate
    n = int(round(study.duration * study.rate))
    X_all = study.rig.points_world()
    X_o = X_all[study.rig.coplanar_index]
    w, h = study.size
    p_des_true = project(study.A, R_d, t_d, X_o)[0]
    ts, rots, transs, pts = [], [], [], []
    invalid, left, diverged = 0, False, False
    rot0 = trans0 = None
    for k in range(n + 1):
        t = k * dt
        R_cw, t_cw = R_cur_des @ R_d, R_cur_des @ t_d + x_f
        rot, trans = _rot_deg(R_cur_des), float(np.linalg.norm(x_f))
        p_true, z_true = project(study.A, R_cw, t_cw, X_o)
        ts.append(t), rots.append(rot), transs.append(trans), pts.append(p_true)
        if rot0 is None:
            rot0, trans0 = rot, trans
        if np.any(z_true <= 0.02) or trans > 10.0 * trans0 + 0.5 or not np.isfinite(trans):
            diverged = True
            break
        if k == n:
            break
        p_all = project(study.A, R_cw, t_cw, X_all)[0]
        left |= bool(np.any((p_all < 0) | (p_all > [w - 1, h - 1])))
        view = View(camera.corners(R_cw, t_cw))
        cmd = ctrl.step(view, t)
        invalid += int(not cmd.valid)
        if not (np.all(np.isfinite(cmd.v)) and np.all(np.isfinite(cmd.omega))):
            diverged = True
            break
        R_cur_des, x_f = integrate_pose(R_cur_des, x_f, cmd.v, cmd.omega, dt)
    t_arr, rot_arr, trans_arr, pts_arr = np.array(ts), np.array(rots), np.array(transs), np.array(pts)
    final_rot, final_trans_mm = float(rot_arr[-1]), 1e3 * float(trans_arr[-1])
    converged = (not diverged) and final_rot <= study.rotation_tol_deg and final_trans_mm <= study.translation_tol_mm
    row = {
        "controller": spec.name, "calibration": err.name, "focal_err": err.focal,
        "principal_point_err_px": err.principal_point, "skew_err_px": err.skew,
        "start": case.start, "seed": case.seed, "converged": "yes" if converged else "no",
        "diverged": "yes" if diverged else "no",
        "time_to_1pct_s": float("nan") if diverged else _time_to(t_arr, rot_arr, trans_arr, 0.01),
        "final_rot_deg": final_rot, "final_trans_mm": final_trans_mm,
        "initial_rot_deg": float(rot_arr[0]), "initial_trans_mm": 1e3 * float(trans_arr[0]),
        "max_excursion_px": _excursion(pts_arr, p_des_true), "left_image": "yes" if left else "no",
        "invalid_frames": invalid,
    }
    return RunResult(row, t_arr, rot_arr, trans_arr, pts_arr)


def _rot_deg(R: np.ndarray) -> float:
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return float(np.degrees(np.arctan2(s, c)))
