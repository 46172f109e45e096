"""The SPEC §2 validity rules applied to frames (geometry.validity has the rules and their math).

``check_rbar_many`` checks many frames as one array program: the frames whose evidence has
the same shape (the same families, lines and corners: every frame of a tracked segment) are
stacked, and every step of the rules runs once over the stack, the per-frame work left in
Python being the verdict's numbers and words. Each frame's verdict is its own: no number of one
frame enters another's, only the arithmetic is shared.

The one-sigma changes of X = T R̄ T⁻¹ are taken along all three principal axes of every
vanishing point's covariance. A covariance is of rank two (the common point is a unit vector),
so one axis has an eigenvalue of zero to rounding: that axis's change is zero (a zero step, or
one of ~1e-10 of the others'), and it adds nothing to any sum. A stack so has the same number of
changes in every frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..status import Status
from .arrays import BoolArray, FloatArray, IntArray, median_rows
from .rbar import rbar_from_vanishing_points_batch
from .validity import (EIG_TOL_FALLBACK, MARGIN, P_FALSE, RESIDUAL_FLOOR_PX, SIGMA_FLOOR_PX,
                       SIGMA_MAX_PX, SIGMA_PRIOR_PX, Z, Verdict, chi2_quantile, det1, eigen_defects,
                       line_residuals_batch, moduli, orientation_cosines, qsigned,
                       quaternion_defects, vp_covariances_flat)

__all__ = ["check_rbar", "check_rbar_many"]

H_DLT = 1e-3        # the central differences' step through the DLT, in sigmas
H_SPREAD = 1e-2     # ... and through the eigenvalue and quaternion quantities


def check_rbar(rbar: FloatArray, vp_c: FloatArray, vp_d: FloatArray,
               lines_c: list[list[FloatArray]], lines_d: list[list[FloatArray]],
               T_c: FloatArray, T_d: FloatArray, corner_residuals: FloatArray = np.zeros(0),
               sigma_dof: int = 0, names: list[str] | None = None,
               sigma_floor: float = SIGMA_FLOOR_PX,
               residual_floor: float = RESIDUAL_FLOOR_PX) -> Verdict:
    """The SPEC §2 rules for one frame. ``vp_c``/``vp_d`` (k,3): oriented vanishing points
    (pixels) of the k families; ``lines_c``/``lines_d``: per family, the (m,2) pixel points of
    each of its lines; ``T_c``/``T_d``: the images' conditionings (X is conditioned by T_d, as
    the estimators do); ``corner_residuals``: each corner's distance (px, in units of one
    image's noise) to its plane's fitted homography, ``sigma_dof`` their degrees of freedom;
    ``names``: the families' names for the reasons; ``sigma_floor``: the least σ believed for
    the lines (``SIGMA_FLOOR_PX`` for printed corners, ``SIGMA_PRIOR_PX`` for clicked points,
    whose error against the true 3-D structure no homography between two frames can see);
    ``residual_floor``: the least σ believed for the homography residuals."""
    return check_rbar_many([dict(rbar=rbar, vp_c=vp_c, vp_d=vp_d, lines_c=lines_c, lines_d=lines_d,
                                 T_c=T_c, T_d=T_d, corner_residuals=corner_residuals,
                                 sigma_dof=sigma_dof, names=names, sigma_floor=sigma_floor,
                                 residual_floor=residual_floor)])[0]


def check_rbar_many(frames: list[dict[str, Any]]) -> list[Verdict]:
    """check_rbar of each frame (its keyword arguments), the frames of one shape checked
    together (module docstring)."""
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, kw in enumerate(frames):
        groups.setdefault(_shape(kw), []).append(i)
    out: list[Verdict | None] = [None] * len(frames)
    for idx in groups.values():
        for i, v in zip(idx, _check_stack(_Stack.of([frames[i] for i in idx]))):
            out[i] = v
    return [v for v in out if v is not None]


def _shape(kw: dict[str, Any]) -> tuple[Any, ...]:
    """What frames must share to be stacked: the families, each line's point count, the corners."""
    def lines(fams: list[list[FloatArray]]) -> tuple[tuple[int, ...], ...]:
        return tuple(tuple(len(P) for P in fam) for fam in fams)
    return (np.asarray(kw["vp_c"]).size, np.asarray(kw["vp_d"]).size, lines(kw["lines_c"]),
            lines(kw["lines_d"]), np.asarray(kw.get("corner_residuals", np.zeros(0))).size)


