"""Translation error (26)–(27)."""

from __future__ import annotations

import numpy as np

from .arrays import FloatArray

__all__ = ["translation_error"]


def translation_error(p_i: FloatArray, p_des_i: FloatArray, alpha_i: float) -> FloatArray:
    """e = p_e - p_e* = [u_i - u_i*, v_i - v_i*, -ln α_i], (26)–(27)."""
    return np.array([p_i[0] - p_des_i[0], p_i[1] - p_des_i[1], -np.log(alpha_i)])
