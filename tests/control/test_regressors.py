"""Regressor identity: -α v_ci + Y_i φ_i equals row i of (28) scaled as in (39)."""

import numpy as np
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from uvs_cli.control.regressors import N1, N2, N3, true_phi, y1, y2, y3


def _rows_28(A, z, u, v, alpha, w, vc):
    """Right side of (28), z* ė = -α A_e v_c + z* A_e (A⁻¹ p)^× ω, numerically (independent of the table)."""
    Ae = np.array([[A[0, 0], A[0, 1], A[0, 2] - u], [0, A[1, 1], A[1, 2] - v], [0, 0, 1.0]])
    m = np.linalg.solve(A, [u, v, 1.0])
    return -alpha * Ae @ vc + z * Ae @ np.cross(m, w)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_regressor_identity_numeric(seed):
    rng = np.random.default_rng(seed)
    A = np.array([[rng.uniform(300, 2000), rng.uniform(-20, 20), rng.uniform(-500, 900)],
                  [0, rng.uniform(300, 2000), rng.uniform(-500, 700)], [0, 0, 1.0]])
    z = rng.uniform(0.2, 5.0)
    u, v = rng.uniform(-200, 900), rng.uniform(-200, 700)
    alpha = rng.uniform(0.2, 5.0)
    w, vc = rng.normal(size=3), rng.normal(size=3)
    rows = _rows_28(A, z, u, v, alpha, w, vc)
    scaled = rows / np.array([A[0, 0], A[1, 1], 1.0])  # (39)
    phi1, phi2, phi3 = true_phi(A, z)
    assert (len(phi1), len(phi2), len(phi3)) == (N1, N2, N3)
    Y1, Y2, Y3 = y1(u, v, w, alpha, vc[1], vc[2]), y2(u, v, w, alpha, vc[2]), y3(u, v, w)
    lhs = np.array([-alpha * vc[0] + Y1 @ phi1, -alpha * vc[1] + Y2 @ phi2, -alpha * vc[2] + Y3 @ phi3])
    # relative to the size of the terms summed (cancellation makes |rows| itself tiny sometimes)
    size = np.array([np.abs(Y1 * phi1).sum(), np.abs(Y2 * phi2).sum(), np.abs(Y3 * phi3).sum()]) + alpha * np.abs(vc)
    assert np.all(np.abs(lhs - scaled) <= 1e-9 * size)


def test_regressor_table_symbolically():
    a11, a22, z, al = sp.symbols("a11 a22 z alpha", positive=True)
    a12, a13, a23, u, v = sp.symbols("a12 a13 a23 u v", real=True)
    w = sp.Matrix(sp.symbols("w1 w2 w3", real=True))
    vc = sp.Matrix(sp.symbols("vc1 vc2 vc3", real=True))
    A = sp.Matrix([[a11, a12, a13], [0, a22, a23], [0, 0, 1]])
    Ae = sp.Matrix([[a11, a12, a13 - u], [0, a22, a23 - v], [0, 0, 1]])
    m = A.inv() * sp.Matrix([u, v, 1])
    rows = -al * Ae * vc + z * Ae * m.cross(w)  # (28)
    scaled = [rows[0] / a11, rows[1] / a22, rows[2]]  # (39)
    # the regressors and φ straight from the library, evaluated on symbols
    phi1, phi2, phi3 = true_phi(A, z)
    Y1 = y1(u, v, w, al, vc[1], vc[2])
    Y2 = y2(u, v, w, al, vc[2])
    Y3 = y3(u, v, w)
    lhs = [-al * vc[0] + sum(a * b for a, b in zip(Y1, phi1)),
           -al * vc[1] + sum(a * b for a, b in zip(Y2, phi2)),
           -al * vc[2] + sum(a * b for a, b in zip(Y3, phi3))]
    for i in range(3):
        assert sp.simplify(sp.expand(lhs[i] - scaled[i])) == 0, f"row {i + 1}"
    # and each Y_i entry is a distinct monomial (the table does not hide a duplicated column)
    for Y in (Y1, Y2, Y3):
        assert len(set(sp.srepr(sp.expand(y)) for y in Y)) == len(Y)


def test_equation_28_from_first_principles():
    """(28) itself, derived from e = [u - u*, v - v*, -ln(z*/z)] and Ẋ = -v_c - ω_c × X (SPEC §1)."""
    a11, a22, zs = sp.symbols("a11 a22 z_star", positive=True)
    a12, a13, a23 = sp.symbols("a12 a13 a23", real=True)
    x, y = sp.symbols("x y", real=True)
    z = sp.symbols("z", positive=True)
    w = sp.Matrix(sp.symbols("w1 w2 w3", real=True))
    vc = sp.Matrix(sp.symbols("vc1 vc2 vc3", real=True))
    A = sp.Matrix([[a11, a12, a13], [0, a22, a23], [0, 0, 1]])
    X = sp.Matrix([x, y, z])
    p = A * X / z
    e = sp.Matrix([p[0], p[1], sp.log(z)])  # constants u*, v*, -ln z* drop out of ė
    Xdot = -vc - w.cross(X)
    edot = e.jacobian(X) * Xdot
    u, v, alpha = p[0], p[1], zs / z
    Ae = sp.Matrix([[a11, a12, a13 - u], [0, a22, a23 - v], [0, 0, 1]])
    rhs = -alpha * Ae * vc + zs * Ae * (A.inv() * sp.Matrix([u, v, 1])).cross(w)
    assert sp.simplify(zs * edot - rhs) == sp.zeros(3, 1)