@dataclass
class _Stack:
    """F frames of one shape: their evidence as arrays with a leading frame axis."""
    rbar: FloatArray            # (F,3,3)
    vp_c: FloatArray            # (F,k,3)
    vp_d: FloatArray            # (F,k,3)
    T_c: FloatArray             # (F,3,3)
    T_d: FloatArray             # (F,3,3)
    rho: FloatArray             # (F,n)
    dof: IntArray               # (F,)
    sigma_floor: FloatArray     # (F,)
    residual_floor: FloatArray  # (F,)
    names: list[list[str] | None]
    n_fam_c: int                # families of the current image's lines (empty ones too)
    pts_c: FloatArray           # (F,Nc,2) every current line point, line after line
    pts_d: FloatArray           # (F,Nd,2)
    counts_c: IntArray          # (Lc,) points of each current line
    counts_d: IntArray
    fam_c: IntArray             # (Lc,) family of each current line
    fam_d: IntArray

    @staticmethod
    def of(frames: list[dict[str, Any]]) -> "_Stack":
        first = frames[0]

        def flat(key: str) -> tuple[FloatArray, IntArray, IntArray]:
            fams = first[key]
            counts = np.array([len(P) for fam in fams for P in fam], int)
            fam = np.repeat(np.arange(len(fams)), [len(f) for f in fams]).astype(int)
            if not len(counts):
                return np.zeros((len(frames), 0, 2)), counts, fam
            pts = np.array([np.concatenate([np.asarray(P, float) for f in kw[key] for P in f])
                            for kw in frames]).reshape(len(frames), -1, 2)
            return pts, counts, fam

        pts_c, counts_c, fam_c = flat("lines_c")
        pts_d, counts_d, fam_d = flat("lines_d")
        arr: Callable[[str], FloatArray] = lambda k: np.array([np.asarray(kw[k], float) for kw in frames])  # noqa: E731
        return _Stack(
            arr("rbar"), arr("vp_c").reshape(len(frames), -1, 3), arr("vp_d").reshape(len(frames), -1, 3),
            arr("T_c"), arr("T_d"),
            np.array([np.asarray(kw.get("corner_residuals", np.zeros(0)), float).reshape(-1)
                      for kw in frames]).reshape(len(frames), -1),
            np.array([int(kw.get("sigma_dof", 0)) for kw in frames], int),
            np.array([float(kw.get("sigma_floor", SIGMA_FLOOR_PX)) for kw in frames]),
            np.array([float(kw.get("residual_floor", RESIDUAL_FLOOR_PX)) for kw in frames]),
            [kw.get("names") for kw in frames], len(first["lines_c"]),
            pts_c, pts_d, counts_c, counts_d, fam_c, fam_d)

    def __len__(self) -> int:
        return len(self.rbar)

    def subset(self, i: int) -> "_Stack":
        one = slice(i, i + 1)
        return _Stack(self.rbar[one], self.vp_c[one], self.vp_d[one], self.T_c[one], self.T_d[one],
                      self.rho[one], self.dof[one], self.sigma_floor[one], self.residual_floor[one],
                      self.names[one], self.n_fam_c, self.pts_c[one], self.pts_d[one],
                      self.counts_c, self.counts_d, self.fam_c, self.fam_d)

    @property
    def usable(self) -> bool:
        """Whether the propagation applies: four families or more, each with two lines or more
        in both images (the same for every frame of the stack)."""
        k = self.vp_c.shape[1]
        nc = np.bincount(self.fam_c, minlength=k) if len(self.fam_c) else np.zeros(k, int)
        nd = np.bincount(self.fam_d, minlength=k) if len(self.fam_d) else np.zeros(k, int)
        return bool(k >= 4 and self.n_fam_c == k == self.vp_d.shape[1]
                    and int(self.fam_d.max(initial=-1)) + 1 == k
                    and np.all(nc >= 2) and np.all(nd >= 2))


