"""Rotation gains and the sufficient gain conditions (31) of the paper.

Assumption 1, (6)–(7), bounds the unknown intrinsics; (31) turns those bounds into
lower bounds on the damping gains kω21, kω31, kω32 of the rotation controller (30).
SPEC §3 fixes the order of computation: k1 from kω11; kω21; k2; kω31 and kω32; k3.
"""

from __future__ import annotations

import math

from dataclasses import dataclass

import numpy as np

from ..geometry.arrays import FloatArray

__all__ = [
    "Bounds",
    "RotationGains",
    "GainCondition",
    "damping_gains_from_bounds",
    "check_gains",
    "preconditioner",
    "preconditioned_bounds",
]


@dataclass(frozen=True)
class Bounds:
    """Assumption 1, (6)–(7): a11 ∈ (a11[0], a11[1]), a22 ∈ (a22[0], a22[1]), |a1j| < a1j_max."""

    a11: tuple[float, float]
    a22: tuple[float, float]
    a12_max: float
    a13_max: float
    a23_max: float


@dataclass(frozen=True)
class RotationGains:
    """Gains of the rotation controller (30)."""

    k11: float
    k22: float
    k33: float
    k21: float
    k31: float
    k32: float

    @property
    def k1(self) -> float:
        return self.k11 + 2.0

    @property
    def k2(self) -> float:
        return self.k21 + self.k22 + 1.0

    @property
    def k3(self) -> float:
        return self.k31 + self.k32 + self.k33

    def diag(self) -> FloatArray:
        """(k1, k2, k3) of (30)."""
        return np.array([self.k1, self.k2, self.k3])


@dataclass(frozen=True)
class GainCondition:
    """One inequality of (31): ``value > lower_bound``."""

    name: str
    value: float
    lower_bound: float
    formula: str

    @property
    def ok(self) -> bool:
        return bool(self.value > self.lower_bound)


FORMULA_K21 = "k21 > 1/4 * k1^2 * a12_max^2 / (a11_min * a22_min)"
FORMULA_K31 = "k31 > 1/4 * k1^2 * (1/a11_min) * (a12_max * a23_max / a22_min + a13_max)^2"
FORMULA_K32 = "k32 > 1/4 * k2^2 * a23_max^2 / a22_min"


# Squares as products: float ** raises OverflowError where * gives inf, which the callers
# (config) then report as bounds too large for (31).
def _sq(x: float) -> float:
    return x * x


def _div(a: float, b: float) -> float:
    """a / b, inf where b underflowed to 0 (bounds far below a pixel), 0 for 0 / 0: the callers
    report an infinite lower bound as bounds not in pixels, not a ZeroDivisionError."""
    if b != 0:
        return a / b
    return math.inf if a > 0 else 0.0


def _lb_k21(b: Bounds, k1: float) -> float:
    """First inequality of (31)."""
    return _div(0.25 * _sq(k1) * _sq(b.a12_max), b.a11[0] * b.a22[0])


def _lb_k31(b: Bounds, k1: float) -> float:
    """Second inequality of (31)."""
    return _div(0.25 * _sq(k1), b.a11[0]) * _sq(_div(b.a12_max * b.a23_max, b.a22[0]) + b.a13_max)


def _lb_k32(b: Bounds, k2: float) -> float:
    """Third inequality of (31)."""
    return _div(0.25 * _sq(k2) * _sq(b.a23_max), b.a22[0])


def damping_gains_from_bounds(
    bounds: Bounds, k11: float, k22: float, k33: float, margin: float = 1.1
) -> RotationGains:
    """Damping gains kω21, kω31, kω32 = margin × their lower bounds of (31).

    Order (SPEC §3): k1 from k11; k21; k2 (depends on k21); k31 and k32; k3.
    """
    if not margin > 1.0:
        raise ValueError(f"margin must be > 1, got {margin}")
    k1 = k11 + 2.0
    k21 = margin * _lb_k21(bounds, k1)
    k2 = k21 + k22 + 1.0
    k31 = margin * _lb_k31(bounds, k1)
    k32 = margin * _lb_k32(bounds, k2)
    return RotationGains(k11=k11, k22=k22, k33=k33, k21=k21, k31=k31, k32=k32)


def check_gains(bounds: Bounds, gains: RotationGains) -> list[GainCondition]:
    """Every inequality of (31) evaluated for given gains (k2 uses the given k21)."""
    return [
        GainCondition("k21", gains.k21, _lb_k21(bounds, gains.k1), FORMULA_K21),
        GainCondition("k31", gains.k31, _lb_k31(bounds, gains.k1), FORMULA_K31),
        GainCondition("k32", gains.k32, _lb_k32(bounds, gains.k2), FORMULA_K32),
    ]


def preconditioner(s: float, cx: float, cy: float) -> FloatArray:
    """T = [[s,0,-s cx],[0,s,-s cy],[0,0,1]] of SPEC §3 (pixels p -> T p)."""
    return np.array([[s, 0.0, -s * cx], [0.0, s, -s * cy], [0.0, 0.0, 1.0]])


def preconditioned_bounds(bounds: Bounds, T: FloatArray) -> Bounds:
    """Bounds of T·A from those of A, for any upper-triangular T with T33 = 1, T11, T22 > 0.

    (T A)11 = t11 a11, (T A)22 = t22 a22, (T A)12 = t11 a12 + t12 a22,
    (T A)13 = t11 a13 + t12 a23 + t13, (T A)23 = t22 a23 + t23; the strict bounds follow
    from the triangle inequality (t12 a22 is bounded through a22 < a22_max).
    """
    T = np.asarray(T, dtype=float)
    if T.shape != (3, 3) or T[1, 0] or T[2, 0] or T[2, 1] or T[2, 2] != 1.0:
        raise ValueError("T must be upper triangular with T33 = 1")
    t11, t12, t13, t22, t23 = T[0, 0], T[0, 1], T[0, 2], T[1, 1], T[1, 2]
    if not (t11 > 0 and t22 > 0):
        raise ValueError("T must have a positive diagonal")
    return Bounds(
        a11=(float(t11 * bounds.a11[0]), float(t11 * bounds.a11[1])),
        a22=(float(t22 * bounds.a22[0]), float(t22 * bounds.a22[1])),
        a12_max=float(t11 * bounds.a12_max + abs(t12) * bounds.a22[1]),
        a13_max=float(t11 * bounds.a13_max + abs(t12) * bounds.a23_max + abs(t13)),
        a23_max=float(t22 * bounds.a23_max + abs(t23)),
    )
