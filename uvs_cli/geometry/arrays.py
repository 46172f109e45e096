"""The numpy array types of uvs's annotations, named once (the geometry and control layers are
checked by ``mypy --strict``; every layer above uses the same names)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["FloatArray", "BoolArray", "IntArray", "unique", "intersect", "median_rows"]

FloatArray = npt.NDArray[np.float64]   # every vector, matrix and stack of them (float64 throughout)
BoolArray = npt.NDArray[np.bool_]      # masks
IntArray = npt.NDArray[np.intp]        # indices


def unique(a: npt.ArrayLike) -> npt.NDArray[np.generic]:
    """``np.unique(a)``: the values of ``a``, sorted, each once (integers; what uvs asks it of).
    Not numpy's own: since numpy 2.3 its first plain call imports numpy.ma (25 ms of a
    replay's start-up, in the process whose first frame waits on it)."""
    v = np.sort(np.asarray(a).ravel())
    keep = np.ones(v.shape, dtype=bool)
    np.not_equal(v[1:], v[:-1], out=keep[1:])
    return v[keep]


def intersect(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.generic]:
    """``np.intersect1d(a, b)``: the values in both, sorted, each once (without numpy.ma: unique)."""
    ua, ub = unique(a), unique(b)
    if ub.size == 0:
        return ua[:0]
    at = np.minimum(np.searchsorted(ub, ua), ub.size - 1)
    out: npt.NDArray[np.generic] = ua[ub[at] == ua]
    return out


def median_rows(x: npt.ArrayLike) -> FloatArray:
    """``np.median(x, axis=1)`` of a 2-D float array, to the bit: a row's middle value, or the
    mean of its two middle ones; nan for a row holding a nan (without numpy.ma: unique)."""
    s = np.sort(np.asarray(x, dtype=float), axis=1)
    h = s.shape[1] // 2
    mid: FloatArray = s[:, h] if s.shape[1] % 2 else (s[:, h - 1] + s[:, h]) / 2
    return np.where(np.isnan(s[:, -1]), np.nan, mid)
