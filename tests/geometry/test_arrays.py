"""geometry.arrays: unique and intersect are numpy's np.unique and np.intersect1d, value for
value and dtype for dtype, down to empty arrays and single values."""

import numpy as np
from hypothesis import given, strategies as st
from hypothesis.extra.numpy import arrays

from uvs_cli.geometry.arrays import intersect, median_rows, unique

ints = arrays(np.int64, st.integers(0, 40), elements=st.integers(-20, 20))


@given(ints)
def test_unique_is_numpys(a):
    got, want = unique(a), np.unique(a)
    assert got.dtype == want.dtype and np.array_equal(got, want)


@given(ints, ints)
def test_intersect_is_numpys(a, b):
    got, want = intersect(a, b), np.intersect1d(a, b)
    assert got.dtype == want.dtype and np.array_equal(got, want)


def test_unique_of_a_grid_and_a_list():
    assert unique([[3, 1], [3, 2]]).tolist() == [1, 2, 3]
    assert intersect([5, 1, 5], [5, 7]).tolist() == [5]
    assert intersect([], [1]).size == 0


floats = st.one_of(st.floats(-1e6, 1e6), st.just(float("nan")), st.just(0.0), st.just(-0.0))


@given(st.integers(1, 5).flatmap(lambda m: arrays(np.float64, st.tuples(st.integers(0, 4), st.just(m)),
                                                   elements=floats)))
def test_median_rows_is_numpys(x):
    got, want = median_rows(x), np.median(x, axis=1)
    assert got.shape == want.shape and np.array_equal(got, want, equal_nan=True)
