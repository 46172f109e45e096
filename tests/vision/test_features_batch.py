"""features.fit_families (every line of many frames in one pass) against fit_family on each:
random corner subsets down to the fewest a fit takes, with noise, lines of two points, and
families it must refuse."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uvs_cli.sim.render import look_at, project_corners
from uvs_cli.vision.detect import BoardCorners
from uvs_cli.vision.features import fit_families, fit_family

from conftest import A_SKEW


def _same_line(a, b):
    """Homogeneous lines are equal up to sign."""
    return min(np.abs(a - b).max(), np.abs(a + b).max())


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10_000), sizes=st.lists(st.sampled_from([0, 3, 4, 5, 8, 25]), min_size=1, max_size=6),
       noise=st.sampled_from([0.0, 0.05, 0.5]))
def test_fit_families_is_fit_family_on_each(target, rig, seed, sizes, noise):
    rng = np.random.default_rng(seed)
    pose = look_at([0.7 + rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2), 0.6], [0.05, 0.02, 0.1])
    gt = project_corners(target, rig, A_SKEW, *pose)
    items = []
    for n in sizes:
        for f in target.families:
            u = gt[f.board_index]
            ids = np.sort(rng.choice(len(u), size=min(n, len(u)), replace=False))
            xy = u[ids] + noise * rng.normal(size=(len(ids), 2))
            items.append((target.boards[f.board_index], BoardCorners(ids, xy, np.zeros(len(ids), bool)), f.axis))
    together = fit_families(items)
    for (spec, corners, axis), b in zip(items, together):
        a = fit_family(spec, corners, axis)
        assert (a is None) == (b is None)
        if a is None:
            continue
        np.testing.assert_allclose(b.vp, a.vp, rtol=0, atol=1e-9)
        assert len(a.lines) == len(b.lines)
        assert max(_same_line(x, y) for x, y in zip(a.lines, b.lines)) < 1e-9
        assert b.line_rms_px == pytest.approx(a.line_rms_px, rel=1e-6, abs=1e-7)
        assert b.vp_rms == pytest.approx(a.vp_rms, rel=1e-6, abs=1e-12)
        assert all(np.array_equal(p, q) for p, q in zip(a.line_points, b.line_points))


def test_fit_families_of_nothing():
    assert fit_families([]) == []
