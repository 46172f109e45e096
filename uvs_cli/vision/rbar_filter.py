"""Causal filtering of R̄ across frames (past frames only): the ``*_filtered`` estimators'
alpha–beta filter on R̄'s group, run by the pipeline after ``measure``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from uvs_cli.geometry.depth import depth_ratios
from uvs_cli.status import Status
from uvs_cli.vision.measurement import FILTERED, VisionResult

__all__ = ["FILTER_GAINS", "RbarFilter", "filter_for"]

# gains measured on bench/bench_vision.py (0.8, 0.5 was the best of the pairs tried)
FILTER_GAINS = (0.8, 0.5)


def _expm(X: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a Taylor series (X small in practice)."""
    n = max(0, int(np.ceil(np.log2(max(np.linalg.norm(X, 1), 1e-300)))) + 1)
    Y = X / 2 ** n
    E, term = np.eye(3), np.eye(3)
    for k in range(1, 12):
        term = term @ Y / k
        E = E + term
    for _ in range(n):
        E = E @ E
    return E


def _logm_near_identity(M: np.ndarray) -> np.ndarray:
    """log M for M near I (a small similarity-transformed rotation), by inverse scaling and
    squaring: square roots (Denman–Beavers) until close to I, then the series of log(I+X)."""
    k = 0
    Y = M.copy()
    while np.linalg.norm(Y - np.eye(3), 1) > 0.1 and k < 20:
        Z, Yi = Y, np.eye(3)
        for _ in range(30):
            Z, Yi = 0.5 * (Z + np.linalg.inv(Yi)), 0.5 * (Yi + np.linalg.inv(Z))
        Y = Z
        k += 1
    X = Y - np.eye(3)
    L, P = np.zeros((3, 3)), np.eye(3)
    for j in range(1, 20):
        P = P @ X
        L = L + ((-1) ** (j + 1)) * P / j
    return L * 2 ** k


class RbarFilter:
    """Causal alpha–beta filter of R̄ on its group (R̄ = exp(Ω) R̄_prev, Ω = A ω^× A⁻¹ Δt).

    Hold one per replay in the pipeline and call ``update(result, t)`` on the frames in time
    order; it returns the result with the filtered R̄ (det 1) and α recomputed from it with the
    frame's own G. Invalid frames pass through unchanged; a gap longer than ``max_gap`` seconds
    since the last valid frame restarts the filter. Only past frames are used.
    """

    def __init__(self, gain_alpha: float = 0.5, gain_beta: float = 0.1, max_gap: float = 0.5):
        self.a, self.b, self.max_gap = gain_alpha, gain_beta, max_gap
        self.rbar: np.ndarray | None = None
        self.rate = np.zeros((3, 3))      # generator per second, log(R̄_k R̄_{k-1}⁻¹)/Δt
        self.t: float | None = None
        self._n = 0                       # frames since (re)start

    def reset(self) -> None:
        self.rbar, self.rate, self.t, self._n = None, np.zeros((3, 3)), None, 0

    def update(self, res: VisionResult, t: float) -> VisionResult:
        if res.status != Status.OK or res.rbar is None:
            return res
        if self.rbar is None or self.t is None or not (0 < t - self.t <= self.max_gap):
            self.rbar, self.rate, self.t, self._n = res.rbar.copy(), np.zeros((3, 3)), t, 1
            return res
        dt = t - self.t
        if self._n == 1:
            # second frame: start from the measured rate instead of a lagging zero rate
            self.rate = _logm_near_identity(res.rbar @ np.linalg.inv(self.rbar)) / dt
            if not np.all(np.isfinite(self.rate)):
                self.rate = np.zeros((3, 3))
            self.rbar, self.t, self._n = res.rbar.copy(), t, 2
            return res
        pred = _expm(self.rate * dt) @ self.rbar
        innov = _logm_near_identity(res.rbar @ np.linalg.inv(pred))
        if not np.all(np.isfinite(innov)):
            self.rbar, self.rate, self.t = res.rbar.copy(), np.zeros((3, 3)), t
            return res
        est = _expm(self.a * innov) @ pred
        est = est / np.cbrt(np.linalg.det(est))
        self.rate = self.rate + (self.b / dt) * innov
        self.rbar, self.t = est, t
        alpha = depth_ratios(res.G, est, res.points_des) if res.G is not None else res.alpha
        if alpha is None or not np.all(np.isfinite(alpha)) or np.any(alpha <= 0):
            return replace(res, rbar=est)
        return replace(res, rbar=est, alpha=alpha)


def filter_for(estimator: str) -> RbarFilter | None:
    """The causal filter the pipeline should run after ``measure`` for this estimator name
    (None: use the per-frame result as it is)."""
    return RbarFilter(FILTER_GAINS[0], FILTER_GAINS[1]) if estimator in FILTERED else None
