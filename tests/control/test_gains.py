"""(31) and the bounds of T·A, checked against formulas written out independently here."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uvs_cli.control.gains import (
    Bounds,
    RotationGains,
    check_gains,
    damping_gains_from_bounds,
    preconditioned_bounds,
    preconditioner,
)

SPEC_BOUNDS = Bounds(a11=(600.0, 1000.0), a22=(600.0, 1000.0), a12_max=10.0, a13_max=400.0, a23_max=300.0)


def _expected(b: Bounds, k11, k22, k33, m):
    a11m, a22m = b.a11[0], b.a22[0]
    kw1 = k11 + 2
    kw21 = m * kw1 * kw1 * b.a12_max * b.a12_max / (4 * a11m * a22m)
    kw2 = kw21 + k22 + 1
    kw31 = m * kw1 * kw1 * (b.a12_max * b.a23_max / a22m + b.a13_max) ** 2 / (4 * a11m)
    kw32 = m * kw2 * kw2 * b.a23_max * b.a23_max / (4 * a22m)
    return kw21, kw31, kw32, kw1, kw2, kw31 + kw32 + k33


def test_spec_example_numbers():
    g = damping_gains_from_bounds(SPEC_BOUNDS, 1.0, 1.0, 1.0, margin=1.1)
    # k1 = 3; k21 = 1.1 * 9 * 100 / (4 * 600 * 600)
    assert g.k21 == pytest.approx(1.1 * 900 / 1.44e6, rel=1e-12)
    assert g.k31 == pytest.approx(1.1 * 9 / 2400 * (5 + 400) ** 2, rel=1e-12)
    assert g.k32 == pytest.approx(1.1 * (2 + g.k21) ** 2 * 90000 / 2400, rel=1e-12)


pos = st.floats(0.01, 1e3, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(lo11=pos, lo22=pos, d11=pos, d22=pos, a12=pos, a13=pos, a23=pos,
       k11=st.floats(0.0, 50), k22=st.floats(0.0, 50), k33=st.floats(0.0, 50), m=st.floats(1.0001, 10))
def test_damping_gains_equal_formulas_times_margin(lo11, lo22, d11, d22, a12, a13, a23, k11, k22, k33, m):
    b = Bounds((lo11, lo11 + d11), (lo22, lo22 + d22), a12, a13, a23)
    g = damping_gains_from_bounds(b, k11, k22, k33, margin=m)
    kw21, kw31, kw32, kw1, kw2, kw3 = _expected(b, k11, k22, k33, m)
    np.testing.assert_allclose([g.k21, g.k31, g.k32, g.k1, g.k2, g.k3], [kw21, kw31, kw32, kw1, kw2, kw3],
                               rtol=1e-12, atol=0)
    conds = check_gains(b, g)
    assert [c.name for c in conds] == ["k21", "k31", "k32"]
    assert all(c.ok for c in conds)
    np.testing.assert_allclose([c.lower_bound * m for c in conds], [kw21, kw31, kw32], rtol=1e-12)


def test_violation_detected():
    good = damping_gains_from_bounds(SPEC_BOUNDS, 1.0, 1.0, 1.0)
    for name in ("k21", "k31", "k32"):
        kw = dict(k11=good.k11, k22=good.k22, k33=good.k33, k21=good.k21, k31=good.k31, k32=good.k32)
        kw[name] = 0.9 * kw[name] / 1.1  # below the bound
        bad = RotationGains(**kw)
        failed = [c.name for c in check_gains(SPEC_BOUNDS, bad) if not c.ok]
        assert name in failed
    # the SPEC-free default of "1 everywhere" violates k31 and k32 for the example bounds
    ones = RotationGains(1, 1, 1, 1, 1, 1)
    assert {c.name for c in check_gains(SPEC_BOUNDS, ones) if not c.ok} == {"k31", "k32"}


def test_margin_must_exceed_one():
    with pytest.raises(ValueError):
        damping_gains_from_bounds(SPEC_BOUNDS, 1, 1, 1, margin=1.0)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_preconditioned_bounds_contain_TA(seed):
    rng = np.random.default_rng(seed)
    b = SPEC_BOUNDS
    A = np.array([[rng.uniform(*b.a11), rng.uniform(-1, 1) * b.a12_max, rng.uniform(-1, 1) * b.a13_max],
                  [0, rng.uniform(*b.a22), rng.uniform(-1, 1) * b.a23_max], [0, 0, 1]])
    T = preconditioner(rng.uniform(1e-4, 1e-2), rng.uniform(-500, 500), rng.uniform(-500, 500))
    if rng.random() < 0.5:
        T[0, 1] = rng.uniform(-0.01, 0.01)  # general upper-triangular T
    TA = T @ A
    tb = preconditioned_bounds(b, T)
    assert tb.a11[0] < TA[0, 0] < tb.a11[1]
    assert tb.a22[0] < TA[1, 1] < tb.a22[1]
    assert abs(TA[0, 1]) < tb.a12_max and abs(TA[0, 2]) < tb.a13_max and abs(TA[1, 2]) < tb.a23_max
    assert TA[2, 2] == 1 and TA[1, 0] == TA[2, 0] == TA[2, 1] == 0


def test_preconditioner_form():
    T = preconditioner(0.5, 320.0, 240.0)
    np.testing.assert_array_equal(T, [[0.5, 0, -160], [0, 0.5, -120], [0, 0, 1]])
    with pytest.raises(ValueError):
        preconditioned_bounds(SPEC_BOUNDS, np.eye(3) * 2)
