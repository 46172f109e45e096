"""Levenberg–Marquardt for the small nonlinear least-squares fits of the vision layer.

Every fit that uses it supplies an exact Jacobian, the directions of its gauge (parameter
changes that leave every residual unchanged, such as the common scale of homogeneous
quantities) and a map to its canonical gauge. The solver then

- steps only across the gauge: the normal equations get Q Qᵀ (Q an orthonormal basis of the
  gauge directions, scaled like JᵀJ) added, which makes them regular without changing the step
  in any other direction, and after each step the parameters are moved back to the canonical
  gauge, so the parameters (not only the residuals) have one well-defined optimum;
- stops on a convergence test, not only on the iteration cap: when the undamped (Newton, or
  Gauss–Newton) step, the solver's own estimate of the distance to the optimum, is below
  ``xtol`` relative to the parameters; that step is then taken. With the exact Hessian term
  the convergence is quadratic, so the optimum is then reached to rounding level. A test on
  the gradient's size alone would not do: along a weakly determined direction the gradient
  is tiny while the parameters are still far off. The result says why it stopped
  (``converged``), so a fit that ran out of iterations is never mistaken for an optimum.

Iterating to a tight tolerance is what makes the answer independent of the path taken: two
machines whose BLAS round differently take different steps, but arrive at the same optimum to
within its conditioning instead of wherever an iteration cap stopped them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, cast

import numpy as np
import numpy.typing as npt

from .arrays import FloatArray, IntArray

ResidualFn = Callable[[FloatArray, bool], tuple[FloatArray, FloatArray | None]]
BatchResidualFn = Callable[[FloatArray, IntArray, bool], tuple[FloatArray, FloatArray | None]]


@dataclass(frozen=True)
class LsqResult:
    x: FloatArray
    cost: float            # Σ r²
    n_residuals: int
    iterations: int
    converged: bool
    reason: str            # "gradient" (zero residual) | "step" | "floor" | "no_decrease" |
                           # "max_iterations" | "aborted" | "not_finite"


def _solve(A: npt.NDArray[np.floating[Any]], b: FloatArray) -> FloatArray:
    """np.linalg.solve, whose float64 result numpy's stubs widen to any floating type."""
    return cast(FloatArray, np.linalg.solve(A, b))


def _solve_or_nan(A: npt.NDArray[np.floating[Any]], b: FloatArray) -> FloatArray:
    """_solve, or NaN where A is exactly singular (the fit then ends as not_finite, or the damped
    step is refused, as for any step that is not finite) instead of raising: whether a nearly
    singular normal matrix (views that repeat one another) is exactly singular depends on the
    CPU's rounding."""
    try:
        return _solve(A, b)
    except np.linalg.LinAlgError:
        return np.full(np.shape(b), np.nan)


def _solve_batch(A: npt.NDArray[np.floating[Any]], b: FloatArray) -> FloatArray:
    """np.linalg.solve of a stack of problems; a singular one gets a NaN solution (its problem
    then ends as not_finite, as a singular step does alone) instead of failing the others."""
    try:
        return _solve(A, b)
    except np.linalg.LinAlgError:
        out = np.full(np.broadcast_shapes(A.shape[:-2], b.shape[:-2]) + b.shape[-2:], np.nan)
        for i in range(len(out)):
            try:
                out[i] = np.linalg.solve(A[i], b[i])
            except np.linalg.LinAlgError:
                pass
        return out


