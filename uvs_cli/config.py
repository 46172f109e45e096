"""The run configuration of SPEC §5: one YAML file, loaded and validated into a typed ``Config``.

Every problem is a ``ConfigError`` whose one-line message names the file, the dotted key and the
problem, e.g. ``config.yaml: bounds.a11: lower bound must be > 0``. Unknown keys are errors too
(they are almost always typos that would otherwise silently fall back to a default).

The rotation gains follow SPEC §3: either ``margin`` (the damping gains kω21, kω31, kω32 are
``margin ×`` their lower bounds of (31)) or explicit ``k21, k31, k32``, which are checked against
(31) and refused on a violation unless ``allow_unsafe_gains``. With ``preconditioning`` the bounds
used in (31) are those of T·A (SPEC §3), and kv, Γ act on the preconditioned pixels.

The gain formulas live in ``control.gains``; this module only feeds them validated numbers.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from uvs_cli.control.gains import (
    Bounds,
    GainCondition,
    RotationGains,
    check_gains,
    damping_gains_from_bounds,
    preconditioned_bounds,
    preconditioner,
)
from uvs_cli.errors import ConfigError, closest_key, shown
from uvs_cli.files import IMAGE_SUFFIXES
from uvs_cli.status import CALIBRATION_MODES, Calibration, DesiredKind, Estimator

if TYPE_CHECKING:  # imported lazily at run time: calibrate-bounds must not need them
    from uvs_cli.control.controller import ControllerConfig
    from uvs_cli.vision.target import Target

__all__ = [
    "Config",
    "Convergence",
    "DesiredSpec",
    "Gains",
    "Preconditioning",
    "RotationSpec",
    "SimulationConfig",
    "SimCamera",
    "RigPlacement",
    "CameraPoseSpec",
    "SimFaults",
    "load_config",
    "load_bounds_file",
    "controller_gains",
    "load_gain_inputs",
    "GainInputs",
    "resolve_rotation_gains",
    "effective_bounds",
    "DEFAULT_KV",
    "DEFAULT_GAMMAS",
    "PHI_SIZES",
]

# Defaults are the SPEC §5 example values.
DEFAULT_ROTATION = {"k11": 1.0, "k22": 1.0, "k33": 1.0, "margin": 1.1}
DEFAULT_KV = (0.002, 0.002, 1.0)
DEFAULT_GAMMAS = (1.0e-13, 1.0e-13, 1.0e-7)
PHI_SIZES = (15, 13, 5)  # n_1, n_2, n_3 of the SPEC §3 regressor table
# ‖e‖ ≤ 1 (about one pixel, e mixes pixels and -ln α) and ‖q̄_v‖ = sin(θ/2) ≤ 0.005 (≈ 0.57°).
DEFAULT_CONVERGENCE = {"e": 1.0, "qv": 0.005}
DEFAULT_MAX_TRACK_FRAMES = 10
DEFAULT_MAX_GAP = 0.5
DEFAULT_ESTIMATOR = Estimator.BEST
# where the camera matrix Â used to measure R̄ comes from (replay.calibration)
DEFAULT_CALIBRATION = Calibration.CAUSAL.value

TOP_LEVEL_KEYS = (
    "target", "topic", "desired", "feature_index", "bounds", "gains", "max_gap", "estimator",
    "preconditioning", "convergence", "max_track_frames", "simulation", "calibration",
)  # fmt: skip


# ---------------------------------------------------------------------------------------------
# records


@dataclass(frozen=True)
class DesiredSpec:
    """Where the desired image comes from (SPEC §5 ``desired``).

    kind: ``first`` | ``last`` | ``time`` (``seconds`` after the log start) | ``image`` (``path``,
    resolved relative to the config file) | ``topic`` (the first image on ``topic`` of the log,
    e.g. ``/sim/desired_image`` written by ``uvs simulate``).
    """

    kind: DesiredKind
    seconds: float | None = None
    path: Path | None = None
    topic: str | None = None


@dataclass(frozen=True)
class RotationSpec:
    """``gains.rotation`` as written: ``margin`` xor explicit ``k21, k31, k32``."""

    k11: float
    k22: float
    k33: float
    margin: float | None = None
    k21: float | None = None
    k31: float | None = None
    k32: float | None = None

    @property
    def explicit(self) -> bool:
        return self.margin is None


@dataclass(frozen=True)
class Preconditioning:
    """SPEC §3 image preconditioning ``T = [[s,0,-s cx],[0,s,-s cy],[0,0,1]]``."""

    scale: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        return preconditioner(self.scale, self.cx, self.cy)


@dataclass(frozen=True, eq=False)  # holds arrays: == would be ambiguous
class Gains:
    """All controller gains, resolved: rotation (30) satisfying (31) unless allowed otherwise."""

    rotation: RotationGains
    kv: np.ndarray  # (3,) of (40)
    gamma: tuple[np.ndarray, np.ndarray, np.ndarray]  # diagonals of Γ1 (15,), Γ2 (13,), Γ3 (5,)
    margin: float | None  # None when k21, k31, k32 were given explicitly
    conditions: tuple[GainCondition, ...]  # (31) evaluated with the bounds actually used
    bounds_used: Bounds  # those of A, or of T·A with preconditioning

    @property
    def safe(self) -> bool:
        return all(c.ok for c in self.conditions)


@dataclass(frozen=True)
class Convergence:
    """Thresholds for the time to convergence: ‖e‖ ≤ e and ‖q̄_v‖ ≤ qv (and staying there)."""

    e: float = DEFAULT_CONVERGENCE["e"]
    qv: float = DEFAULT_CONVERGENCE["qv"]


@dataclass(frozen=True, eq=False)  # holds arrays: == would be ambiguous
class SimCamera:
    intrinsics: np.ndarray  # (3,3) true A, upper triangular, a11, a22 > 0
    size: tuple[int, int]  # (width, height)
    noise: float  # std of additive image noise, grey levels


@dataclass(frozen=True, eq=False)  # holds arrays: == would be ambiguous
class RigPlacement:
    """A board in the world (z up), SPEC §5. Axes are orthonormalised (x kept, y made ⟂ x)."""

    center: np.ndarray  # (3,)
    x_axis: np.ndarray  # (3,) unit
    y_axis: np.ndarray  # (3,) unit, ⟂ x_axis


@dataclass(frozen=True, eq=False)  # holds arrays: == would be ambiguous
class CameraPoseSpec:
    """A camera by ``eye`` and ``look_at`` (SPEC §5: z toward look_at, x = unit(z × up), up = +z).

    ``roll`` (degrees about the optical axis) is a simulator extension for start poses whose
    rotation is mostly about z.
    """

    eye: np.ndarray  # (3,)
    look_at: np.ndarray  # (3,)
    roll: float = 0.0


@dataclass(frozen=True)
class SimFaults:
    """Faults the simulator injects (times in s from the first frame); see sim.simulator.Faults."""

    gaps: tuple[tuple[float, float], ...] = ()  # [t0, t1): no frames, camera holds still
    blur: tuple[tuple[float, float, float], ...] = ()  # [t0, t1, sigma px)
    corrupt: tuple[float, ...] = ()  # frames nearest these times get undecodable bytes


@dataclass(frozen=True, eq=False)  # holds arrays: == would be ambiguous
class SimulationConfig:
    camera: SimCamera
    rig: dict[str, RigPlacement]
    start: CameraPoseSpec
    desired: CameraPoseSpec
    rate: float  # Hz
    duration: float  # s
    seed: int | None = None
    faults: SimFaults = field(default_factory=SimFaults)
    image_format: str = "png"  # of compressed images: png (lossless) or jpeg


@dataclass(frozen=True, eq=False)  # holds arrays: == would be ambiguous
class Config:
    """A validated SPEC §5 configuration. Paths are absolute, resolved against the config file."""

    path: Path
    sha256: str  # of the file bytes
    target: Path
    bounds: Bounds
    gains: Gains
    topic: str | None = None
    desired: DesiredSpec = field(default_factory=lambda: DesiredSpec(DesiredKind.LAST))
    feature_index: int = 1  # 1-based, O_1..O_4
    max_gap: float = DEFAULT_MAX_GAP
    estimator: str = DEFAULT_ESTIMATOR
    calibration: str = DEFAULT_CALIBRATION
    preconditioning: Preconditioning | None = None
    convergence: Convergence = field(default_factory=Convergence)
    max_track_frames: int = DEFAULT_MAX_TRACK_FRAMES
    simulation: SimulationConfig | None = None
    allow_unsafe_gains: bool = False

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def T(self) -> np.ndarray | None:
        """The preconditioning matrix T of SPEC §3, or None when off."""
        return None if self.preconditioning is None else self.preconditioning.matrix()

    def controller_config(self) -> "ControllerConfig":
        from uvs_cli.control.controller import ControllerConfig

        return ControllerConfig(
            gains=self.gains.rotation,
            kv=self.gains.kv.copy(),
            gamma=tuple(g.copy() for g in self.gains.gamma),
            feature_index=self.feature_index,
            max_gap=self.max_gap,
            T=self.T,
        )

    def load_target(self) -> "Target":
        """The target file (vision.target.load_target); with a simulation, every board placed."""
        from uvs_cli.vision.target import load_target

        target = load_target(self.target)
        if self.simulation is not None:
            names = [b.name for b in target.boards]
            missing = [n for n in names if n not in self.simulation.rig]
            extra = [n for n in self.simulation.rig if n not in names]
            if missing:
                raise ConfigError(
                    f"{self.path}: simulation.rig: no placement for board(s) {', '.join(missing)} "
                    f"of {self.target.name}"
                )
            if extra:
                raise ConfigError(
                    f"{self.path}: simulation.rig: board(s) {', '.join(extra)} not in "
                    f"{self.target.name} (boards: {', '.join(names)})"
                )
        return target

    def require_simulation(self) -> SimulationConfig:
        if self.simulation is None:
            raise ConfigError(f"{self.path}: simulation: missing (uvs simulate needs it)")
        return self.simulation


@dataclass(frozen=True)
class GainInputs:
    """What ``uvs calibrate-bounds`` reads of a config: only ``bounds`` and ``gains``."""

    path: Path
    bounds: Bounds
    rotation: RotationSpec | None  # None when the file has no gains.rotation
    preconditioning: Preconditioning | None


# ---------------------------------------------------------------------------------------------
# low-level validation helpers; ``where`` is "<file>: <dotted.key>"


class _Ctx:
    def __init__(self, path: Path):
        self.path = path
        self.file = str(path)

    def err(self, key: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.file}: {key}: {problem}" if key else f"{self.file}: {problem}")


class _Within(_Ctx):
    """A section nested in another file's own structure (a compare study's controller):
    its keys are reported under ``prefix``."""

    def __init__(self, where: str, prefix: str) -> None:
        super().__init__(Path(where))
        self.prefix = prefix

    def err(self, key: str, problem: str) -> ConfigError:
        return super().err(f"{self.prefix}.{key}" if key else self.prefix, problem)


def controller_gains(bounds: Any, gains: Any, where: str, prefix: str) -> tuple[Bounds, Gains]:
    """``bounds`` and ``gains`` of a paper controller described in another file (a compare
    study), read and checked exactly as a config's, (31) included; errors read
    ``where: prefix.bounds.a11: problem``."""
    ctx = _Within(where, prefix)
    b = _bounds(ctx, bounds)
    return b, _gains(ctx, gains, b, None, allow_unsafe=False)


def _type_name(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def _number(ctx: _Ctx, key: str, value: Any) -> float:
    if isinstance(value, bool) or value is None:
        raise ctx.err(key, f"must be a number, got {_type_name(value)}")
    if isinstance(value, (int, float)):
        out = float(value)
    elif isinstance(value, str):
        # PyYAML reads 1e-13 (no dot) as a string (YAML 1.1); accept it as the number meant.
        try:
            out = float(value)
        except ValueError:
            raise ctx.err(key, f"must be a number, got {value!r}") from None
    else:
        raise ctx.err(key, f"must be a number, got {_type_name(value)}")
    if not math.isfinite(out):
        raise ctx.err(key, f"must be finite, got {value!r}")
    return out


def _positive(ctx: _Ctx, key: str, value: Any) -> float:
    out = _number(ctx, key, value)
    if not out > 0:
        raise ctx.err(key, f"must be > 0, got {out:g}")
    return out


def _nonneg(ctx: _Ctx, key: str, value: Any) -> float:
    out = _number(ctx, key, value)
    if out < 0:
        raise ctx.err(key, f"must be >= 0, got {out:g}")
    return out


def _integer(ctx: _Ctx, key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ctx.err(key, f"must be an integer, got {value!r}")
    return value


def _string(ctx: _Ctx, key: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ctx.err(key, f"must be a non-empty string, got {_type_name(value)}")
    return value


def _mapping(ctx: _Ctx, key: str, value: Any, allowed: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ctx.err(key, f"must be a mapping, got {_type_name(value)}")
    bad = [shown(k) for k in value if k not in allowed]
    if bad:
        near = closest_key(bad[0], allowed)
        raise ctx.err(
            key,
            f"unknown key{'s' if len(bad) > 1 else ''} {', '.join(bad)} "
            f"({f'did you mean {near}? ' if near else ''}allowed: {', '.join(allowed)})",
        )
    return value


def _opt(m: dict[str, Any], name: str) -> Any:
    """An optional sub-mapping: absent or null means all its defaults."""
    v = m.get(name)
    return {} if v is None else v


def _sub(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def _vector(ctx: _Ctx, key: str, value: Any, n: int) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ctx.err(key, f"must be a list of {n} numbers, got {_type_name(value)}"
                      + (f" of length {len(value)}" if isinstance(value, (list, tuple)) else ""))
    return np.array([_number(ctx, f"{key}[{i}]", v) for i, v in enumerate(value)])


def _require(ctx: _Ctx, key: str, mapping: dict[str, Any], name: str) -> Any:
    if name not in mapping or mapping[name] is None:
        raise ctx.err(_sub(key, name), "missing")
    return mapping[name]


# ---------------------------------------------------------------------------------------------
# sections


def _calibration(ctx: _Ctx, raw: Any) -> str:
    """``calibration:`` one of CALIBRATION_MODES."""
    v = _string(ctx, "calibration", raw)
    if v not in CALIBRATION_MODES:
        raise ctx.err("calibration", f"must be one of {', '.join(CALIBRATION_MODES)}, got {v!r}")
    return v


def _bounds(ctx: _Ctx, raw: Any) -> Bounds:
    """Assumption 1: a11, a22 as [min, max] with 0 < min < max; |a12|, |a13|, |a23| < *_max ≥ 0."""
    m = _mapping(ctx, "bounds", raw, ("a11", "a22", "a12_max", "a13_max", "a23_max"))
    intervals = {}
    for name in ("a11", "a22"):
        key = f"bounds.{name}"
        v = _require(ctx, "bounds", m, name)
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            raise ctx.err(key, f"must be [min, max], got {v!r}")
        lo = _number(ctx, key, v[0])
        hi = _number(ctx, key, v[1])
        if not lo > 0:
            raise ctx.err(key, f"lower bound must be > 0, got {lo:g}")
        if not lo < hi:
            raise ctx.err(key, f"lower bound must be < upper bound, got [{lo:g}, {hi:g}]")
        intervals[name] = (lo, hi)
    maxima = {}
    for name in ("a12_max", "a13_max", "a23_max"):
        key = f"bounds.{name}"
        v = _number(ctx, key, _require(ctx, "bounds", m, name))
        if v < 0:
            raise ctx.err(key, f"bound must be >= 0 (it bounds an absolute value), got {v:g}")
        maxima[name] = v
    return Bounds(a11=intervals["a11"], a22=intervals["a22"], **maxima)


_ROTATION_KEYS = ("k11", "k22", "k33", "margin", "k21", "k31", "k32", "k1", "k2", "k3")


def _rotation_spec(ctx: _Ctx, raw: Any) -> RotationSpec:
    key = "gains.rotation"
    m = _mapping(ctx, key, raw, _ROTATION_KEYS)
    base = {n: _positive(ctx, f"{key}.{n}", m.get(n, DEFAULT_ROTATION[n])) for n in ("k11", "k22", "k33")}
    explicit = [n for n in ("k21", "k31", "k32") if n in m]
    if explicit:
        if "margin" in m:
            raise ctx.err(f"{key}.margin", "give either margin or explicit k21, k31, k32, not both")
        missing = [n for n in ("k21", "k31", "k32") if n not in m]
        if missing:
            raise ctx.err(f"{key}.{missing[0]}", "missing (explicit damping gains need k21, k31 and k32)")
        damping = {n: _positive(ctx, f"{key}.{n}", m[n]) for n in ("k21", "k31", "k32")}
        spec = RotationSpec(**base, **damping)
    else:
        margin = _number(ctx, f"{key}.margin", m.get("margin", DEFAULT_ROTATION["margin"]))
        if not margin > 1:
            raise ctx.err(f"{key}.margin", f"must be > 1, got {margin:g}")
        spec = RotationSpec(**base, margin=margin)
    derived = [n for n in ("k1", "k2", "k3") if n in m]
    if derived and not explicit:
        # a kNN gain the config leaves out, typed with one digit, is the likelier intent
        twin = f"k{derived[0][1] * 2}"
        guess = f" (did you mean {twin}?)" if twin not in m else ""
        raise ctx.err(f"{key}.{derived[0]}",
                      f"k1, k2, k3 are derived (30); give them only with explicit k21, k31, k32{guess}")
    for n in derived:
        given = _number(ctx, f"{key}.{n}", m[n])
        want = getattr(_rotation_gains_unchecked(spec), n)
        if not math.isclose(given, want, rel_tol=1e-9, abs_tol=1e-12):
            raise ctx.err(f"{key}.{n}", f"is {given:.12g} but (30) gives {want:.12g} from the other gains")
    return spec


def _rotation_gains_unchecked(spec: RotationSpec) -> RotationGains:
    return RotationGains(k11=spec.k11, k22=spec.k22, k33=spec.k33,
                         k21=spec.k21, k31=spec.k31, k32=spec.k32)  # fmt: skip


def resolve_rotation_gains(spec: RotationSpec, bounds: Bounds) -> tuple[RotationGains, list[GainCondition]]:
    """Rotation gains of ``spec`` for ``bounds`` and the (31) conditions they give (not raising)."""
    if spec.explicit:
        gains = _rotation_gains_unchecked(spec)
    else:
        gains = damping_gains_from_bounds(bounds, spec.k11, spec.k22, spec.k33, margin=spec.margin)
    return gains, check_gains(bounds, gains)


def _per_parameter(ctx: _Ctx, key: str, value: Any, n: int) -> np.ndarray:
    if isinstance(value, (list, tuple)):
        if len(value) != n:
            raise ctx.err(key, f"must be a scalar or a list of {n} numbers, got a list of {len(value)}")
        out = np.array([_nonneg(ctx, f"{key}[{i}]", v) for i, v in enumerate(value)])
    else:
        out = np.full(n, _nonneg(ctx, key, value))
    return out


def _translation(ctx: _Ctx, raw: Any) -> np.ndarray:
    key = "gains.translation"
    m = _mapping(ctx, key, raw, ("kv",))
    kv = m.get("kv", list(DEFAULT_KV))
    if isinstance(kv, (list, tuple)):
        out = _vector(ctx, f"{key}.kv", kv, 3)
        for i, v in enumerate(out):
            if not v > 0:
                raise ctx.err(f"{key}.kv[{i}]", f"must be > 0, got {v:g}")
        return out
    return np.full(3, _positive(ctx, f"{key}.kv", kv))


def _adaptation(ctx: _Ctx, raw: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    key = "gains.adaptation"
    m = _mapping(ctx, key, raw, ("gamma1", "gamma2", "gamma3"))
    out = []
    for i, n in enumerate(PHI_SIZES):
        name = f"gamma{i + 1}"
        out.append(_per_parameter(ctx, f"{key}.{name}", m.get(name, DEFAULT_GAMMAS[i]), n))
    return out[0], out[1], out[2]


def _preconditioning(ctx: _Ctx, raw: Any) -> Preconditioning | None:
    if raw is None or raw is False:
        return None
    key = "preconditioning"
    m = _mapping(ctx, key, raw, ("scale", "cx", "cy"))
    return Preconditioning(
        scale=_positive(ctx, f"{key}.scale", _require(ctx, key, m, "scale")),
        cx=_number(ctx, f"{key}.cx", _require(ctx, key, m, "cx")),
        cy=_number(ctx, f"{key}.cy", _require(ctx, key, m, "cy")),
    )


def _effective_bounds(bounds: Bounds, pre: Preconditioning | None) -> Bounds:
    return bounds if pre is None else preconditioned_bounds(bounds, pre.matrix())


def _gains(ctx: _Ctx, raw: Any, bounds: Bounds, pre: Preconditioning | None, allow_unsafe: bool) -> Gains:
    m = _mapping(ctx, "gains", {} if raw is None else raw, ("rotation", "translation", "adaptation"))
    spec = _rotation_spec(ctx, _opt(m, "rotation"))
    used = _effective_bounds(bounds, pre)
    rotation, conditions = resolve_rotation_gains(spec, used)
    huge = [c for c in conditions if not math.isfinite(c.lower_bound)]
    if huge:
        raise ctx.err("bounds", f"so large that the (31) lower bound of {huge[0].name} overflows "
                                "(give the bounds in pixels)")
    bad = [c for c in conditions if not c.ok]
    if bad and not spec.explicit:
        # margin × a zero lower bound (e.g. a12_max: 0) is a zero gain, which (31) does not accept
        c = bad[0]
        raise ctx.err(
            "gains.rotation.margin",
            f"margin × the (31) lower bound of {c.name} is {c.value:.6g}, not > {c.lower_bound:.6g} "
            "(a zero bound gives a zero gain): give explicit k21, k31, k32 or non-zero bounds",
        )
    if bad and not allow_unsafe:
        c = bad[0]
        more = f" (and {', '.join(b.name for b in bad[1:])})" if len(bad) > 1 else ""
        raise ctx.err(
            f"gains.rotation.{c.name}",
            f"{c.value:.6g} violates (31): needs > {c.lower_bound:.6g} [{c.formula}]{more}; "
            "use uvs calibrate-bounds, or --allow-unsafe-gains",
        )
    return Gains(
        rotation=rotation,
        kv=_translation(ctx, _opt(m, "translation")),
        gamma=_adaptation(ctx, _opt(m, "adaptation")),
        margin=spec.margin,
        conditions=tuple(conditions),
        bounds_used=used,
    )


def _desired(ctx: _Ctx, raw: Any) -> DesiredSpec:
    key = "desired"
    if raw is None:
        return DesiredSpec(DesiredKind.LAST)
    if isinstance(raw, bool):
        raise ctx.err(key, "must be first, last, seconds, an image file or a topic, got a boolean")
    if isinstance(raw, (int, float)):
        t = _nonneg(ctx, key, raw)
        return DesiredSpec(DesiredKind.TIME, seconds=t)
    if isinstance(raw, dict):
        m = _mapping(ctx, key, raw, ("time", "image", "topic"))
        if len(m) != 1:
            raise ctx.err(key, "a mapping must hold exactly one of time, image, topic")
        (kind, value), = m.items()
        if kind == DesiredKind.TIME:
            return DesiredSpec(DesiredKind.TIME, seconds=_nonneg(ctx, f"{key}.time", value))
        if kind == DesiredKind.TOPIC:
            return DesiredSpec(DesiredKind.TOPIC, topic=_string(ctx, f"{key}.topic", value))
        return _desired_image(ctx, f"{key}.image", _string(ctx, f"{key}.image", value))
    s = _string(ctx, key, raw)
    if s in (DesiredKind.FIRST, DesiredKind.LAST):
        return DesiredSpec(DesiredKind(s))
    try:
        t = float(s)
    except ValueError:
        pass
    else:
        return DesiredSpec(DesiredKind.TIME, seconds=_nonneg(ctx, key, t))
    if Path(s).suffix.lower() in IMAGE_SUFFIXES:
        return _desired_image(ctx, key, s)
    if s.startswith("/"):
        return DesiredSpec(DesiredKind.TOPIC, topic=s)  # a topic of the log, e.g. /sim/desired_image
    raise ctx.err(key, f"must be first, last, seconds, an image file or a /topic, got {s!r}")


def _desired_image(ctx: _Ctx, key: str, s: str) -> DesiredSpec:
    p = _resolve(ctx, s)
    if not p.is_file():
        raise ctx.err(key, f"no such image file: {p}")
    return DesiredSpec(DesiredKind.IMAGE, path=p)


def _resolve(ctx: _Ctx, s: str) -> Path:
    p = Path(s).expanduser()
    return p if p.is_absolute() else (ctx.path.parent / p).resolve()


def _convergence(ctx: _Ctx, raw: Any) -> Convergence:
    m = _mapping(ctx, "convergence", {} if raw is None else raw, ("e", "qv"))
    return Convergence(
        e=_positive(ctx, "convergence.e", m.get("e", DEFAULT_CONVERGENCE["e"])),
        qv=_positive(ctx, "convergence.qv", m.get("qv", DEFAULT_CONVERGENCE["qv"])),
    )


def _intrinsics(ctx: _Ctx, key: str, raw: Any) -> np.ndarray:
    if not isinstance(raw, (list, tuple)) or len(raw) != 3:
        raise ctx.err(key, "must be a 3×3 matrix (a list of 3 rows)")
    A = np.array([_vector(ctx, f"{key}[{i}]", row, 3) for i, row in enumerate(raw)])
    if A[1, 0] != 0 or A[2, 0] != 0 or A[2, 1] != 0 or A[2, 2] != 1:
        raise ctx.err(key, "must be upper triangular with last row [0, 0, 1] (5)")
    if not (A[0, 0] > 0 and A[1, 1] > 0):
        raise ctx.err(key, "a11 and a22 must be > 0")
    return A


def _unit_axis(ctx: _Ctx, key: str, raw: Any) -> np.ndarray:
    v = _vector(ctx, key, raw, 3)
    n = float(np.linalg.norm(v))
    if abs(n - 1.0) > 0.01:
        raise ctx.err(key, f"must be a unit vector (norm {n:.4g})")
    return v / n


def _rig(ctx: _Ctx, raw: Any) -> dict[str, RigPlacement]:
    key = "simulation.rig"
    if not isinstance(raw, dict) or not raw:
        raise ctx.err(key, "must map every board name of the target to {center, x_axis, y_axis}")
    out = {}
    for name, placement in raw.items():
        k = f"{key}.{name}"
        m = _mapping(ctx, k, placement, ("center", "x_axis", "y_axis"))
        center = _vector(ctx, f"{k}.center", _require(ctx, k, m, "center"), 3)
        x = _unit_axis(ctx, f"{k}.x_axis", _require(ctx, k, m, "x_axis"))
        y = _unit_axis(ctx, f"{k}.y_axis", _require(ctx, k, m, "y_axis"))
        if abs(float(x @ y)) > 0.01:
            raise ctx.err(f"{k}.y_axis", f"must be orthogonal to x_axis (x·y = {float(x @ y):.4g})")
        y = y - (x @ y) * x  # exact orthonormal frame from the rounded numbers people write
        out[str(name)] = RigPlacement(center=center, x_axis=x, y_axis=y / np.linalg.norm(y))
    return out


def _camera_pose(ctx: _Ctx, key: str, raw: Any) -> CameraPoseSpec:
    m = _mapping(ctx, key, raw, ("eye", "look_at", "roll"))
    eye = _vector(ctx, f"{key}.eye", _require(ctx, key, m, "eye"), 3)
    look_at = _vector(ctx, f"{key}.look_at", _require(ctx, key, m, "look_at"), 3)
    z = look_at - eye
    if np.linalg.norm(z) < 1e-9:
        raise ctx.err(f"{key}.look_at", "must differ from eye")
    if np.linalg.norm(np.cross(z / np.linalg.norm(z), [0.0, 0.0, 1.0])) < 1e-6:
        raise ctx.err(key, "view direction is vertical: x = unit(z × up) is undefined (up is world +z)")
    roll = _number(ctx, f"{key}.roll", m.get("roll", 0.0))
    return CameraPoseSpec(eye=eye, look_at=look_at, roll=roll)


def _intervals(ctx: _Ctx, key: str, raw: Any, width: int) -> tuple[tuple[float, ...], ...]:
    """A list of [t0, t1] (width 2) or [t0, t1, sigma] (width 3), 0 <= t0 < t1, sigma > 0."""
    if not isinstance(raw, (list, tuple)):
        raise ctx.err(key, f"must be a list of [t0, t1{', sigma' if width == 3 else ''}]")
    out = []
    for i, item in enumerate(raw):
        v = _vector(ctx, f"{key}[{i}]", item, width)
        if not 0 <= v[0] < v[1]:
            raise ctx.err(f"{key}[{i}]", f"needs 0 <= t0 < t1, got [{v[0]:g}, {v[1]:g}]")
        if width == 3 and not v[2] > 0:
            raise ctx.err(f"{key}[{i}]", f"sigma must be > 0, got {v[2]:g}")
        out.append(tuple(float(x) for x in v))
    return tuple(out)


def _faults(ctx: _Ctx, raw: Any) -> SimFaults:
    key = "simulation.faults"
    m = _mapping(ctx, key, raw, ("gaps", "blur", "corrupt"))
    corrupt = m.get("corrupt", [])
    if not isinstance(corrupt, (list, tuple)):
        raise ctx.err(f"{key}.corrupt", "must be a list of times (s)")
    return SimFaults(
        gaps=_intervals(ctx, f"{key}.gaps", m.get("gaps", []), 2),  # type: ignore[arg-type]
        blur=_intervals(ctx, f"{key}.blur", m.get("blur", []), 3),  # type: ignore[arg-type]
        corrupt=tuple(_nonneg(ctx, f"{key}.corrupt[{i}]", t) for i, t in enumerate(corrupt)),
    )


def _simulation(ctx: _Ctx, raw: Any) -> SimulationConfig | None:
    if raw is None:
        return None
    key = "simulation"
    m = _mapping(ctx, key, raw, ("camera", "rig", "start", "desired", "rate", "duration", "seed",
                                 "faults", "image_format"))  # fmt: skip
    cam = _mapping(ctx, f"{key}.camera", _require(ctx, key, m, "camera"), ("intrinsics", "size", "noise"))
    size_raw = _require(ctx, f"{key}.camera", cam, "size")
    if not isinstance(size_raw, (list, tuple)) or len(size_raw) != 2:
        raise ctx.err(f"{key}.camera.size", "must be [width, height]")
    size = tuple(_integer(ctx, f"{key}.camera.size[{i}]", v) for i, v in enumerate(size_raw))
    if min(size) <= 0:
        raise ctx.err(f"{key}.camera.size", f"must be positive, got {list(size)}")
    camera = SimCamera(
        intrinsics=_intrinsics(ctx, f"{key}.camera.intrinsics", _require(ctx, f"{key}.camera", cam, "intrinsics")),
        size=(size[0], size[1]),
        noise=_nonneg(ctx, f"{key}.camera.noise", cam.get("noise", 0.0)),
    )
    seed = m.get("seed")
    if seed is not None:
        seed = _integer(ctx, f"{key}.seed", seed)
        if seed < 0:
            raise ctx.err(f"{key}.seed", f"must be >= 0, got {seed}")
    return SimulationConfig(
        camera=camera,
        rig=_rig(ctx, _require(ctx, key, m, "rig")),
        start=_camera_pose(ctx, f"{key}.start", _require(ctx, key, m, "start")),
        desired=_camera_pose(ctx, f"{key}.desired", _require(ctx, key, m, "desired")),
        rate=_positive(ctx, f"{key}.rate", _require(ctx, key, m, "rate")),
        duration=_positive(ctx, f"{key}.duration", _require(ctx, key, m, "duration")),
        seed=seed,
        faults=_faults(ctx, _opt(m, "faults")),
        image_format=_image_format(ctx, m.get("image_format", "png")),
    )


def _image_format(ctx: _Ctx, raw: Any) -> str:
    s = _string(ctx, "simulation.image_format", raw)
    if s not in ("png", "jpeg"):
        raise ctx.err("simulation.image_format", f"must be png or jpeg, got {s!r}")
    return s


# ---------------------------------------------------------------------------------------------
# entry points


def _read(path: Path | str) -> tuple[_Ctx, bytes, dict[str, Any]]:
    path = Path(path)
    ctx = _Ctx(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ctx.err("", "no such file") from None
    except IsADirectoryError:
        raise ctx.err("", "is a directory, not a YAML file") from None
    except OSError as exc:
        raise ctx.err("", f"cannot read: {exc.strerror or exc}") from None
    try:
        doc = yaml.safe_load(data)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        raise ctx.err("", f"invalid YAML: {where}{exc.problem}") from None
    except yaml.YAMLError as exc:
        raise ctx.err("", f"invalid YAML: {str(exc).splitlines()[0]}") from None
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ctx.err("", f"must hold a YAML mapping, got {_type_name(doc)}")
    return ctx, data, doc


def load_config(path: Path | str, *, allow_unsafe_gains: bool = False) -> Config:
    """Load and validate a SPEC §5 configuration (raises ConfigError with file: key: problem)."""
    ctx, data, doc = _read(path)
    _mapping(ctx, "", doc, TOP_LEVEL_KEYS)

    target = _resolve(ctx, _string(ctx, "target", _require(ctx, "", doc, "target")))
    if target.is_dir():
        raise ctx.err("target", f"is a folder, not a target file: {target}")
    if not target.is_file():
        raise ctx.err("target", f"no such file: {target}")
    topic = doc.get("topic")
    if topic is not None:
        topic = _string(ctx, "topic", topic)
    feature_index = _integer(ctx, "feature_index", doc.get("feature_index", 1))
    if not 1 <= feature_index <= 4:
        raise ctx.err("feature_index", f"must be 1, 2, 3 or 4 (O_1..O_4), got {feature_index}")
    bounds = _bounds(ctx, _require(ctx, "", doc, "bounds"))
    pre = _preconditioning(ctx, doc.get("preconditioning"))
    max_track_frames = _integer(ctx, "max_track_frames", doc.get("max_track_frames", DEFAULT_MAX_TRACK_FRAMES))
    if max_track_frames < 0:
        raise ctx.err("max_track_frames", f"must be >= 0, got {max_track_frames}")
    return Config(
        path=ctx.path.resolve(),
        sha256=hashlib.sha256(data).hexdigest(),
        target=target,
        bounds=bounds,
        gains=_gains(ctx, doc.get("gains"), bounds, pre, allow_unsafe_gains),
        topic=topic,
        desired=_desired(ctx, doc.get("desired")),
        feature_index=feature_index,
        max_gap=_positive(ctx, "max_gap", doc.get("max_gap", DEFAULT_MAX_GAP)),
        estimator=_string(ctx, "estimator", doc.get("estimator", DEFAULT_ESTIMATOR)),
        calibration=_calibration(ctx, doc.get("calibration", DEFAULT_CALIBRATION)),
        preconditioning=pre,
        convergence=_convergence(ctx, doc.get("convergence")),
        max_track_frames=max_track_frames,
        simulation=_simulation(ctx, doc.get("simulation")),
        allow_unsafe_gains=allow_unsafe_gains,
    )


def load_bounds_file(path: Path | str) -> Bounds:
    """The ``bounds:`` mapping of a BOUNDS.yaml (any other key of the file is ignored)."""
    ctx, _, doc = _read(path)
    return _bounds(ctx, _require(ctx, "", doc, "bounds"))


def load_gain_inputs(path: Path | str) -> GainInputs:
    """Only ``bounds``, ``gains.rotation`` (and ``preconditioning``, which changes the bounds
    used in (31)) of a config, for ``uvs calibrate-bounds -c/--check``."""
    ctx, _, doc = _read(path)
    bounds = _bounds(ctx, _require(ctx, "", doc, "bounds"))
    gains = doc.get("gains")
    rotation = None
    if gains is not None:
        if not isinstance(gains, dict):
            raise ctx.err("gains", f"must be a mapping, got {_type_name(gains)}")
        if gains.get("rotation") is not None:
            rotation = _rotation_spec(ctx, gains["rotation"])
    return GainInputs(ctx.path, bounds, rotation, _preconditioning(ctx, doc.get("preconditioning")))


def effective_bounds(inputs: GainInputs) -> Bounds:
    """The bounds (31) must use for ``inputs``: those of T·A when preconditioning is on."""
    return _effective_bounds(inputs.bounds, inputs.preconditioning)
