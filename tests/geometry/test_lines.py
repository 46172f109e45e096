"""common_point against constructed lines through a known point (finite or at infinity)."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from uvs_cli.geometry.lines import common_point


def _line_through(p: np.ndarray, angle: float) -> np.ndarray:
    """Homogeneous line through homogeneous point p with the given direction (p finite or not)."""
    d = np.array([np.cos(angle), np.sin(angle), 0.0])
    if abs(p[2]) > 1e-12:
        q = p / p[2] + d
        return np.cross(p / p[2], q)
    # point at infinity p = (dx, dy, 0): every line with that direction passes through it
    off = np.array([np.cos(angle) * 100, np.sin(angle) * 100, 1.0])
    return np.cross(off, off + p)


def test_two_lines_crossing_at_50_50_give_50_50_1():
    l1 = np.cross([0.0, 0.0, 1.0], [100.0, 100.0, 1.0])     # the diagonal
    l2 = np.cross([0.0, 100.0, 1.0], [100.0, 0.0, 1.0])     # the antidiagonal
    cp = common_point(np.array([l1, l2]))
    v = cp.point / cp.point[2]
    assert np.allclose(v, [50.0, 50.0, 1.0], atol=1e-9)
    assert cp.residual == 0.0 and cp.distinct > 0


def test_one_line_is_refused():
    with pytest.raises(ValueError):
        common_point(np.array([[1.0, 0.0, 0.0]]))


@settings(max_examples=200, deadline=None)
@given(k=st.integers(2, 9), x=st.floats(-2000, 2000), y=st.floats(-2000, 2000),
       at_infinity=st.booleans(), seed=st.integers(0, 2 ** 31 - 1))
def test_lines_through_a_known_point_meet_there(k, x, y, at_infinity, seed):
    rng = np.random.default_rng(seed)
    p = np.array([x, y, 0.0 if at_infinity else 1.0])
    if at_infinity and np.hypot(x, y) < 1e-3:
        p = np.array([1.0, 0.0, 0.0])
    p = p / np.linalg.norm(p)
    # distinct directions (well separated) so that the lines really differ
    angles = rng.uniform(0, np.pi) + np.arange(k) * (np.pi / (k + 1))
    rows = []
    for a in angles:
        l = _line_through(p, a) if not at_infinity else _line_through(p, 0.0)
        if at_infinity:     # parallel image lines: same direction p, different offsets
            off = rng.uniform(-500, 500, 2)
            q0 = np.array([off[0], off[1], 1.0])
            l = np.cross(q0, q0 + np.array([p[0], p[1], 0.0]))
        rows.append(l / np.linalg.norm(l))
    cp = common_point(np.array(rows))
    if cp.distinct < 1e-6:      # all the lines coincide: nothing to test
        return
    assert abs(abs(cp.point @ p) - 1.0) < 1e-7
