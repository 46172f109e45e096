"""Zhang's calibration model over many views of one rig: one A, the rig, each view's pose.

The model (maximum likelihood on the corners):

- one camera matrix A, upper triangular (fx, fy, skew, cx, cy), for every view of the log;
- the rig: each board's pose (R_b, t_b) in the frame of a reference board, the same in every
  view (the boards are glued to one body). The reference board's frame is the rig's frame, so
  nothing is left free: metric boards fix the scale, the reference board the frame (the gauge);
- each view's pose (R_v, t_v) of the rig in that camera: X = R_v (R_b g + t_b) + t_v for a
  corner g of board b;
- residuals: the reprojection error of every corner of every view, each board's corners
  weighted by 1/σ of that board in that image (vision.pinhole.board_weights), so the normal
  matrix is the Fisher information.

It is solved by variable projection: for given A and rig (θ, 5 + 6 per extra board) every
view's pose is its own small problem, solved for all views at once (geometry.lsq's batch
solver, with its convergence test); the outer fit over θ (geometry.lsq.levenberg_marquardt)
sees the residuals at those poses, with the Jacobian J_θ − J_p (J_pᵀJ_p)⁻¹ J_pᵀ J_θ (per view).
At the inner optimum (J_pᵀ r = 0) that Jacobian gives the exact gradient J_θᵀ r, and its normal
matrix is the joint problem's Gauss–Newton normal matrix with the poses eliminated (the Schur
complement), so the outer optimum is the joint maximum-likelihood one, and (J_redᵀJ_red)⁻¹ is
the covariance of θ with every pose marginalised. The start is Zhang's closed form over every
homography (geometry.zhang.zhang_intrinsics), with the poses read off them; or, for a refit of
a growing set of views (``WarmStart``), the last fit's A and rig with its views' poses, which is
where the new optimum is nearest (a causal estimate refits after its information has grown by a
constant factor, so the optimum moves by about a σ). Both are run to the same convergence test,
so they reach the same optimum to its tolerance; a warm fit that does not converge is run again
from the closed form.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from uvs_cli.geometry.lsq import levenberg_marquardt, levenberg_marquardt_batch
from uvs_cli.geometry.se3 import (exp_and_left_jacobian_so3_batch, exp_so3_batch, nearest_rotation,
                                  rotation_jacobian_batch, rows_times_batch)
from uvs_cli.geometry.zhang import plane_pose, zhang_intrinsics
from uvs_cli.vision.features import similarity

MAX_ITERATIONS = 100
INNER_ITERATIONS = 50
INNER_XTOL = 1e-13     # the poses to rounding level, so the outer fit sees a smooth cost


@dataclass(frozen=True)
class ViewBoard:
    """One board in one image: what the fit reads."""
    index: int              # the board's index in the target
    grid: np.ndarray        # (n,3) its corners in board metres, z = 0
    obs: np.ndarray         # (n,2) their pixels
    H: np.ndarray           # the plane-to-image homography (vision.features.board_homography)
    weight: float           # 1/σ (px) of its corners


@dataclass(frozen=True)
class CameraView:
    """The boards of one image (at least one)."""
    boards: tuple[ViewBoard, ...]


@dataclass(frozen=True)
class SelfCalFit:
    A: np.ndarray                    # (3,3), A[2,2] = 1
    rig: dict                        # board index -> (R_b, t_b) in the reference board's frame
    poses: tuple                     # per view: (R_v, t_v) of the rig, or None (view not used)
    info: np.ndarray                 # Fisher information of θ (poses marginalised), θ's units
    f0: float                        # θ's A part is (fx, fy, skew, cx, cy) / f0
    rms_px: float
    iterations: int
    converged: bool
    reference: int                   # the reference board
    boards: tuple[int, ...]          # the boards in the fit (reference first)
    view_info: tuple = field(default=(), repr=False)   # per used view: its share of ``info``
    chi2: float = 0.0                # Σ of the weighted residuals squared at the optimum ...
    dof: int = 0                     # ... and its degrees of freedom (residuals − parameters)

    @property
    def variance_factor(self) -> float:
        """χ²/ν when the corners fit worse than their σ say (else 1): the factor by which the
        information's covariance understates the scatter of the data. A faces target's σ is a
        nominal one (its lattice points are exact on the face's homography, so no residual of
        one view measures it), and real faces that are not quite the rectangles they were given
        as, or not quite one rigid body, fit their rig to a pixel where σ says a tenth of one:
        ViSP castel's Â was 47 px off in cy at a 1σ of 0.25 px before this factor."""
        return max(1.0, self.chi2 / self.dof) if self.dof > 0 else 1.0

    def covariance_A(self) -> np.ndarray:
        """(5,5) covariance of (fx, fy, skew, cx, cy) in px², the rig and poses marginalised,
        scaled by ``variance_factor``; inf on the diagonal where the information is singular."""
        return a_covariance(self.info, self.f0) * self.variance_factor