def _conditioned(pts: FloatArray, T: FloatArray) -> FloatArray:
    """The first two rows of each frame's T applied to its points (F,N,2)."""
    out: FloatArray = pts @ np.swapaxes(T[:, :2, :2], 1, 2) + T[:, None, :2, 2]
    return out


def _changes(st: _Stack, sigma: FloatArray) -> FloatArray:
    """The one-sigma changes δX (F,M,3,3) of X = T_d R̄ T_d⁻¹ (det 1), M = 3 per vanishing point
    of both images (module docstring), by central differences of the DLT, all frames at once."""
    F, k = st.vp_c.shape[:2]
    # the vanishing point covariances of both images' families, in their conditioned frames
    pts = np.concatenate([_conditioned(st.pts_c, st.T_c), _conditioned(st.pts_d, st.T_d)], axis=1)
    counts = np.concatenate([st.counts_c, st.counts_d])
    fam = np.concatenate([st.fam_c, st.fam_d + k])
    V = np.concatenate([st.vp_c @ np.swapaxes(st.T_c, 1, 2), st.vp_d @ np.swapaxes(st.T_d, 1, 2)], axis=1)
    s_c = np.concatenate([np.repeat((sigma * st.T_c[:, 0, 0])[:, None], k, axis=1),
                          np.repeat((sigma * st.T_d[:, 0, 0])[:, None], k, axis=1)], axis=1)
    cov = vp_covariances_flat(pts.reshape(-1, 2), np.tile(counts, F),
                              (np.arange(F)[:, None] * 2 * k + fam[None]).reshape(-1),
                              V.reshape(-1, 3), s_c.reshape(-1)).reshape(F, 2 * k, 3, 3)
    # each vanishing point moved along each principal axis by H_DLT of its one-sigma length
    ev, E = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, 2, 3)))       # (F,2k,3), (F,2k,3,3)
    length = H_DLT * np.sqrt(np.maximum(ev, 0.0)) * np.linalg.norm(V, axis=2)[:, :, None]
    step = length[..., None] * np.swapaxes(E, 2, 3)                    # (F,2k,axis,3)
    M = 2 * k * 3
    W = np.repeat(V[:, None], 2 * M, axis=1).reshape(F, 2 * k, 3, 2, 2 * k, 3)   # (F,j,a,±,row,3)
    j = np.arange(2 * k)
    W[:, j, :, 0, j] += np.swapaxes(step, 0, 1)
    W[:, j, :, 1, j] -= np.swapaxes(step, 0, 1)
    W = W.reshape(F, 2 * M, 2 * k, 3)
    # back to pixels: each image's set through its own T⁻¹; the other image's as it was
    img = np.repeat(np.arange(2), k * 3 * 2)                           # which image each set moves
    moved_c = W[:, :, :k] @ np.swapaxes(np.linalg.inv(st.T_c), 1, 2)[:, None]
    moved_d = W[:, :, k:] @ np.swapaxes(np.linalg.inv(st.T_d), 1, 2)[:, None]
    sets_c = np.where((img == 0)[None, :, None, None], moved_c, st.vp_c[:, None])
    sets_d = np.where((img == 1)[None, :, None, None], moved_d, st.vp_d[:, None])
    R = rbar_from_vanishing_points_batch(sets_c.reshape(-1, k, 3), sets_d.reshape(-1, k, 3))
    T = np.repeat(st.T_d, 2 * M, axis=0)
    X = det1(T @ R @ np.linalg.inv(T)).reshape(F, M, 2, 3, 3)
    dX: FloatArray = (X[:, :, 0] - X[:, :, 1]) / (2 * H_DLT)
    return dX


def _line_residuals(st: _Stack, rbars: FloatArray) -> tuple[FloatArray, BoolArray]:
    return line_residuals_batch(st.pts_c, st.counts_c, st.fam_c, rbars, st.vp_d)


def _spread(f: Callable[[FloatArray], FloatArray], X: FloatArray, dX: FloatArray) -> FloatArray:
    """The first-order standard deviation (F,r) of each entry of f's row (f takes a stack
    (K,3,3), returns a row each) under each frame's independent one-sigma changes dX (F,M,3,3),
    by central differences with a step of H_SPREAD sigma."""
    F, M = dX.shape[:2]
    Xs = np.repeat(X, M, axis=0)
    D = dX.reshape(-1, 3, 3)
    g = (np.asarray(f(Xs + H_SPREAD * D)) - np.asarray(f(Xs - H_SPREAD * D))) / (2 * H_SPREAD)
    out: FloatArray = np.sqrt(np.sum(g.reshape(F, M, -1) ** 2, axis=1))
    return out