def _with_jacobian(fun: ResidualFn, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(r, J) at x: a residual function asked for its Jacobian must give one."""
    r, J = fun(x, True)
    if J is None:
        raise TypeError("a residual function asked for its Jacobian returned None")
    return r, J


def _with_jacobians(fun: BatchResidualFn, X: FloatArray, idx: IntArray) -> tuple[FloatArray, FloatArray]:
    """_with_jacobian of the problems ``idx`` at X."""
    R, J = fun(X, idx, True)
    if J is None:
        raise TypeError("a residual function asked for its Jacobians returned None")
    return R, J


GEODESIC_H = 0.1          # finite-difference step along the velocity, as a fraction of it
GEODESIC_MAX_RATIO = 0.75  # Transtrum's α: an acceleration larger than this share of the step
                           # means the quadratic model of the path does not hold there: not used


def _geodesic_half(fun: ResidualFn, x: FloatArray, r: FloatArray, J: FloatArray, M: FloatArray,
                   v: FloatArray) -> FloatArray:
    """½ a, the geodesic acceleration's share of the step, for the velocity v (the damped
    step) and the damped normal matrix M: a = −M⁻¹ Jᵀ r_vv, with r_vv the second directional
    derivative of the residuals along v, (2/h)((r(x + h v) − r(x))/h − J v). Zero where it is
    not finite or not small against v."""
    h = GEODESIC_H
    rv = fun(x + h * v, False)[0]
    rvv = (2.0 / h) * ((rv - r) / h - J @ v)
    a = _solve_or_nan(M, -(J.T @ rvv))
    if not np.all(np.isfinite(a)) or np.linalg.norm(a) > GEODESIC_MAX_RATIO * np.linalg.norm(v):
        return np.zeros_like(v)
    return 0.5 * a


def levenberg_marquardt(fun: ResidualFn, x0: FloatArray,
                        gauge: Callable[[FloatArray], FloatArray] | None = None,
                        canonical: Callable[[FloatArray], FloatArray] | None = None,
                        second_order: Callable[[FloatArray, FloatArray], FloatArray] | None = None,
                        abort: Callable[[FloatArray], bool] | None = None,
                        max_iterations: int = 50, xtol: float = 1e-10,
                        lam0: float = 1e-4, geodesic: bool = False) -> LsqResult:
    """Minimise ‖r(x)‖² where ``fun(x, jac)`` returns (r, J or None).

    ``gauge(x)``: (k, n) rows spanning the gauge directions at x (J gᵀ = 0 exactly);
    ``canonical(x)``: the same point of the orbit in the canonical gauge;
    ``second_order(x, r)``: Σ r_i ∇²r_i at the x last evaluated with its Jacobian, which makes
    the steps Newton's (quadratic convergence where Gauss–Newton creeps: weakly determined
    directions with non-zero residuals). Where it makes the model indefinite (far from the
    optimum), Gauss–Newton is used for that iteration.
    """
    canon = canonical or (lambda v: v)
    x = canon(np.asarray(x0, float).copy())
    r, J = _with_jacobian(fun, x)
    cost = float(r @ r)
    if not np.isfinite(cost):
        return LsqResult(x, cost, len(r), 0, False, "not_finite")
    lam = lam0
    n = len(x)
    prev_trusted: float | None = None
    for it in range(1, max_iterations + 1):
        if cost == 0.0:
            return LsqResult(x, cost, len(r), it - 1, True, "gradient")
        g = J.T @ r
        JtJ = J.T @ J
        d = np.diag(JtJ).copy()
        P = 0.0
        if gauge is not None:
            Q, _ = np.linalg.qr(np.asarray(gauge(x), float).T)
            P = (np.trace(JtJ) / n) * (Q @ Q.T)
        A = JtJ + P
        step0: FloatArray | None = None
        if second_order is not None:
            A2 = A + second_order(x, r)
            try:                                       # Newton where its model is convex
                L = np.linalg.cholesky(A2)
                step0 = -_solve(L.T, _solve(L, g))
                A = A2
            except np.linalg.LinAlgError:
                step0 = None
        if step0 is None:
            step0 = _solve_or_nan(A, -g)               # Gauss–Newton step (across the gauge)
        if not np.all(np.isfinite(step0)):
            return LsqResult(x, cost, len(r), it - 1, False, "not_finite")
        if np.linalg.norm(step0) <= xtol * (np.linalg.norm(x) + xtol):
            # the undamped step estimates the distance to the optimum: within xtol, take it
            # (its cost change is below what the cost can resolve) and stop
            x = canon(x + step0)
            r, J = _with_jacobian(fun, x)
            return LsqResult(x, float(r @ r), len(r), it, True, "step")
        # a step whose predicted decrease is within a few hundred roundings of the cost (each
        # residual is good to ~1e-16 of the pixel coordinates, so the cost to ~1e-13 of itself)
        # cannot be judged by the cost: that close to the optimum the convex model is trusted.
        # There the steps shrink quadratically down to the rounding floor of the gradient; a
        # step that no longer shrinks (by half) means the floor is reached: converged.
        trust_model = -float(g @ step0) <= 1e-10 * cost
        if trust_model:
            norm = float(np.linalg.norm(step0))
            x = canon(x + step0)
            r, J = _with_jacobian(fun, x)
            cost = float(r @ r)
            if abort is not None and abort(x):
                return LsqResult(x, cost, len(r), it, False, "aborted")
            if prev_trusted is not None and norm > 0.5 * prev_trusted:
                return LsqResult(x, cost, len(r), it, True, "floor")
            prev_trusted = norm
            continue
        prev_trusted = None
        while True:
            M = A if lam == 0.0 else A + lam * np.diag(d)
            step = step0 if lam == 0.0 else _solve_or_nan(M, -g)
            if geodesic and np.all(np.isfinite(step)):
                step = step + _geodesic_half(fun, x, r, J, M, step)
            cand = canon(x + step)
            rc = fun(cand, False)[0]
            cc = float(rc @ rc)
            if np.isfinite(cc) and cc <= cost:
                break
            lam = max(lam * 10.0, 1e-8)
            if lam > 1e8:                              # no step lowers the cost
                return LsqResult(x, cost, len(r), it, False, "no_decrease")
        x, cost = cand, cc
        lam = lam / 10.0 if lam > 1e-10 else 0.0
        r, J = _with_jacobian(fun, x)
        if abort is not None and abort(x):
            return LsqResult(x, cost, len(r), it, False, "aborted")
    return LsqResult(x, cost, len(r), max_iterations, False, "max_iterations")


def levenberg_marquardt_batch(fun: BatchResidualFn, X0: FloatArray, max_iterations: int = 50,
                              xtol: float = 1e-10, lam0: float = 1e-4, geodesic: bool = False,
                              gauge: Callable[[FloatArray], FloatArray] | None = None,
                              canonical: Callable[[FloatArray], FloatArray] | None = None
                              ) -> list[LsqResult]:
    """levenberg_marquardt (no second-order term, no abort) on k independent problems at
    once: ``fun(X, idx, jac)`` returns the residuals (len(idx), m) and Jacobians
    (len(idx), m, n) of problems ``idx`` at their parameters X (len(idx), n), every problem
    with the same m (pad with zero rows); ``gauge(X)`` (k, g, n) the gauge directions of each
    and ``canonical(X)`` each one's canonical point, as levenberg_marquardt's, for rows of X.

    Each problem takes exactly the decisions it takes alone (the same damping, accepted and
    refused steps, convergence test and iteration count); only the arithmetic is shared, so a
    problem's answer differs from levenberg_marquardt's by rounding alone. What it saves is
    the interpreter's overhead, which is most of the cost of a small fit: k problems of ~400
    residuals and ~20 parameters cost about as much as two or three alone."""
    canon = canonical or (lambda v: v)
    X = canon(np.array(X0, dtype=float, copy=True))
    k, n = X.shape
    every = np.arange(k)
    R, J = _with_jacobians(fun, X, every)
    cost = np.einsum("km,km->k", R, R)
    lam = np.full(k, float(lam0))
    prev = np.full(k, np.nan)            # the last trusted step's norm (nan: none)
    it = np.zeros(k, int)
    out: list[LsqResult | None] = [None] * k
    for i in np.flatnonzero(~np.isfinite(cost)):
        out[i] = LsqResult(X[i].copy(), float(cost[i]), R.shape[1], 0, False, "not_finite")
    start = np.array([o is None for o in out])   # at the start of an iteration
    retry = np.zeros(k, bool)                    # trying damped steps
    G = np.zeros((k, n))
    A = np.zeros((k, n, n))
    D = np.zeros((k, n))
    S0 = np.zeros((k, n))
    kind = np.zeros(k, int)                      # why a Jacobian is wanted: 1 step, 2 trusted, 3 accepted

    def done(i: int | np.intp, iterations: int, converged: bool, reason: str) -> None:
        out[i] = LsqResult(X[i].copy(), float(cost[i]), R.shape[1], iterations, converged, reason)
        start[i] = retry[i] = False

    while start.any() or retry.any():
        need = np.zeros(k, bool)
        s = np.flatnonzero(start)
        if s.size:
            it[s] += 1
            for i in s[it[s] > max_iterations]:
                done(i, max_iterations, False, "max_iterations")
            s = s[it[s] <= max_iterations]
            for i in s[cost[s] == 0.0]:
                done(i, int(it[i]) - 1, True, "gradient")
            s = s[cost[s] != 0.0]
        if s.size:
            Js, rs = J[s], R[s]
            Jt = Js.transpose(0, 2, 1)
            G[s] = (Jt @ rs[..., None])[..., 0]
            A[s] = Jt @ Js
            D[s] = np.diagonal(A[s], axis1=1, axis2=2)
            if gauge is not None:                # across the gauge only, as levenberg_marquardt
                Q = np.linalg.qr(np.asarray(gauge(X[s]), float).transpose(0, 2, 1))[0]
                A[s] = A[s] + (np.trace(A[s], axis1=1, axis2=2) / n)[:, None, None] * (Q @ Q.transpose(0, 2, 1))
            S0[s] = _solve_batch(A[s], -G[s][..., None])[..., 0]
            start[s] = False
            bad = ~np.all(np.isfinite(S0[s]), axis=1)
            for i in s[bad]:
                done(i, int(it[i]) - 1, False, "not_finite")
            s = s[~bad]
            norm0 = np.linalg.norm(S0[s], axis=1)
            small = norm0 <= xtol * (np.linalg.norm(X[s], axis=1) + xtol)
            trust = ~small & (-np.einsum("kn,kn->k", G[s], S0[s]) <= 1e-10 * cost[s])
            for sel, code in ((small, 1), (trust, 2)):
                idx = s[sel]
                X[idx] = canon(X[idx] + S0[idx])
                need[idx], kind[idx] = True, code
            tr = s[trust]
            floor = tr[np.isfinite(prev[tr]) & (norm0[trust] > 0.5 * prev[tr])]
            prev[tr] = norm0[trust]
            kind[floor] = 4                      # trusted, and the steps stopped shrinking
            rest = s[~small & ~trust]
            prev[rest] = np.nan
            retry[rest] = True
        t = np.flatnonzero(retry)
        if t.size:
            M = A[t] + (lam[t][:, None, None] * (D[t][:, :, None] * np.eye(n)))
            undamped = lam[t] == 0.0
            M[undamped] = A[t][undamped]
            step = _solve_batch(M, -G[t][..., None])[..., 0]
            step[undamped] = S0[t][undamped]
            if geodesic:
                step = step + _geodesic_half_batch(fun, X[t], t, R[t], J[t], M, step)
            cand = canon(X[t] + step)
            rc = fun(cand, t, False)[0]
            cc = np.einsum("km,km->k", rc, rc)
            ok = np.isfinite(cc) & (cc <= cost[t])
            acc = t[ok]
            X[acc], cost[acc] = cand[ok], cc[ok]
            lam[acc] = np.where(lam[acc] > 1e-10, lam[acc] / 10.0, 0.0)
            retry[acc] = False
            need[acc], kind[acc] = True, 3
            rej = t[~ok]
            lam[rej] = np.maximum(lam[rej] * 10.0, 1e-8)
            for i in rej[lam[rej] > 1e8]:
                done(i, int(it[i]), False, "no_decrease")
        q = np.flatnonzero(need)
        if q.size:
            R[q], J[q] = _with_jacobians(fun, X[q], q)
            for i in q:
                if kind[i] in (1, 2, 4):
                    cost[i] = float(R[i] @ R[i])
                if kind[i] == 1:
                    done(i, int(it[i]), True, "step")
                elif kind[i] == 4:
                    done(i, int(it[i]), True, "floor")
                else:
                    start[i] = True
    finished = [o for o in out if o is not None]
    assert len(finished) == k      # every problem ends in done() or as not_finite
    return finished


def _geodesic_half_batch(fun: BatchResidualFn, X: FloatArray, idx: IntArray, R: FloatArray,
                         J: FloatArray, M: FloatArray, V: FloatArray) -> FloatArray:
    """_geodesic_half of each problem ``idx`` (rows of X, R, J, M, V)."""
    h = GEODESIC_H
    rv = fun(X + h * V, idx, False)[0]
    rvv = (2.0 / h) * ((rv - R) / h - (J @ V[..., None])[..., 0])
    a = _solve_batch(M, -(J.transpose(0, 2, 1) @ rvv[..., None]))[..., 0]
    keep = np.all(np.isfinite(a), axis=1) & (np.linalg.norm(a, axis=1) <= GEODESIC_MAX_RATIO * np.linalg.norm(V, axis=1))
    return np.where(keep[:, None], 0.5 * a, 0.0)