def a_covariance(info: np.ndarray, f0: float) -> np.ndarray:
    """(5,5) covariance (px²) of A's parameters from the information of θ (a_covariance of a
    singular information is inf on its diagonal)."""
    try:
        C = np.linalg.inv(info)[:5, :5] * f0 ** 2
    except np.linalg.LinAlgError:
        return np.diag(np.full(5, np.inf))
    if not np.all(np.isfinite(C)) or np.any(np.diag(C) <= 0):
        return np.diag(np.full(5, np.inf))
    return C


def _boards_in_fit(views: Sequence[CameraView]) -> tuple[int, tuple[int, ...]]:
    """The reference board (the first view's board with the most corners, the desired image's
    for a log) and the boards seen in some view together with it: only those have a rig pose
    the views determine."""
    first = next(v.boards for v in views if v.boards)
    ref = max(first, key=lambda b: (len(b.grid), -b.index)).index
    linked = {ref}
    for v in views:
        idx = {b.index for b in v.boards}
        if ref in idx:
            linked |= idx
    return ref, (ref,) + tuple(sorted(linked - {ref}))


@dataclass
class _Problem:
    """The views as padded arrays (V views × n corners, padding weighted zero) and the model."""
    f0: float
    slots: tuple[int, ...]           # board index of each rig slot (slot 0 = reference)
    Rb0: np.ndarray                  # (K,3,3) rig rotations at the start (slot 0: I)
    grid: np.ndarray                 # (V,n,3)
    obs: np.ndarray                  # (V,n,2)
    wt: np.ndarray                   # (V,n) 1/σ, 0 for padding
    slot: np.ndarray                 # (V,n) rig slot of each corner
    Rv0: np.ndarray                  # (V,3,3) view rotations the inner parameters are relative to
    tv: np.ndarray                   # (V,3) the current view translations
    _cache: tuple | None = None      # the last reduced() call: (θ, views, jac) and its answer
    # where the view poses (Rv0, tv) were last solved: (θ, views) as bytes
    _base_at: tuple[bytes, bytes] | None = None
    # the last reduced Jacobian's first-order pose response: where ((θ, views) as bytes), θ, and
    # ∂Y*/∂θ (V,6,nθ) there; a trial θ near it starts its poses at the predicted ones
    _response: tuple | None = None
    _rig_at: tuple | None = None     # the last rig() call: ((θ, R_b0) as bytes, its answer)

    @property
    def n_theta(self) -> int:
        return 5 + 6 * (len(self.slots) - 1)

    def rig(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K,3,3) R_b, (K,3) t_b, (K,3,3) J_l(ω_b) of the rig slots at θ (read-only: kept for
        the next call at the same θ, as every evaluation of an inner pose fit is)."""
        key = (theta.tobytes(), self.Rb0.tobytes())
        if self._rig_at is None or self._rig_at[0] != key:
            out = self._rig(theta)
            for a in out:
                a.flags.writeable = False
            self._rig_at = (key, out)
        return self._rig_at[1]

    def _rig(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        K = len(self.slots)
        w = np.zeros((K, 3))
        t = np.zeros((K, 3))
        if K > 1:
            w[1:] = theta[5:].reshape(-1, 6)[:, :3]
            t[1:] = theta[5:].reshape(-1, 6)[:, 3:]
        E, Jl = exp_and_left_jacobian_so3_batch(w)     # their shared terms once
        return E @ self.Rb0, t, Jl

    def camera(self, theta: np.ndarray) -> np.ndarray:
        a = theta[:5] * self.f0
        return np.array([[a[0], a[2], a[3]], [0.0, a[1], a[4]], [0.0, 0.0, 1.0]])

    def evaluate(self, theta: np.ndarray, Y: np.ndarray, idx: np.ndarray, jac: bool, jac_theta: bool = True):
        """Residuals (k, 2n) of views ``idx`` at θ and their poses Y (k,6) = (ω_v, t_v), R_v =
        exp(ω_v) R_v0; with jac, J_θ (k,2n,nθ) (None unless jac_theta) and J_p (k,2n,6)."""
        k = len(idx)
        A = self.camera(theta)
        Rb, tb, Jlb = self.rig(theta)
        s = self.slot[idx]
        g = self.grid[idx]
        P = g @ Rb[0].T                                         # R_b g
        for j in range(1, len(self.slots)):
            P = np.where((s == j)[..., None], g @ Rb[j].T, P)
        Prig = P + tb[s]
        if jac:
            Ev, Jl = exp_and_left_jacobian_so3_batch(Y[:, :3])
        else:
            Ev = exp_so3_batch(Y[:, :3])
        Rv = Ev @ self.Rv0[idx]
        RP = Prig @ Rv.transpose(0, 2, 1)
        X = RP + Y[:, None, 3:]
        q = X @ A.T
        w = 1.0 / q[..., 2]
        uv = q[..., :2] * w[..., None]
        wm = self.wt[idx]
        r = (wm[..., None] * (uv - self.obs[idx])).reshape(k, -1)
        if not jac:
            return r, None, None
        n = g.shape[1]
        DA = np.broadcast_to(A[:2], (k, n, 2, 3)).copy()      # ∂uv/∂X = w (A_12 − uv ⊗ e3)
        DA[..., 2] -= uv
        DA *= w[..., None, None]
        Wm = wm[..., None, None]
        Jp = np.zeros((k, n, 2, 6))
        Jp[..., :3] = rotation_jacobian_batch(DA, RP, Jl)       # X = exp(ω_v)R_v0 Prig + t_v
        Jp[..., 3:] = DA
        Jp *= Wm                                                # in place: a refit's arrays are MBs
        Jp = Jp.reshape(k, 2 * n, 6)
        if not jac_theta:
            return r, None, Jp
        Jt = np.zeros((k, n, 2, self.n_theta))
        fw = self.f0 * w
        Jt[..., 0, 0], Jt[..., 1, 1], Jt[..., 0, 2] = fw * X[..., 0], fw * X[..., 1], fw * X[..., 1]
        Jt[..., 0, 3], Jt[..., 1, 4] = fw * X[..., 2], fw * X[..., 2]
        DAR = rows_times_batch(DA, Rv)                          # ∂uv/∂Prig
        for j in range(1, len(self.slots)):                     # rig: Prig = exp(ω_b)R_b0 g + t_b
            m = (s == j)[..., None, None]
            o = 5 + 6 * (j - 1)
            Jt[..., o:o + 3] = np.where(m, rotation_jacobian_batch(DAR, P, Jlb[j]), 0.0)
            Jt[..., o + 3:o + 6] = np.where(m, DAR, 0.0)
        Jt *= Wm
        return r, Jt.reshape(k, 2 * n, -1), Jp

    def solve_poses(self, theta: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """The views' poses at θ (all at once, each its own problem), stored as the new base.
        Started where the last reduced Jacobian predicts them (Y*(θ₀) + ∂Y*/∂θ (θ − θ₀), when the
        stored poses are still those of its θ₀: a trial step of the outer fit), else at the
        stored poses; either way solved to INNER_XTOL, so only the iterations differ."""
        if self._base_at == (theta.tobytes(), idx.tobytes()):
            # solved at this very θ already (the outer fit's Jacobian at the step it just
            # accepted, whose cost solved the poses there): an inner fit from its own optimum
            # would only confirm it, at two evaluations of every view
            return np.concatenate([np.zeros((len(idx), 3)), self.tv[idx]], axis=1)
        Y0 = np.zeros((len(idx), 6))
        Y0[:, 3:] = self.tv[idx]
        r = self._response
        if r is not None and r[0] == self._base_at and r[0][1] == idx.tobytes():
            Y0 += r[2] @ (theta - r[1])

        def fun(Y, q, jac):
            r, _, Jp = self.evaluate(theta, Y, idx[q], jac, jac_theta=False)
            return r, Jp
        fits = levenberg_marquardt_batch(fun, Y0, max_iterations=INNER_ITERATIONS, xtol=INNER_XTOL)
        Y = np.array([f.x for f in fits])
        self.Rv0[idx] = exp_so3_batch(Y[:, :3]) @ self.Rv0[idx]
        self.tv[idx] = Y[:, 3:]
        self._base_at = (theta.tobytes(), idx.tobytes())
        Y[:, :3] = 0.0
        return Y

    def reduced(self, theta: np.ndarray, jac: bool, idx: np.ndarray | None = None):
        """Residuals at θ with every view's pose at its optimum, and the reduced Jacobian
        (per view, (k,2n,nθ)): J_θ − J_p (J_pᵀJ_p)⁻¹ J_pᵀ J_θ."""
        idx = np.arange(len(self.grid)) if idx is None else idx
        key = (theta.tobytes(), idx.tobytes(), jac)
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        out = self._reduced(theta, jac, idx)
        self._cache = (key, out)
        return out

    def _reduced(self, theta: np.ndarray, jac: bool, idx: np.ndarray):
        Y = self.solve_poses(theta, idx)
        r, Jt, Jp = self.evaluate(theta, Y, idx, jac)
        if not jac:
            return r, None
        JpT = Jp.transpose(0, 2, 1)
        N, b = JpT @ Jp, JpT @ Jt
        try:
            coef = np.linalg.solve(N, b)
        except np.linalg.LinAlgError:
            # a view whose pose the corners do not determine (all weighted zero, or a trial θ
            # that sent the rig so far off that its pixels no longer move with the pose): the
            # projector J_p (J_pᵀJ_p)⁺ J_pᵀ is still the exact elimination of its pose
            coef = np.linalg.pinv(N) @ b
        # the optimal poses move by −coef dθ to first order (the Gauss–Newton step of the poses)
        self._response = ((theta.tobytes(), idx.tobytes()), theta.copy(), -coef)
        Jt -= Jp @ coef        # in place: Jt is this call's own
        return r, Jt


def _start(views: Sequence[CameraView], ref: int, slots: tuple[int, ...]):
    """Zhang's closed form over every homography of the boards in the fit, and the poses
    (views and rig) read off them; None when it does not determine a positive definite B."""
    Hs = [b.H for v in views for b in v.boards if b.index in slots]
    T = similarity(np.vstack([b.obs for v in views for b in v.boards if b.index in slots]))
    A0 = zhang_intrinsics(Hs, T)
    if A0 is None:
        return None
    pose = [{b.index: plane_pose(A0, b.H) for b in v.boards if b.index in slots} for v in views]
    rig = {ref: (np.eye(3), np.zeros(3))}
    for b in slots[1:]:                     # each board in the reference frame, averaged
        pairs = [(p[ref], p[b]) for p in pose if ref in p and b in p]
        Rs = [Rr.T @ Rb for (Rr, _), (Rb, _) in pairs]
        ts = [Rr.T @ (tb - tr) for (Rr, tr), (_, tb) in pairs]
        rig[b] = (nearest_rotation(sum(Rs)), np.mean(ts, axis=0))
    views_pose = []
    for p in pose:
        b = ref if ref in p else min(p)
        Rc, tc = p[b]
        Rb, tb = rig[b]
        views_pose.append((Rc @ Rb.T, tc - Rc @ Rb.T @ tb))
    return A0, rig, views_pose


@dataclass(frozen=True)
class WarmStart:
    """Where a refit starts instead of Zhang's closed form: an earlier fit's A and rig, and per
    view of the refit its pose (R_v, t_v) of the rig under them, or None (a view the earlier fit
    has not seen: its pose is read off its homography under that A and rig)."""
    fit: SelfCalFit
    poses: tuple


def _warm_start(views: Sequence[CameraView], ref: int, slots: tuple[int, ...], warm: WarmStart,
                used: Sequence[int]):
    """_start's triple from ``warm`` (``used``: the index in the refit's views of each of
    ``views``); None when the earlier fit has another reference board or other boards."""
    fit = warm.fit
    if fit.reference != ref or tuple(fit.boards) != tuple(slots):
        return None
    poses = []
    for i, v in zip(used, views):
        pose = warm.poses[i] if i < len(warm.poses) else None
        if pose is None:
            b = next((b for b in v.boards if b.index == ref), None) or min(
                (b for b in v.boards if b.index in slots), key=lambda b: b.index)
            Rc, tc = plane_pose(fit.A, b.H)
            Rb, tb = fit.rig[b.index]
            pose = (Rc @ Rb.T, tc - Rc @ Rb.T @ tb)
        poses.append(pose)
    return fit.A, dict(fit.rig), poses


def _problem(views: Sequence[CameraView], slots: tuple[int, ...], f0: float, rig: dict,
             view_poses: Sequence) -> _Problem:
    n = max(sum(len(b.grid) for b in v.boards if b.index in slots) for v in views)
    V = len(views)
    grid, obs, wt, slot = np.zeros((V, n, 3)), np.zeros((V, n, 2)), np.zeros((V, n)), np.zeros((V, n), int)
    pos = {b: j for j, b in enumerate(slots)}
    for i, v in enumerate(views):
        bs = [b for b in v.boards if b.index in slots]
        g = np.vstack([b.grid for b in bs])
        o = np.vstack([b.obs for b in bs])
        w = np.concatenate([np.full(len(b.grid), b.weight) for b in bs])
        s = np.concatenate([np.full(len(b.grid), pos[b.index]) for b in bs])
        grid[i], obs[i], slot[i] = g[0], o[0], s[0]            # padding: a real corner, weight 0
        grid[i, :len(g)], obs[i, :len(g)], wt[i, :len(g)], slot[i, :len(g)] = g, o, w, s
    Rb0 = np.array([rig[b][0] for b in slots])
    return _Problem(f0, slots, Rb0, grid, obs, wt, slot,
                    np.array([R for R, _ in view_poses]), np.array([t for _, t in view_poses]))


def _theta0(A: np.ndarray, f0: float, slots: tuple[int, ...], rig: dict) -> np.ndarray:
    a = np.array([A[0, 0], A[1, 1], A[0, 1], A[0, 2], A[1, 2]]) / f0
    return np.concatenate([a] + [np.concatenate([np.zeros(3), rig[b][1]]) for b in slots[1:]])


def selfcal_fit(views: Sequence[CameraView], max_iterations: int = MAX_ITERATIONS,
                warm: WarmStart | None = None) -> SelfCalFit | None:
    """The maximum-likelihood A, rig and view poses of ``views`` (module docstring); None when
    the closed-form start is not available (too few views, or the planes too close to parallel).
    Views with no board in the fit are left out (their pose None). ``warm``: start from an
    earlier fit instead (WarmStart; the closed form when it does not apply or does not converge)."""
    if not any(v.boards for v in views):
        return None
    ref, slots = _boards_in_fit(views)
    used = [i for i, v in enumerate(views) if any(b.index in slots for b in v.boards)]
    sub = [views[i] for i in used]
    st = _warm_start(sub, ref, slots, warm, used) if warm is not None else None
    if st is not None:
        fit = _fit_from(views, used, sub, ref, slots, st, max_iterations)
        if fit.converged:
            return fit
    st = _start(sub, ref, slots)
    if st is None:
        return None
    return _fit_from(views, used, sub, ref, slots, st, max_iterations)


def _fit_from(views: Sequence[CameraView], used: Sequence[int], sub: Sequence[CameraView], ref: int,
              slots: tuple[int, ...], st: tuple, max_iterations: int) -> SelfCalFit:
    """selfcal_fit from the start ``st`` (A0, rig, the poses of ``sub``)."""
    A0, rig, vp = st
    f0 = float(0.5 * (A0[0, 0] + A0[1, 1]))
    prob = _problem(sub, slots, f0, rig, vp)

    def fun(theta, jac):
        r, J = prob.reduced(theta, jac)
        return r.ravel(), (J.reshape(-1, prob.n_theta) if jac else None)
    fit = levenberg_marquardt(fun, _theta0(A0, f0, slots, rig), max_iterations=max_iterations)
    theta = fit.x
    # the information at the optimum in the parameters a later view's is computed in
    # (view_informations: each rig rotation perturbed about its fitted value, ω_b = 0), not
    # about the start's rotation: the two differ by J_l(ω_b), so a sum of both would depend on
    # where the fit started (by ~5e-4 of tr Cov(Â) after a closed-form start)
    Rb, tb, _ = prob.rig(theta)
    prob.Rb0 = Rb.copy()
    prob._response = None       # the rig re-based: θ's rig rotations mean other things now
    theta = theta.copy()
    theta[5:].reshape(-1, 6)[:, :3] = 0.0
    r, J = prob.reduced(theta, True)
    view_info = tuple(Jv.T @ Jv for Jv in J)
    info = sum(view_info)
    poses: list = [None] * len(views)
    for j, i in enumerate(used):
        poses[i] = (prob.Rv0[j].copy(), prob.tv[j].copy())
    n_obs = float(np.sum(prob.wt > 0))
    res_px = r.reshape(len(sub), -1, 2) / np.where(prob.wt > 0, prob.wt, 1.0)[..., None]
    rms = float(np.sqrt(np.sum(res_px ** 2) / max(1.0, n_obs)))
    dof = int(2 * n_obs) - prob.n_theta - 6 * len(sub)
    return SelfCalFit(prob.camera(theta), {b: (Rb[j], tb[j]) for j, b in enumerate(slots)}, tuple(poses),
                      info, f0, rms, fit.iterations, bool(fit.converged), ref, slots, view_info,
                      float(np.sum(r ** 2)), dof)


def view_information(fit: SelfCalFit, view: CameraView) -> tuple[np.ndarray | None, tuple | None]:
    """The information on θ that one more view adds at the fit's A and rig (its pose fitted
    under them and marginalised), with that pose; (None, None) when it has no board of the fit."""
    return view_informations(fit, [view])[0]


def view_informations(fit: SelfCalFit, views: Sequence[CameraView]) -> list[tuple[np.ndarray | None, tuple | None]]:
    """view_information of each of ``views``: the views with as many corners in the fit solved
    together (one batch, no padding: each takes the steps it takes alone, to the last bit)."""
    out: list[tuple[np.ndarray | None, tuple | None]] = [(None, None)] * len(views)
    groups: dict[int, list[int]] = {}
    starts: dict[int, tuple] = {}
    for i, view in enumerate(views):
        bs = [b for b in view.boards if b.index in fit.boards]
        if not bs:
            continue
        Rc, tc = plane_pose(fit.A, bs[0].H)
        Rb, tb = fit.rig[bs[0].index]
        starts[i] = (Rc @ Rb.T, tc - Rc @ Rb.T @ tb)
        groups.setdefault(sum(len(b.grid) for b in bs), []).append(i)
    theta = _theta0(fit.A, fit.f0, fit.boards, fit.rig)
    for idx in groups.values():
        prob = _problem([views[i] for i in idx], fit.boards, fit.f0, fit.rig, [starts[i] for i in idx])
        _, J = prob.reduced(theta, True)
        for j, i in enumerate(idx):
            out[i] = (J[j].T @ J[j], (prob.Rv0[j].copy(), prob.tv[j].copy()))
    return out
