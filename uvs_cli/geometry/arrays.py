"""The numpy array types of uvs's annotations, named once (the geometry and control layers are
checked by ``mypy --strict``; every layer above uses the same names)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["FloatArray", "BoolArray", "IntArray"]

FloatArray = npt.NDArray[np.float64]   # every vector, matrix and stack of them (float64 throughout)
BoolArray = npt.NDArray[np.bool_]      # masks
IntArray = npt.NDArray[np.intp]        # indices
