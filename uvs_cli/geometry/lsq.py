"""Levenberg–Marquardt for the small nonlinear least-squares fits of the vision layer.

Every fit that uses it supplies an exact Jacobian, the directions of its gauge (parameter
changes that leave every residual unchanged, such as the common scale of homogeneous
quantities) and a map to its canonical gauge. The solver then

- steps only across the gauge: the normal equations get Q Qᵀ (Q an orthonormal basis of the
  gauge directions, scaled like JᵀJ) added, which makes them regular without changing the step
  in any other direction, and after each step the parameters are moved back to the canonical
  gauge, so the parameters (not only the residuals) have one well-defined optimum;
- stops on a convergence test, not only on the iteration cap: when the gradient is orthogonal
  to the residual to ``gtol`` (MINPACK's cosine test), when a step is below ``xtol`` relative
  to the parameters, or when no step can lower the cost any more and the Gauss–Newton step
  predicts a decrease below rounding level. The result says which (``converged``), so a fit
  that ran out of iterations is never mistaken for an optimum.

Iterating to a tight tolerance is what makes the answer independent of the path taken: two
machines whose BLAS round differently take different steps, but arrive at the same optimum to
within its conditioning instead of wherever an iteration cap stopped them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

ResidualFn = Callable[[np.ndarray, bool], tuple[np.ndarray, np.ndarray | None]]


@dataclass(frozen=True)
class LsqResult:
    x: np.ndarray
    cost: float            # Σ r²
    n_residuals: int
    iterations: int
    converged: bool
    reason: str            # "gradient" | "step" | "no_decrease" | "max_iterations" | "not_finite"


def levenberg_marquardt(fun: ResidualFn, x0: np.ndarray,
                        gauge: Callable[[np.ndarray], np.ndarray] | None = None,
                        canonical: Callable[[np.ndarray], np.ndarray] | None = None,
                        max_iterations: int = 50, xtol: float = 1e-12, gtol: float = 1e-12,
                        lam0: float = 1e-4) -> LsqResult:
    """Minimise ‖r(x)‖² where ``fun(x, jac)`` returns (r, J or None).

    ``gauge(x)``: (k, n) rows spanning the gauge directions at x (J gᵀ = 0 exactly);
    ``canonical(x)``: the same point of the orbit in the canonical gauge.
    """
    canon = canonical or (lambda v: v)
    x = canon(np.asarray(x0, float).copy())
    r, J = fun(x, True)
    cost = float(r @ r)
    if not np.isfinite(cost):
        return LsqResult(x, cost, len(r), 0, False, "not_finite")
    lam = lam0
    n = len(x)
    for it in range(1, max_iterations + 1):
        g = J.T @ r
        # MINPACK gtol: largest cosine between r and a column of J
        col = np.sqrt(np.einsum("ij,ij->j", J, J))
        rn = np.sqrt(cost)
        if rn == 0.0 or np.max(np.abs(g) / np.maximum(col * rn, 1e-300)) <= gtol:
            return LsqResult(x, cost, len(r), it - 1, True, "gradient")
        A = J.T @ J
        d = np.diag(A).copy()
        if gauge is not None:
            Q, _ = np.linalg.qr(np.asarray(gauge(x), float).T)
            A = A + (np.trace(A) / n) * (Q @ Q.T)
        gn = np.linalg.solve(A, -g)                    # Gauss–Newton step (across the gauge)
        predicted = -float(g @ gn)                     # its predicted decrease of the cost
        if predicted <= 1e-15 * cost:
            return LsqResult(x, cost, len(r), it - 1, True, "no_decrease")
        while True:
            step = gn if lam == 0.0 else np.linalg.solve(A + lam * np.diag(d), -g)
            cand = canon(x + step)
            rc = fun(cand, False)[0]
            cc = float(rc @ rc)
            if np.isfinite(cc) and cc <= cost:
                break
            lam = max(lam * 10.0, 1e-8)
            if lam > 1e8:
                # no step lowers the cost: at the rounding floor if Gauss–Newton predicted
                # next to nothing, otherwise stuck
                ok = predicted <= 1e-10 * cost
                return LsqResult(x, cost, len(r), it, ok, "no_decrease")
        small = np.linalg.norm(step) <= xtol * (np.linalg.norm(x) + xtol)
        x, cost = cand, cc
        lam = lam / 10.0 if lam > 1e-10 else 0.0
        r, J = fun(x, True)
        if small:
            return LsqResult(x, cost, len(r), it, True, "step")
    return LsqResult(x, cost, len(r), max_iterations, False, "max_iterations")
