"""The controller's sections of a configuration: bounds (Assumption 1), gains (SPEC §3, with (31)
checked), preconditioning, the desired image, convergence and calibration."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from uvs_cli.config.fields import (Ctx, Within, mapping, nonneg, number, optional, positive, require,
                                   string, vector)
from uvs_cli.config.records import (DEFAULT_CONVERGENCE, DEFAULT_GAMMAS, DEFAULT_KV, DEFAULT_ROTATION,
                                    PHI_SIZES, Convergence, DesiredSpec, Gains, Preconditioning,
                                    RotationSpec)
from uvs_cli.control.gains import (Bounds, GainCondition, RotationGains, check_gains,
                                   damping_gains_from_bounds, preconditioned_bounds)
from uvs_cli.errors import apart
from uvs_cli.files import IMAGE_SUFFIXES
from uvs_cli.status import CALIBRATION_MODES, DesiredKind

def controller_gains(bounds: Any, gains: Any, where: str, prefix: str) -> tuple[Bounds, Gains]:
    """``bounds`` and ``gains`` of a paper controller described in another file (a compare
    study), read and checked exactly as a config's, (31) included; errors read
    ``where: prefix.bounds.a11: problem``."""
    ctx = Within(where, prefix)
    b = read_bounds(ctx, bounds)
    return b, read_gains(ctx, gains, b, None, allow_unsafe=False)


def read_calibration(ctx: Ctx, raw: Any) -> str:
    """``calibration:`` one of CALIBRATION_MODES."""
    v = string(ctx, "calibration", raw)
    if v not in CALIBRATION_MODES:
        raise ctx.err("calibration", f"must be one of {', '.join(CALIBRATION_MODES)}, got {v!r}")
    return v


def read_bounds(ctx: Ctx, raw: Any) -> Bounds:
    """Assumption 1: a11, a22 as [min, max] with 0 < min < max; |a12|, |a13|, |a23| < *_max ≥ 0."""
    m = mapping(ctx, "bounds", raw, ("a11", "a22", "a12_max", "a13_max", "a23_max"))
    intervals = {}
    for name in ("a11", "a22"):
        key = f"bounds.{name}"
        v = require(ctx, "bounds", m, name)
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            raise ctx.err(key, f"must be [min, max], got {v!r}")
        lo = number(ctx, key, v[0])
        hi = number(ctx, key, v[1])
        if not lo > 0:
            raise ctx.err(key, f"lower bound must be > 0, got {lo:g}")
        if not lo < hi:
            raise ctx.err(key, f"lower bound must be < upper bound, got [{lo:g}, {hi:g}]")
        intervals[name] = (lo, hi)
    maxima = {}
    for name in ("a12_max", "a13_max", "a23_max"):
        key = f"bounds.{name}"
        v = number(ctx, key, require(ctx, "bounds", m, name))
        if v < 0:
            raise ctx.err(key, f"bound must be >= 0 (it bounds an absolute value), got {v:g}")
        maxima[name] = v
    return Bounds(a11=intervals["a11"], a22=intervals["a22"], **maxima)


_ROTATION_KEYS = ("k11", "k22", "k33", "margin", "k21", "k31", "k32", "k1", "k2", "k3")


def read_rotation_spec(ctx: Ctx, raw: Any) -> RotationSpec:
    key = "gains.rotation"
    m = mapping(ctx, key, raw, _ROTATION_KEYS)
    base = {n: positive(ctx, f"{key}.{n}", m.get(n, DEFAULT_ROTATION[n])) for n in ("k11", "k22", "k33")}
    explicit = [n for n in ("k21", "k31", "k32") if n in m]
    if explicit:
        if "margin" in m:
            raise ctx.err(f"{key}.margin", "give either margin or explicit k21, k31, k32, not both")
        missing = [n for n in ("k21", "k31", "k32") if n not in m]
        if missing:
            raise ctx.err(f"{key}.{missing[0]}", "missing (explicit damping gains need k21, k31 and k32)")
        damping = {n: positive(ctx, f"{key}.{n}", m[n]) for n in ("k21", "k31", "k32")}
        spec = RotationSpec(**base, **damping)
    else:
        margin = number(ctx, f"{key}.margin", m.get("margin", DEFAULT_ROTATION["margin"]))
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
        given = number(ctx, f"{key}.{n}", m[n])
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


def _per_parameter(ctx: Ctx, key: str, value: Any, n: int) -> np.ndarray:
    if isinstance(value, (list, tuple)):
        if len(value) != n:
            raise ctx.err(key, f"must be a scalar or a list of {n} numbers, got a list of {len(value)}")
        out = np.array([nonneg(ctx, f"{key}[{i}]", v) for i, v in enumerate(value)])
    else:
        out = np.full(n, nonneg(ctx, key, value))
    return out


def _translation(ctx: Ctx, raw: Any) -> np.ndarray:
    key = "gains.translation"
    m = mapping(ctx, key, raw, ("kv",))
    kv = m.get("kv", list(DEFAULT_KV))
    if isinstance(kv, (list, tuple)):
        out = vector(ctx, f"{key}.kv", kv, 3)
        for i, v in enumerate(out):
            if not v > 0:
                raise ctx.err(f"{key}.kv[{i}]", f"must be > 0, got {v:g}")
        return out
    return np.full(3, positive(ctx, f"{key}.kv", kv))


def _adaptation(ctx: Ctx, raw: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    key = "gains.adaptation"
    m = mapping(ctx, key, raw, ("gamma1", "gamma2", "gamma3"))
    out = []
    for i, n in enumerate(PHI_SIZES):
        name = f"gamma{i + 1}"
        out.append(_per_parameter(ctx, f"{key}.{name}", m.get(name, DEFAULT_GAMMAS[i]), n))
    return out[0], out[1], out[2]


def read_preconditioning(ctx: Ctx, raw: Any) -> Preconditioning | None:
    if raw is None or raw is False:
        return None
    key = "preconditioning"
    m = mapping(ctx, key, raw, ("scale", "cx", "cy"))
    return Preconditioning(
        scale=positive(ctx, f"{key}.scale", require(ctx, key, m, "scale")),
        cx=number(ctx, f"{key}.cx", require(ctx, key, m, "cx")),
        cy=number(ctx, f"{key}.cy", require(ctx, key, m, "cy")),
    )


def preconditioned(bounds: Bounds, pre: Preconditioning | None) -> Bounds:
    return bounds if pre is None else preconditioned_bounds(bounds, pre.matrix())


def read_gains(ctx: Ctx, raw: Any, bounds: Bounds, pre: Preconditioning | None, allow_unsafe: bool) -> Gains:
    m = mapping(ctx, "gains", {} if raw is None else raw, ("rotation", "translation", "adaptation"))
    spec = read_rotation_spec(ctx, optional(m, "rotation"))
    used = preconditioned(bounds, pre)
    rotation, conditions = resolve_rotation_gains(spec, used)
    huge = [c for c in conditions if not math.isfinite(c.lower_bound)]
    if huge:
        raise ctx.err("bounds", f"the (31) lower bound of {huge[0].name} overflows: bounds this far from a "
                                "camera's (too large, or too small) are not in pixels: give them in pixels")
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
        # a compare study's controller (Within) has no --allow-unsafe-gains to name: it studies
        # controllers the guarantee covers
        way = "" if isinstance(ctx, Within) else ", or --allow-unsafe-gains"
        raise ctx.err(
            f"gains.rotation.{c.name}",
            "{} violates (31): needs > {} ".format(*apart(c.value, c.lower_bound)) + f"[{c.formula}]{more}; "
            f"use uvs calibrate-bounds{way}",
        )
    return Gains(
        rotation=rotation,
        kv=_translation(ctx, optional(m, "translation")),
        gamma=_adaptation(ctx, optional(m, "adaptation")),
        margin=spec.margin,
        conditions=tuple(conditions),
        bounds_used=used,
    )


def read_desired(ctx: Ctx, raw: Any) -> DesiredSpec:
    key = "desired"
    if raw is None:
        return DesiredSpec(DesiredKind.LAST)
    if isinstance(raw, bool):
        raise ctx.err(key, "must be first, last, seconds, an image file or a topic, got a boolean")
    if isinstance(raw, (int, float)):
        t = nonneg(ctx, key, raw)
        return DesiredSpec(DesiredKind.TIME, seconds=t)
    if isinstance(raw, dict):
        m = mapping(ctx, key, raw, ("time", "image", "topic"))
        if len(m) != 1:
            raise ctx.err(key, "a mapping must hold exactly one of time, image, topic")
        (kind, value), = m.items()
        if kind == DesiredKind.TIME:
            return DesiredSpec(DesiredKind.TIME, seconds=nonneg(ctx, f"{key}.time", value))
        if kind == DesiredKind.TOPIC:
            return DesiredSpec(DesiredKind.TOPIC, topic=string(ctx, f"{key}.topic", value))
        return _desired_image(ctx, f"{key}.image", string(ctx, f"{key}.image", value))
    s = string(ctx, key, raw)
    if s in (DesiredKind.FIRST, DesiredKind.LAST):
        return DesiredSpec(DesiredKind(s))
    try:
        t = float(s)
    except ValueError:
        pass
    else:
        return DesiredSpec(DesiredKind.TIME, seconds=nonneg(ctx, key, t))
    if Path(s).suffix.lower() in IMAGE_SUFFIXES:
        return _desired_image(ctx, key, s)
    if s.startswith("/"):
        return DesiredSpec(DesiredKind.TOPIC, topic=s)  # a topic of the log, e.g. /sim/desired_image
    raise ctx.err(key, f"must be first, last, seconds, an image file or a /topic, got {s!r}")


def _desired_image(ctx: Ctx, key: str, s: str) -> DesiredSpec:
    p = resolve_path(ctx, s)
    if not p.is_file():
        raise ctx.err(key, f"no such image file: {p}")
    return DesiredSpec(DesiredKind.IMAGE, path=p)


def resolve_path(ctx: Ctx, s: str) -> Path:
    p = Path(s).expanduser()
    return p if p.is_absolute() else (ctx.path.parent / p).resolve()


def read_convergence(ctx: Ctx, raw: Any) -> Convergence:
    m = mapping(ctx, "convergence", {} if raw is None else raw, ("e", "qv"))
    return Convergence(
        e=positive(ctx, "convergence.e", m.get("e", DEFAULT_CONVERGENCE["e"])),
        qv=positive(ctx, "convergence.qv", m.get("qv", DEFAULT_CONVERGENCE["qv"])),
    )
