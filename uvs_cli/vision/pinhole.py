"""The ``pinhole`` estimator: R̄ = Â R̂ Â⁻¹ from a two-view fit of a pinhole camera to the boards.

What uvs knows about a ChArUco target is each board's metric grid, not where the boards sit on
the rig, and not the calibration A. The rigid ML model (vision.mlfit) uses only part of that:
its X need only be similar to a rotation and each board's H*_b is a free homography. Here the
model is the physical one instead:

- one camera matrix A, upper triangular (fx, fy, skew, cx, cy), shared by both images;
- each board's pose (R_b, t_b) in the desired camera (6 each, the rig's layout unknown);
- the camera motion X = R X* + x_f (SPEC §1) between the desired and the current image (6);
- residuals: the reprojection error, in pixels, of every detected corner of both images.

Metric boards fix the scale, so the model has no gauge freedom; with at least two boards that
are not parallel, the Fisher information is regular (bench/bench_crb.py, "crb_boards": this is
the model whose Cramér–Rao bound that is). The fit starts from Zhang's closed-form calibration
of the four or more plane-to-image homographies (both images, every board), with the poses
read off them, and is then refined by Levenberg–Marquardt (geometry.lsq) with an exact
Jacobian and its convergence test.

The controller never sees Â: only R̄ = Â R̂ Â⁻¹, as with every other estimator, so an error
of Â shows only through R̄, and the SPEC §2 rules check R̄ the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from uvs_cli.geometry.lsq import levenberg_marquardt_batch
from uvs_cli.geometry.se3 import (exp_and_left_jacobian_so3_batch, exp_so3, exp_so3_batch, left_jacobian_so3,
                                  nearest_rotation_batch, rotation_jacobian_batch, rows_times_batch)
from uvs_cli.geometry.zhang import plane_pose, plane_pose_batch, zhang_intrinsics
from uvs_cli.vision.features import similarity

MIN_BOARDS = 2        # Zhang's closed form needs three homographies or more: two boards, two images
# Largest predicted relative σ of the focal lengths (Cramér–Rao, at the closed-form start) for
# which the fit is run. Two nearly identical views of two boards leave one direction of A all but
# free: the views then carry the rotation but not A, the fit wanders along that valley (fx from
# 800 to 350 px at 0.03° from the goal, at a slowly falling cost) and R̄ = Â R̂ Â⁻¹ is no better
# than the rigid fit's, which needs no A: an error ε of Â turns into an error of about ε·θ of a
# rotation θ, which at ε = 5 % and θ = 0.7° is already the rigid fit's few hundredths of a
# degree. On bench_scenes' families (3–30° apart) the σ is 0.02–2 %, and those fits take 7–14
# iterations; on the shipped approach log it is 2–9 % up to 0.6° from the goal and 29 % or
# more closer in, where the rigid fit takes over.
MAX_SIGMA_F = 0.05
MAX_ITERATIONS = 100  # with the geodesic acceleration the fits that pass MAX_SIGMA_F take 7–25


@dataclass(frozen=True)
class PinholeFit:
    A: np.ndarray                     # (3,3) the estimated camera matrix, A[2,2] = 1
    R: np.ndarray                     # (3,3) rotation of the current camera w.r.t. the desired one
    x_f: np.ndarray                   # (3,) X = R X* + x_f, metres
    poses: tuple                      # ((R_b, t_b), ...) each board in the desired camera
    rms_px: float
    iterations: int
    converged: bool
    sigma_f: float                    # predicted relative σ of fx, fy at the start (MAX_SIGMA_F)

    @property
    def determined(self) -> bool:
        """Whether the views determine A well enough for the fit to be run (MAX_SIGMA_F)."""
        return self.sigma_f <= MAX_SIGMA_F

    @property
    def rbar(self) -> np.ndarray:
        """R̄ = A R A⁻¹ (eq. 16's matrix, det 1)."""
        return self.A @ self.R @ np.linalg.inv(self.A)


def _hat_rows(p: np.ndarray) -> np.ndarray:
    """(n,3,3) [p_i]× for points (n,3)."""
    out = np.zeros((len(p), 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -p[:, 2], p[:, 1]
    out[:, 1, 0], out[:, 1, 2] = p[:, 2], -p[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -p[:, 1], p[:, 0]
    return out


@dataclass(frozen=True)
class _Model:
    """Residuals and exact Jacobian of the two-view pinhole model, for geometry.lsq.

    Parameters x = [fx, fy, skew, cx, cy] / f0, ω (R = exp([ω]×) R0), x_f, then per board
    ω_b (R_b = exp([ω_b]×) R_b0), t_b: absolute where they are vectors, so the solver's
    relative step test sees quantities of order one."""
    f0: float
    R0: np.ndarray
    Rb0: tuple
    grids: tuple            # per board: (board xy (n,3) with z = 0 | desired obs (n,2) | cur grid, cur obs)
    weights: tuple = ()     # per image (desired, current), per board: 1/σ of its corners (() = 1)

    @property
    def n_par(self) -> int:
        return 11 + 6 * len(self.Rb0)

    @property
    def shape(self) -> tuple[int, ...]:
        """Which (board, image) blocks have corners: models alike in it can be batched."""
        return tuple(int(len(g) > 0) for grid in self.grids for g in (grid[0], grid[2]))

    @property
    def sizes(self) -> tuple[int, ...]:
        """How many corners each (board, image) block has: models alike in it are batched with
        no padding, so that a fit's last bit does not depend on the others in its batch (the
        matrix products over a padded block sum in another order)."""
        return tuple(len(g) for grid in self.grids for g in (grid[0], grid[2]))

    def unpack(self, x: np.ndarray):
        f0 = self.f0
        A = np.array([[x[0], x[2], x[3]], [0.0, x[1], x[4]], [0.0, 0.0, 1.0 / f0]]) * f0
        R = exp_so3(x[5:8]) @ self.R0
        poses = []
        for b, Rb0 in enumerate(self.Rb0):
            o = 11 + 6 * b
            poses.append((exp_so3(x[o:o + 3]) @ Rb0, x[o + 3:o + 6].copy()))
        return A, R, x[8:11].copy(), poses

    def __call__(self, x: np.ndarray, jac: bool):
        A, R, xf, poses = self.unpack(x)
        f0 = self.f0
        Jl = left_jacobian_so3(x[5:8])
        res, rows = [], []
        for b, ((Rb, tb), (gd, od, gc, oc)) in enumerate(zip(poses, self.grids)):
            Jlb = left_jacobian_so3(x[11 + 6 * b:14 + 6 * b])
            for cur, g, obs in ((False, gd, od), (True, gc, oc)):
                if len(g) == 0:
                    continue
                wt = self.weights[int(cur)][b] if self.weights else 1.0
                P = g @ Rb.T                       # R_b p (board point in desired camera, minus t)
                Xd = P + tb
                Xc = Xd @ R.T + xf if cur else Xd
                q = Xc @ A.T
                w = 1.0 / q[:, 2]
                uv = q[:, :2] * w[:, None]
                res.append(wt * (uv - obs).ravel())
                if not jac:
                    continue
                n = len(g)
                Duq = np.zeros((n, 2, 3))
                Duq[:, 0, 0] = Duq[:, 1, 1] = w
                Duq[:, :, 2] = -uv * w[:, None]
                J = np.zeros((n, 2, self.n_par))
                dq = np.zeros((n, 3, 5))
                dq[:, 0, 0], dq[:, 1, 1], dq[:, 0, 2] = Xc[:, 0], Xc[:, 1], Xc[:, 1]
                dq[:, 0, 3], dq[:, 1, 4] = Xc[:, 2], Xc[:, 2]
                J[:, :, 0:5] = f0 * (Duq @ dq)
                DA = Duq @ A                                   # ∂uv/∂Xc (n,2,3)
                o = 11 + 6 * b
                if cur:
                    # Xc = exp(ω)R0 Xd + x_f: ∂/∂ω = −[R Xd]× J_l(ω)
                    J[:, :, 5:8] = DA @ (-_hat_rows(Xd @ R.T) @ Jl)
                    J[:, :, 8:11] = DA
                    DAR = DA @ R
                else:
                    DAR = DA
                # Xd = exp(ω_b)R_b0 p + t_b: ∂/∂ω_b = −[R_b p]× J_l(ω_b), ∂/∂t_b = I
                J[:, :, o:o + 3] = DAR @ (-_hat_rows(P) @ Jlb)
                J[:, :, o + 3:o + 6] = DAR
                rows.append(wt * J.reshape(2 * n, self.n_par))
        r = np.concatenate(res)
        return r, (np.vstack(rows) if jac else None)


@dataclass(frozen=True)
class _BatchModel:
    """_Model of k problems alike in shape (the same boards, each seen in the same images),
    evaluated together for geometry.lsq.levenberg_marquardt_batch. Each (board, image) block
    is padded to its largest corner count with copies of a real corner of the same problem
    (finite wherever that problem is) weighted zero, so a problem's cost, gradient and normal
    matrix are exactly its own."""
    f0: np.ndarray          # (k,)
    R0: np.ndarray          # (k,3,3)
    Rb0: np.ndarray         # (k,b,3,3)
    blocks: tuple           # per (board, image): (grid (k,n,3), obs (k,n,2), weight·mask (k,n), cur?, board)
    n_par: int

    @classmethod
    def of(cls, models: Sequence[_Model]) -> "_BatchModel":
        m0 = models[0]
        blocks = []
        for b in range(len(m0.Rb0)):
            for cur in (False, True):
                parts = [(mod.grids[b][2 * cur], mod.grids[b][2 * cur + 1],
                          mod.weights[int(cur)][b] if mod.weights else 1.0) for mod in models]
                n = max(len(g) for g, _, _ in parts)
                if n == 0:
                    continue
                k = len(models)
                G, O, W = np.zeros((k, n, 3)), np.zeros((k, n, 2)), np.zeros((k, n))
                for i, (g, o, w) in enumerate(parts):
                    G[i], O[i] = g[0], o[0]
                    G[i, :len(g)], O[i, :len(g)], W[i, :len(g)] = g, o, w
                blocks.append((G, O, W, cur, b))
        return cls(np.array([mod.f0 for mod in models]), np.array([mod.R0 for mod in models]),
                   np.array([mod.Rb0 for mod in models]), tuple(blocks), m0.n_par)

    def __call__(self, x: np.ndarray, idx: np.ndarray, jac: bool, a_held: bool = False):
        """Residuals (k, m) and, with ``jac``, the Jacobian (k, m, n_par) of problems ``idx`` at
        x; ``a_held``: without the five columns of A (a fit in which A is known), computed not
        sliced off."""
        k = len(idx)
        f0 = self.f0[idx]
        A = np.zeros((k, 3, 3))
        A[:, 0, 0], A[:, 1, 1], A[:, 0, 1], A[:, 0, 2], A[:, 1, 2] = (x[:, 0], x[:, 1], x[:, 2], x[:, 3], x[:, 4])
        A = A * f0[:, None, None]
        A[:, 2, 2] = 1.0
        # the motion's and every board's rotation (and left Jacobian) in one evaluation
        nb = self.Rb0.shape[1]
        w = x[:, 5:11 + 6 * nb].reshape(k, -1, 3)[:, 0::2] if nb else x[:, 5:8][:, None]
        if jac:
            E, Jls = exp_and_left_jacobian_so3_batch(w)
        else:
            E, Jls = exp_so3_batch(w), None
        R = E[:, 0] @ self.R0[idx]
        Rbs = E[:, 1:] @ self.Rb0[idx]
        xf = x[:, 8:11]
        Jl = Jls[:, 0] if jac else None
        skip = 5 if a_held else 0
        n_par = self.n_par - skip
        res, rows = [], []
        for G, O, W, cur, b in self.blocks:
            o = 11 + 6 * b - skip
            Rb, tb = Rbs[:, b], x[:, o + skip + 3:o + skip + 6]
            g, obs, wm = G[idx], O[idx], W[idx]
            P = g @ Rb.transpose(0, 2, 1)
            Xd = P + tb[:, None, :]
            Xc = Xd @ R.transpose(0, 2, 1) + xf[:, None, :] if cur else Xd
            q = Xc @ A.transpose(0, 2, 1)
            w_ = 1.0 / q[..., 2]
            uv = q[..., :2] * w_[..., None]
            res.append((wm[..., None] * (uv - obs)).reshape(k, -1))
            if not jac:
                continue
            n = g.shape[1]
            Jb = np.zeros((k, n, 2, n_par))
            if not a_held:
                # ∂uv/∂(fx, fy, skew, cx, cy) = f0 [[w X, 0, w Y, w Z, 0], [0, w Y, 0, 0, w Z]]
                fw = f0[:, None] * w_
                Jb[..., 0, 0], Jb[..., 1, 1], Jb[..., 0, 2] = fw * Xc[..., 0], fw * Xc[..., 1], fw * Xc[..., 1]
                Jb[..., 0, 3], Jb[..., 1, 4] = fw * Xc[..., 2], fw * Xc[..., 2]
            # ∂uv/∂Xc = w (A's first two rows − uv ⊗ A's last row, which is e3)
            DA = np.broadcast_to(A[:, None, :2, :], (k, n, 2, 3)).copy()
            DA[..., 2] -= uv
            DA *= w_[..., None, None]
            if cur:
                Jb[..., 5 - skip:8 - skip] = rotation_jacobian_batch(DA, Xd @ R.transpose(0, 2, 1), Jl)
                Jb[..., 8 - skip:11 - skip] = DA
                DAR = rows_times_batch(DA, R)
            else:
                DAR = DA
            Jb[..., o:o + 3] = rotation_jacobian_batch(DAR, P, Jls[:, 1 + b])
            Jb[..., o + 3:o + 6] = DAR
            rows.append((wm[..., None, None] * Jb).reshape(k, 2 * n, n_par))
        r = np.concatenate(res, axis=1)
        return r, (np.concatenate(rows, axis=1) if jac else None)


SIGMA_FLOOR_PX = 1e-3    # below any real corner noise: exact corners weigh both images alike


def _image_sigma(boards: Sequence, rms_px: Sequence[float]) -> float:
    """Per-axis σ (px) of one image's corners, from their RMS residual to each board's
    homography (board_homography's, over n corners: 2n − 8 degrees of freedom a board). The two
    images are weighed by it: their noise, blur and compression differ, and a fit that treats a
    noisy image like a clean one is not the maximum-likelihood one."""
    ss, dof = 0.0, 0
    for b, rms in zip(boards, rms_px):
        if len(b) > 4:
            ss += len(b) * rms ** 2
            dof += 2 * len(b) - 8
    return max(SIGMA_FLOOR_PX, float(np.sqrt(ss / dof)) if dof else SIGMA_FLOOR_PX)


PRIOR_DOF = 8      # the pooled σ counts as this many degrees of freedom in each board's own σ


def _board_weights(boards: Sequence, rms_px: Sequence[float]) -> tuple[float, ...]:
    """1/σ of each board's corners in one image. Boards differ in size, blur and slant, and so
    in their corners' noise; a board's own σ from its 2n − 8 degrees of freedom is itself noisy
    when it has few corners, so it is shrunk towards the image's pooled σ (_image_sigma), which
    counts as PRIOR_DOF more. On bench_scenes' four ChArUco families (120 scenes each) this takes
    the median error from 1.14–1.42× calibrated PnP (one σ per image) to 1.04–1.38×."""
    pooled = _image_sigma(boards, rms_px)
    out = []
    for b, rms in zip(boards, rms_px):
        dof = max(0, 2 * len(b) - 8)
        s2 = (len(b) * rms ** 2 * (dof > 0) + PRIOR_DOF * pooled ** 2) / (dof + PRIOR_DOF)
        out.append(1.0 / max(SIGMA_FLOOR_PX, float(np.sqrt(s2))))
    return tuple(out)


@dataclass(frozen=True)
class PinholeStart:
    """A pinhole fit set up (pinhole_start), before the gate and Levenberg–Marquardt.
    ``A_fixed``: the camera matrix is known (known_camera_start): only the poses are fitted."""
    model: _Model
    x0: np.ndarray
    A_fixed: np.ndarray | None = None


def pinhole_start(specs: Sequence, cur_boards: Sequence, des_boards: Sequence,
                  homs_cur: Sequence[tuple[np.ndarray, float]],
                  homs_des: Sequence[tuple[np.ndarray, float]]) -> PinholeStart | None:
    """The model and its closed-form start (see pinhole_fit); None when the closed-form start
    is not available."""
    if len(specs) < MIN_BOARDS:
        return None
    Hs_cur, Hs_des = [h for h, _ in homs_cur], [h for h, _ in homs_des]
    T = similarity(np.vstack([np.asarray(b.xy, float) for b in list(cur_boards) + list(des_boards)]))
    A0 = zhang_intrinsics(list(Hs_des) + list(Hs_cur), T)
    if A0 is None:
        return None
    return _starts_at(A0, [KnownCameraProblem(A0, specs, cur_boards, des_boards, homs_cur, homs_des)], held=False)[0]


@dataclass(frozen=True)
class KnownCameraProblem:
    """What known_camera_start takes, for known_camera_starts: the camera matrix and one
    frame's boards seen in both images, their corners and homographies (board_homography's)."""
    A: np.ndarray
    specs: Sequence
    cur_boards: Sequence
    des_boards: Sequence
    homs_cur: Sequence[tuple[np.ndarray, float]]
    homs_des: Sequence[tuple[np.ndarray, float]]


def known_camera_start(A: np.ndarray, specs: Sequence, cur_boards: Sequence, des_boards: Sequence,
                       homs_cur: Sequence[tuple[np.ndarray, float]],
                       homs_des: Sequence[tuple[np.ndarray, float]]) -> PinholeStart | None:
    """The two-view model with the camera matrix A known (A[2,2] = 1): only each board's pose in
    the desired camera and the motion are fitted, started from each homography's pose under A.
    One board seen in both images is enough (a pose problem); None with none."""
    return known_camera_starts([KnownCameraProblem(A, specs, cur_boards, des_boards, homs_cur, homs_des)])[0]


def known_camera_starts(problems: Sequence[KnownCameraProblem]) -> list[PinholeStart | None]:
    """known_camera_start of each problem, those under one A together: the poses of every
    current board read off in one pass (plane_pose_batch), and every start's motion from them
    in another. A frame alone takes the same path, so it gets the same numbers as in its
    segment."""
    out: list[PinholeStart | None] = [None] * len(problems)
    by_a: dict[bytes, list[int]] = {}
    for j, p in enumerate(problems):
        if len(p.specs) >= 1:
            by_a.setdefault(np.ascontiguousarray(p.A, float).tobytes(), []).append(j)
    for live in by_a.values():
        for j, st in zip(live, _starts_at(problems[live[0]].A, [problems[j] for j in live], held=True)):
            out[j] = st
    return out


def _starts_at(A: np.ndarray, problems: Sequence[KnownCameraProblem], held: bool) -> list[PinholeStart]:
    """The two-view model of each problem with the poses of its boards and the motion read off
    its homographies under A (scaled to A[2,2] = 1): every current board's pose in one pass,
    then every motion. ``held``: A is known (A_fixed), else only the fit's start (Zhang's)."""
    A = np.asarray(A, float) / float(A[2, 2])
    counts = np.array([len(p.specs) for p in problems])
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    Rc, tc = plane_pose_batch(A, np.array([h for p in problems for h, _ in p.homs_cur]))
    des = [_desired_poses(A, [h for h, _ in p.homs_des]) for p in problems]
    Rd = np.array([R for d in des for R, _ in d])
    td = np.array([t for d in des for _, t in d])
    R0 = nearest_rotation_batch(np.add.reduceat(Rc @ Rd.transpose(0, 2, 1), first, axis=0))
    owner = np.repeat(np.arange(len(problems)), counts)
    xf0 = np.add.reduceat(tc - (R0[owner] @ td[:, :, None])[:, :, 0], first, axis=0) / counts[:, None]
    f0 = float(0.5 * (A[0, 0] + A[1, 1]))
    a0 = np.array([A[0, 0], A[1, 1], A[0, 1], A[0, 2], A[1, 2]]) / f0
    out = []
    for n, p in enumerate(problems):
        model = _Model(f0, R0[n], tuple(R for R, _ in des[n]), _grids(p.specs, p.cur_boards, p.des_boards),
                       (_board_weights(p.des_boards, [e for _, e in p.homs_des]),
                        _board_weights(p.cur_boards, [e for _, e in p.homs_cur])))
        x0 = np.concatenate([a0, np.zeros(3), xf0[n]] + [np.concatenate([np.zeros(3), t]) for _, t in des[n]])
        out.append(PinholeStart(model, x0, A_fixed=A if held else None))
    return out


_DES_POSES: dict[bytes, list[tuple[np.ndarray, np.ndarray]]] = {}


def _desired_poses(A: np.ndarray, Hs: Sequence[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """plane_pose of each desired homography under A: with the camera known, the same for every
    frame of a log (the desired image does not change), so computed once (keyed by content)."""
    key = np.ascontiguousarray(A, float).tobytes() + b"".join(np.ascontiguousarray(H, float).tobytes() for H in Hs)
    hit = _DES_POSES.get(key)
    if hit is None:
        if len(_DES_POSES) >= 16:
            _DES_POSES.clear()
        hit = _DES_POSES[key] = [plane_pose(A, H) for H in Hs]
    return hit


def _grids(specs: Sequence, cur_boards: Sequence, des_boards: Sequence) -> tuple:
    """_Model's grids: per board (its corners of the desired image in board metres (n,3), z = 0,
    their pixels, and the same of the current image)."""
    out = []
    for spec, c, d in zip(specs, cur_boards, des_boards):
        gd = np.column_stack([spec.corner_xy(d.ids), np.zeros(len(d))])
        gc = np.column_stack([spec.corner_xy(c.ids), np.zeros(len(c))])
        out.append((gd, np.asarray(d.xy, float), gc, np.asarray(c.xy, float)))
    return tuple(out)


def pinhole_finish(start: PinholeStart, x: np.ndarray, iterations: int, converged: bool,
                   sigma_f: float, rms_px: float | None = None) -> PinholeFit:
    """The PinholeFit at x, reached by ``iterations`` steps of the fit from ``start``; its RMS
    reprojection error (px, unweighted) computed here unless given."""
    model = start.model
    A, R, xf, poses = model.unpack(x)
    if rms_px is None:
        r = replace(model, weights=())(x, False)[0]
        rms_px = float(np.sqrt(r @ r / max(1, len(r) // 2)))
    return PinholeFit(A, R, xf, tuple(poses), rms_px, iterations, converged, sigma_f)


def pinhole_fit(specs: Sequence, cur_boards: Sequence, des_boards: Sequence,
                homs_cur: Sequence[tuple[np.ndarray, float]], homs_des: Sequence[tuple[np.ndarray, float]],
                max_iterations: int = MAX_ITERATIONS) -> PinholeFit | None:
    """The two-view pinhole fit over the boards seen in both images, each with its
    plane-to-image homography and that homography's RMS residual (board_homography's pair):
    None when the closed-form start is not available (fewer than MIN_BOARDS boards, or no
    positive definite calibration). Where the views leave A undetermined (MAX_SIGMA_F) the fit is
    not run: the result is the start, with ``determined`` false and ``converged`` false."""
    start = pinhole_start(specs, cur_boards, des_boards, homs_cur, homs_des)
    if start is None:
        return None
    return pinhole_solve([start], max_iterations)[0]


def pinhole_solve(starts: Sequence[PinholeStart], max_iterations: int = MAX_ITERATIONS) -> list[PinholeFit]:
    """The fits of ``starts`` (pinhole_start's): each gated by the σ of its focal lengths at
    the start (MAX_SIGMA_F; a start the gate does not pass stays where it is, 0 iterations,
    not converged), then fitted. Starts of the same sizes are gated and fitted at once
    (_BatchModel, geometry.lsq.levenberg_marquardt_batch: the same steps each would take
    alone, only the arithmetic shared). A start alone takes the same batched path, so a frame
    measured alone (ServoStep.frame, measure) and with its segment (measure_many) agree to the
    last bit."""
    out: list[PinholeFit | None] = [None] * len(starts)
    groups: dict[tuple, list[int]] = {}
    for i, st in enumerate(starts):
        groups.setdefault((st.model.n_par, st.model.sizes, st.A_fixed is not None), []).append(i)
    for key, idx in groups.items():
        if key[2]:
            for i, fit in zip(idx, _solve_known([starts[i] for i in idx], max_iterations)):
                out[i] = fit
            continue
        group = [starts[i] for i in idx]
        batch = _BatchModel.of([st.model for st in group])
        X = np.array([st.x0 for st in group])
        every = np.arange(len(group))
        sigma = [_sigma_from_jacobian(J) for J in batch(X, every, True)[1]]
        iters, conv = np.zeros(len(group), int), np.zeros(len(group), bool)
        run = np.array([j for j in every if sigma[j] <= MAX_SIGMA_F], int)
        if run.size:
            fits = levenberg_marquardt_batch(lambda x, q, jac: batch(x, run[q], jac), X[run],
                                             max_iterations=max_iterations, geodesic=True)
            for j, fit in zip(run, fits):
                X[j], iters[j], conv[j] = fit.x, fit.iterations, bool(fit.converged)
        plain = _BatchModel.of([replace(st.model, weights=()) for st in group])
        r = plain(X, every, False)[0]
        for j, st in enumerate(group):
            n = sum(len(g[0]) + len(g[2]) for g in st.model.grids)   # corners (padding is zero)
            rms = float(np.sqrt(r[j] @ r[j] / max(1, n)))
            out[idx[j]] = pinhole_finish(st, X[j], int(iters[j]), bool(conv[j]), sigma[j], rms)
    return out  # type: ignore[return-value]


def _solve_known(group: Sequence[PinholeStart], max_iterations: int) -> list[PinholeFit]:
    """The fits of starts alike in shape whose A is known: the same model (and its exact
    Jacobian) with the five parameters of A held, so only the poses and the motion move; all at
    once (levenberg_marquardt_batch), with its convergence test. ``sigma_f`` is 0: A is given."""
    batch = _BatchModel.of([st.model for st in group])
    a = np.array([st.x0[:5] for st in group])

    def fun(y: np.ndarray, q: np.ndarray, jac: bool):
        return batch(np.concatenate([a[q], y], axis=1), q, jac, a_held=True)
    fits = levenberg_marquardt_batch(fun, np.array([st.x0[5:] for st in group]),
                                     max_iterations=max_iterations, geodesic=True)
    X = np.concatenate([a, np.array([f.x for f in fits])], axis=1)
    r = _BatchModel.of([replace(st.model, weights=()) for st in group])(X, np.arange(len(group)), False)[0]
    out = []
    for j, (st, fit) in enumerate(zip(group, fits)):
        n = sum(len(g[0]) + len(g[2]) for g in st.model.grids)
        out.append(pinhole_finish(st, X[j], fit.iterations, bool(fit.converged), 0.0,
                                  float(np.sqrt(r[j] @ r[j] / max(1, n)))))
    return out


def board_weights(boards: Sequence, rms_px: Sequence[float]) -> tuple[float, ...]:
    """1/σ of each board's corners in one image (see _board_weights), for other fits of the
    same corners."""
    return _board_weights(boards, rms_px)


def focal_sigma(model: _Model, x: np.ndarray) -> float:
    """The Cramér–Rao σ of fx/f0 and fy/f0 at x, the larger of the two: the residuals are
    weighted by 1/σ of each image's corners, so (JᵀJ)⁻¹ is the parameters' covariance. inf where
    the information is singular."""
    return _sigma_from_jacobian(model(x, True)[1])


SIGMA_F_UNDETERMINED = 1.0  # a σ above 100 % is reported as inf: A is not determined at all


def _sigma_from_jacobian(J: np.ndarray) -> float:
    """focal_sigma from the weighted Jacobian J at the point. inf above SIGMA_F_UNDETERMINED:
    there the information matrix is (nearly) singular, and whether its inverse exists, and how
    large it is, depends on rounding (another CPU's, or the arithmetic of a batch)."""
    try:
        C = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return float("inf")
    s = float(np.sqrt(max(C[0, 0], C[1, 1], 0.0)))
    ok = np.isfinite(s) and min(C[0, 0], C[1, 1]) > 0 and s <= SIGMA_F_UNDETERMINED
    return s if ok else float("inf")