def _check_stack(st: _Stack) -> list[Verdict]:
    """The verdicts of the frames of one stack."""
    F = len(st)
    n = st.rho.shape[1]
    measured = (st.dof > 0) & (n >= 3)
    sigma_hat = np.full(F, np.nan)
    if n >= 3:
        with np.errstate(divide="ignore", invalid="ignore"):
            # robust: the median of 2-D residual norms is σ √(2 ln 2), and one bad corner cannot move it
            sh = median_rows(st.rho) / np.sqrt(2 * np.log(2)) * np.sqrt(2 * n / np.maximum(st.dof, 1))
        sigma_hat = np.where(measured, sh, np.nan)
    sigma = np.where(measured, np.maximum(sigma_hat, st.sigma_floor), np.maximum(SIGMA_PRIOR_PX, st.sigma_floor))
    X = det1(st.T_d @ st.rbar @ np.linalg.inv(st.T_d))
    defect, kappa, _ = eigen_defects(X)

    dX: FloatArray | None = None
    if st.usable:
        try:
            dX = _changes(st, sigma)
        except (np.linalg.LinAlgError, ValueError):
            if F > 1:       # one frame's trouble (its SVD did not converge): each frame alone
                return [v for i in range(F) for v in _check_stack(st.subset(i))]

    # rule 1, the line residuals: R̄'s own, and along each one-sigma change of X for their variance
    nu_all = st.pts_c.shape[1]
    line = np.repeat(np.arange(len(st.counts_c)), st.counts_c)
    r0, ok0 = (_line_residuals(st, st.rbar[:, None]) if nu_all else (np.zeros((F, 1, 0)), np.zeros((F, 1, 0), bool)))
    r0, ok_lines = r0[:, 0], ok0[:, 0]
    used = ok_lines[:, line] if nu_all else np.zeros((F, 0), bool)
    sigma_l = np.maximum(sigma, st.residual_floor)
    var = np.repeat((sigma_l ** 2)[:, None], nu_all, axis=1)
    if dX is not None and nu_all:
        Tdi = np.linalg.inv(st.T_d)[:, None]
        rp, okp = _line_residuals(st, Tdi @ (X[:, None] + H_DLT * dX) @ st.T_d[:, None])
        rm, okm = _line_residuals(st, Tdi @ (X[:, None] - H_DLT * dX) @ st.T_d[:, None])
        # a change that leaves some line's direction undefined is left out, as a whole
        full = np.all(okp == ok_lines[:, None], axis=2) & np.all(okm == ok_lines[:, None], axis=2)
        var = var + np.sum(np.where(full[..., None], ((rp - rm) / (2 * H_DLT)) ** 2, 0.0), axis=1)

    if dX is not None:
        sigma_x = np.sqrt(np.sum(dX ** 2, axis=(1, 2, 3)))
        eig_tol = Z * MARGIN * np.max(_spread(moduli, X, dX), axis=1)
        q_tol = Z * MARGIN * np.max(_spread(qsigned, X, dX), axis=1)
    else:
        sigma_x = np.full(F, np.nan)
        eig_tol = q_tol = np.full(F, EIG_TOL_FALLBACK)
    cos = orientation_cosines(st.rbar, st.vp_c, st.vp_d, st.T_c)
    qdef = quaternion_defects(X)
    return [_verdict(st, i, float(sigma_hat[i]), float(sigma[i]), bool(measured[i]), r0[i][used[i]],
                     var[i][used[i]], float(sigma_l[i]), float(defect[i]), float(kappa[i]),
                     float(eig_tol[i]), float(sigma_x[i]), cos[i], float(qdef[i]), float(q_tol[i]))
            for i in range(F)]


def _verdict(st: _Stack, i: int, sigma_hat: float, sigma: float, measured: bool, r: FloatArray,
             var: FloatArray, sigma_l: float, defect: float, kappa: float, eig_tol: float,
             sigma_x: float, cos: FloatArray, qdef: float, q_tol: float) -> Verdict:
    """Frame i's numbers and, for the first rule that fails (geometry.validity's order), its
    status and reason."""
    values: dict[str, float] = {"corner_sigma_px": sigma_hat, "corner_sigma_dof": float(st.dof[i]),
                                "sigma_used_px": sigma}
    # every rule is evaluated (their numbers all go to /uvs/quality); the first that fails, in
    # the order of geometry.validity's docstring, gives the status and the reason
    failed: list[tuple[str, Status, str]] = []  # (rule, status, reason)
    rho = st.rho[i]
    if measured and sigma_hat > SIGMA_MAX_PX:
        failed.append(("corner_noise", Status.BAD_FIT,
                       f"corners fit their planes to {sigma_hat:.2f} px, above the "
                       f"{SIGMA_MAX_PX:g} px of corner noise a detector or tracker delivers"))
    if measured:
        s_res = max(sigma_hat, float(st.residual_floor[i]))
        bound = MARGIN * s_res * float(np.sqrt(-2.0 * np.log(P_FALSE / rho.size)))
        values["corner_residual_max_px"], values["corner_residual_bound_px"] = float(rho.max()), bound
        if rho.max() > bound:
            failed.append(("corner_outlier", Status.BAD_FIT,
                           f"a corner is {rho.max():.2f} px off its plane's homography, above the "
                           f"{bound:.2f} px that corner noise of {s_res:.2f} px explains "
                           f"(a drifted or mislabelled corner)"))
    nu = int(r.size)
    if nu:
        z2 = r ** 2 / var
        rms = float(np.sqrt(np.mean(r ** 2)))
        scale = MARGIN * float(np.sqrt(chi2_quantile(nu) / nu))
        values["line_residual_px"] = rms
        values["line_residual_bound_px"] = scale * float(np.sqrt(np.mean(var)))
        z_max = MARGIN * float(np.sqrt(-2.0 * np.log(P_FALSE / nu)))
        values["line_residual_max_z"], values["line_residual_z_bound"] = float(np.sqrt(z2.max())), z_max
        if not float(np.mean(z2)) <= scale ** 2:
            failed.append(("line_residual", Status.BAD_FIT,
                           f"family lines miss R̄'s vanishing points by {rms:.2f} px RMS, more "
                           f"than corner noise of {sigma_l:.2f} px and R̄'s own uncertainty explain"))
        elif not np.sqrt(z2.max()) <= z_max:
            k = int(np.argmax(z2))
            failed.append(("line_residual", Status.BAD_FIT,
                           f"a line point is {abs(r[k]):.2f} px off the line towards R̄'s vanishing "
                           f"point ({np.sqrt(z2[k]):.1f} σ, {z_max:.1f} allowed)"))
    values["eigen_defect"], values["eigen_tolerance"] = defect, eig_tol
    values["eigen_condition"], values["rbar_noise"] = kappa, sigma_x
    if not defect <= max(eig_tol, 1e-9):
        failed.append(("eigenvalues", Status.NOT_A_ROTATION,
                       f"R̄ is not similar to a rotation: its eigenvalue moduli are off by "
                       f"{defect:.3g} (noise allows {eig_tol:.3g})"))
    values["orientation_min_cos"] = float(np.min(cos)) if cos.size else float("nan")
    if cos.size and not np.all(cos > 0):
        k = int(np.argmin(cos))
        names = st.names[i]
        name = names[k] if names and k < len(names) else f"family {k + 1}"
        failed.append(("orientation", Status.FLIPPED_VANISHING_POINT,
                       f"R̄ sends the vanishing point of {name} to its opposite (cos {cos[k]:.2f})"))
    values["quaternion_norm_defect"] = qdef
    values["quaternion_tolerance"] = q_tol
    if not qdef <= max(q_tol, 1e-9):
        failed.append(("unit_quaternion", Status.NOT_A_ROTATION,
                       f"q̄ is a unit quaternion only after clamping {qdef:.3g} away "
                       f"(noise allows {q_tol:.3g})"))
    if not failed:
        return Verdict(Status.OK, "", values)
    return Verdict(failed[0][1], failed[0][2], values, tuple(f[0] for f in failed))
