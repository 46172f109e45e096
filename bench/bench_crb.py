"""Cramér–Rao lower bounds for the rotation R of bench_scenes' ChArUco families.

How accurate can any (unbiased) estimator of R be on bench_scenes' scenes, with or without A?
Per scene, with i.i.d. isotropic Gaussian corner noise σ on every detected corner of both images
(the corners bench_scenes' own detector returns, placed at their TRUE projections):

1. ``crb_pnp``: calibrated PnP. A and the rig's layout known, unknowns the desired and the current
   camera poses (6 + 6). R = R_cur R_desᵀ; the bound is the RMS rotation angle
   sqrt(trace Cov(ω)) of ω = ω_cur − R ω_des (left perturbations R ← exp([ω]) R).
2. ``crb_uvs``: exactly the model of uvs's rigid ML fit (vision.mlfit._Problem, called as
   _measure_charuco calls it: T_des conditions both images): X (9), H*_b per board (9 each),
   a (3), residuals the reprojection of both images' corners (pixels: _Problem divides the
   conditioned residuals by T's scale), plus the fit's similarity row w·s(X), which at
   w = SIMILARITY_WEIGHT is a hard constraint; the bound is taken with s(X) = 0 as a
   constraint (null space of ∇s) and the two gauge directions (prob.gauge) projected out.
   The covariance of X is mapped (linearised, true A) to ω of A⁻¹R̄A: δR̄ = T⁻¹δX T, the
   det-1 normalisation, δM = A⁻¹δR̄A, ω = vee(skew(Rᵀ δM)) (what project_so3 keeps).
   ``crb_uvs_free``: the same without the similarity row (X any 3×3).
3. ``crb_noA``: the best-informed uncalibrated model: the rig's layout known, A unknown
   (fx, fy, skew, cx, cy), unknowns A + both poses (17).

Every bound scales with σ, so the ratios crb_uvs/crb_pnp and crb_noA/crb_pnp do not depend on
it; σ sets only the absolute values and the Monte-Carlo draws. σ per family: the per-axis RMS
of bench_scenes' detections against the renderer's true projections, pooled over the family's
scenes (the detections are made here exactly as bench_scenes makes them: same seeds, same
scenes, same renders and degradations, so scene i here is scene i there).

Checks: the true parameters of _Problem reproduce the true corners (residual printed); the
analytic pose/intrinsics Jacobian is checked against central differences; and on a few scenes
a Monte-Carlo of noisy true corners (σ) refitted by ml_rbar from the truth (bound 2) and by
bench_scenes.pnp (SQPnP + LM, true A; bound 1) gives the empirical RMS error to set against
the bound.

Run:  python bench/bench_crb.py [--scenes 10] [--seed 0] [--families a,b] [--mc 200] [--mc-scenes 1]
Writes bench/results/crb.md. On demand, not a test.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import zlib
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_scenes as bs  # noqa: E402
from bench_vision import rot_angle_deg  # noqa: E402
from uvs_cli.sim.render import board_pose_cam, project_corners, render_rig, rig_points_world  # noqa: E402
from uvs_cli.vision.detect import detect_corners  # noqa: E402
from uvs_cli.vision.estimators import SIMILARITY_WEIGHT, measure  # noqa: E402
from uvs_cli.vision.features import board_homography, homogeneous, similarity  # noqa: E402
from uvs_cli.vision.mlfit import _Problem, ml_rbar, similarity_defect_grad  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CHARUCO = ("near", "dicts", "far_small", "skew_jpeg_blur")


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0.0]])


def vee(S: np.ndarray) -> np.ndarray:
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2


# ---------------------------------------------------------------------------------------------
# the scenes of bench_scenes, with its detections (same rng stream as bench_scenes.run_charuco)

def detected_scene(fam, rng, tmp: Path, idx: int) -> dict:
    """bench_scenes.run_charuco up to the detections (no estimator is run): the same draws of
    the rng in the same order, so the scenes and detections are bench_scenes' own."""
    for _ in range(20):
        target, place, A, (R_d, t_d), (R_c, t_c) = bs.charuco_scene(fam, rng, tmp, idx)
        try:
            imgs = [bs.degrade(render_rig(target, place, A, R, t, fam.size), fam, rng)
                    for R, t in ((R_d, t_d), (R_c, t_c))]
            break
        except cv2.error:
            continue
    des, cur = (detect_corners(target, im) for im in imgs)
    return {"target": target, "place": place, "A": A, "des_pose": (R_d, t_d), "cur_pose": (R_c, t_c),
            "des": des, "cur": cur}


def true_frame(sc: dict, which: str):
    """The detected FrameCorners of one image with every corner moved to its true projection."""
    fc = sc[which]
    truth = project_corners(sc["target"], sc["place"], sc["A"], *sc[which + "_pose"])
    return replace(fc, boards=tuple(replace(b, xy=truth[i][b.ids].copy()) for i, b in enumerate(fc.boards)))


# ---------------------------------------------------------------------------------------------
# bounds 1 and 3: pinhole projection of the known rig, analytic Jacobian

def proj_jac(A: np.ndarray, R: np.ndarray, t: np.ndarray, Xw: np.ndarray):
    """uv (n,2) of world points and ∂uv/∂[ω (3), δt (3)] (n,2,6) for R ← exp([ω])R, t ← t + δt,
    and ∂uv/∂[fx, fy, skew, cx, cy] (n,2,5)."""
    RX = Xw @ R.T
    Xc = RX + t
    q = Xc @ A.T
    w = 1.0 / q[:, 2]
    uv = q[:, :2] * w[:, None]
    Duq = np.zeros((len(q), 2, 3))
    Duq[:, 0, 0] = Duq[:, 1, 1] = w
    Duq[:, :, 2] = -uv * w[:, None]
    dXc = np.concatenate([-np.stack([skew(p) for p in RX]), np.repeat(np.eye(3)[None], len(q), 0)], axis=2)
    Jpose = Duq @ (A[None] @ dXc)
    dq = np.zeros((len(q), 3, 5))
    dq[:, 0, 0] = Xc[:, 0]        # fx
    dq[:, 1, 1] = Xc[:, 1]        # fy
    dq[:, 0, 2] = Xc[:, 1]        # skew
    dq[:, 0, 3] = Xc[:, 2]        # cx
    dq[:, 1, 4] = Xc[:, 2]        # cy
    return uv, Jpose, Duq @ dq


# ∂A/∂[fx, fy, skew, cx, cy]
_DA = np.zeros((5, 3, 3))
_DA[0, 0, 0] = _DA[1, 1, 1] = _DA[2, 0, 1] = _DA[3, 0, 2] = _DA[4, 1, 2] = 1.0


def rbar_score_cols(A: np.ndarray, R: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(3,5): ω of A⁻¹ R̄ A (the true A, as bench_scenes scores R̄) per unit change of
    [fx, fy, skew, cx, cy]·scale at fixed R, for R̄ = A R A⁻¹ of the estimated A: with
    E = A⁻¹δA, δ(A⁻¹R̄A) = E R − R E, so ω = vee(skew(Rᵀ E R − E))."""
    cols = []
    for dA in _DA:
        E = np.linalg.solve(A, dA * scale)
        S = R.T @ E @ R - E
        cols.append(vee((S - S.T) / 2))
    return np.array(cols).T


def rig_world(sc: dict, fc) -> np.ndarray:
    return np.vstack([rig_points_world(sc["target"], sc["place"], i, b.ids) for i, b in enumerate(fc.boards) if len(b)])


def bounds_known_rig(sc: dict, sigma: float) -> tuple[float, float, float, float]:
    """(crb_pnp, crb_noA scored on R̄, crb_noA scored on R̂, max Jacobian check error), ° for σ px."""
    A = sc["A"]
    Jd = proj_jac(A, *sc["des_pose"], rig_world(sc, sc["des"]))
    Jc = proj_jac(A, *sc["cur_pose"], rig_world(sc, sc["cur"]))
    R = sc["cur_pose"][0] @ sc["des_pose"][0].T
    # 1: per image, A known (the images are independent, so the pose blocks decouple)
    tr = 0.0
    for _, Jp, _ in (Jd, Jc):
        J = Jp.reshape(-1, 6) / sigma
        tr += np.trace(np.linalg.inv(J.T @ J)[:3, :3])
    b1 = np.degrees(np.sqrt(tr))
    # 3: [A (5), pose_des (6), pose_cur (6)]
    nd, nc = len(Jd[0]), len(Jc[0])
    J = np.zeros((2 * (nd + nc), 17))
    J[:2 * nd, :5] = Jd[2].reshape(-1, 5)
    J[:2 * nd, 5:11] = Jd[1].reshape(-1, 6)
    J[2 * nd:, :5] = Jc[2].reshape(-1, 5)
    J[2 * nd:, 11:17] = Jc[1].reshape(-1, 6)
    J /= sigma
    C = np.linalg.inv(J.T @ J)
    L = np.zeros((3, 17))
    L[:, 11:14] = np.eye(3)           # ω = ω_cur − R ω_des (left perturbation of R)
    L[:, 5:8] = -R
    b3_R = np.degrees(np.sqrt(np.trace(L @ C @ L.T)))
    # scored as bench_scenes scores an uncalibrated estimator: R̄ = Â R̂ Â⁻¹ mapped by the true A
    # (right perturbation: Rᵀω_cur − ω_des, plus the change of Â)
    L = np.zeros((3, 17))
    L[:, :5] = rbar_score_cols(A, R)
    L[:, 11:14] = R.T
    L[:, 5:8] = -np.eye(3)
    b3 = np.degrees(np.sqrt(np.trace(L @ C @ L.T)))
    # Jacobian check (central differences) on the current image
    Xw = rig_world(sc, sc["cur"])
    R_c, t_c = sc["cur_pose"]
    err = 0.0
    for k in range(11):
        h = 1e-6
        dA = np.zeros(5)
        dp = np.zeros(6)
        (dp if k < 6 else dA)[k % 6 if k < 6 else k - 6] = h

        def f(s):
            Ak = A.copy()
            Ak[0, 0] += s * dA[0]; Ak[1, 1] += s * dA[1]; Ak[0, 1] += s * dA[2]; Ak[0, 2] += s * dA[3]; Ak[1, 2] += s * dA[4]
            Rk = cv2.Rodrigues(s * dp[:3])[0] @ R_c
            return proj_jac(Ak, Rk, t_c + s * dp[3:], Xw)[0]
        num = (f(1) - f(-1)) / (2 * h)
        ana = Jc[1][:, :, k] if k < 6 else Jc[2][:, :, k - 6]
        err = max(err, float(np.max(np.abs(num - ana)) / max(1e-12, np.max(np.abs(ana)))))
    return b1, b3, b3_R, err


# ---------------------------------------------------------------------------------------------
# bound 2: uvs's rigid ML model (vision.mlfit._Problem)

def used_boards(sc: dict) -> list[int]:
    """The boards _measure_charuco hands to ml_rbar: a homography in both images (≥ 4 corners)."""
    return [i for i in range(len(sc["target"].boards)) if len(sc["cur"].boards[i]) >= 4 and len(sc["des"].boards[i]) >= 4]


def uvs_problem(sc: dict, cur, des, T: np.ndarray):
    used = used_boards(sc)
    tg = sc["target"]
    return _Problem([tg.boards[i] for i in used], [cur.boards[i] for i in used], [des.boards[i] for i in used],
                    T, T, SIMILARITY_WEIGHT, True), used


def true_params(sc: dict, prob: _Problem, used: list[int], T: np.ndarray) -> np.ndarray:
    """X = T A R A⁻¹ T⁻¹, H*_b = T A [r1 r2 t]_b (desired camera, one metric scale for all
    boards), a = T A (t_cur − R t_des), in prob's canonical gauge."""
    A = sc["A"]
    (R_d, t_d), (R_c, t_c) = sc["des_pose"], sc["cur_pose"]
    R = R_c @ R_d.T
    X = T @ A @ R @ np.linalg.inv(A) @ np.linalg.inv(T)
    Hs = []
    for i in used:
        spec = sc["target"].boards[i]
        Rb, tb = board_pose_cam(spec, sc["place"][spec.name], R_d, t_d)
        Hs.append((T @ A @ np.column_stack([Rb[:, 0], Rb[:, 1], tb])).ravel())
    a = T @ A @ (t_c - R @ t_d)
    return prob.canonical(np.concatenate([X.ravel()] + Hs + [a]))


def rotation_map(sc: dict, T: np.ndarray, x: np.ndarray) -> np.ndarray:
    """L (3,9): δX (row-major) → ω of the SO(3)-projected A⁻¹ R̄ A, linearised at the truth."""
    A = sc["A"]
    Ai = np.linalg.inv(A)
    Ti = np.linalg.inv(T)
    X = x[:9].reshape(3, 3)
    Rbar = Ti @ X @ T
    d = np.linalg.det(Rbar)
    Rbar_n = Rbar / np.cbrt(d)
    Rt = (Ai @ Rbar_n @ A).T
    L = np.zeros((3, 9))
    for k in range(9):
        dX = np.zeros(9)
        dX[k] = 1.0
        dR = Ti @ dX.reshape(3, 3) @ T
        dRn = (dR - np.trace(np.linalg.solve(Rbar, dR)) / 3 * Rbar) / np.cbrt(d)
        L[:, k] = vee(Rt @ (Ai @ dRn @ A))
    return L


def _null(G: np.ndarray, n: int) -> np.ndarray:
    """Orthonormal basis (n, n - rank G) of the complement of the rows of G."""
    _, s, Vt = np.linalg.svd(G, full_matrices=True)
    r = int(np.sum(s > 1e-12 * s[0]))
    return Vt[r:].T


def bound_uvs(sc: dict, sigma: float) -> dict:
    cur, des = true_frame(sc, "cur"), true_frame(sc, "des")
    T = similarity(np.vstack([b.xy for b in des.boards if len(b)]))
    prob, used = uvs_problem(sc, cur, des, T)
    x = true_params(sc, prob, used, T)
    r, J = prob(x, True)
    resid = float(np.max(np.abs(r[:-1])))
    # residual units: pixels (the conditioned residuals are divided by T's scale), checked by
    # moving every current corner 1 px along x: each x residual must move by exactly -1
    shifted = replace(cur, boards=tuple(replace(b, xy=b.xy + [1.0, 0.0]) for b in cur.boards))
    r1, _ = uvs_problem(sc, shifted, des, T)[0](x, False)
    nc = len(prob.BC)
    unit_err = float(np.max(np.abs(r1[:2 * nc:2] - r[:2 * nc:2] + 1.0)))
    Jr = J[:-1] / sigma
    G = prob.gauge(x)
    L = np.zeros((3, prob.n_par))
    L[:, :9] = rotation_map(sc, T, x)
    gauge_leak = float(np.max(np.abs(L @ G.T)) / np.max(np.abs(L)))
    out = {"resid_px": resid, "unit_err": unit_err, "gauge_leak": gauge_leak, "x": x, "T": T, "used": used,
           "sim": float(abs(r[-1]) / SIMILARITY_WEIGHT)}
    _, gs = similarity_defect_grad(x[:9].reshape(3, 3))
    gsim = np.zeros(prob.n_par)
    gsim[:9] = gs.ravel()
    for name, rows in (("crb_uvs", np.vstack([G, gsim])), ("crb_uvs_free", G)):
        N = _null(rows, prob.n_par)
        F = N.T @ Jr.T @ Jr @ N
        ev = np.linalg.eigvalsh(F)
        C = N @ np.linalg.inv(F) @ N.T
        out[name] = float(np.degrees(np.sqrt(np.trace(L @ C @ L.T))))
        out[name + "_cond"] = float(ev[-1] / ev[0])
    # the same with the fit's own weighted similarity row instead of the hard constraint
    Jw = J.copy()
    Jw[:-1] /= sigma
    Jw[-1] /= sigma
    N = _null(G, prob.n_par)
    C = N @ np.linalg.inv(N.T @ Jw.T @ Jw @ N) @ N.T
    out["crb_uvs_w"] = float(np.degrees(np.sqrt(np.trace(L @ C @ L.T))))
    return out


def _phys(sc: dict, p: np.ndarray):
    """(A, R, x_f, [(R_b, t_b)] board → desired camera) at the truth moved by p =
    [fx, fy, skew, cx, cy (each ×f), ω of R (left), δx_f, per board ω_b (left), δt_b]."""
    A0 = sc["A"]
    (R_d, t_d), (R_c, t_c) = sc["des_pose"], sc["cur_pose"]
    R0 = R_c @ R_d.T
    tg = sc["target"]
    f = A0[0, 0]
    A = A0 + f * np.array([[p[0], p[2], p[3]], [0, p[1], p[4]], [0, 0, 0]])
    R = cv2.Rodrigues(p[5:8])[0] @ R0
    xf = t_c - R0 @ t_d + p[8:11]
    poses = []
    for b, i in enumerate(used_boards(sc)):
        Rb, tb = board_pose_cam(tg.boards[i], sc["place"][tg.boards[i].name], R_d, t_d)
        o = 11 + 6 * b
        poses.append((cv2.Rodrigues(p[o:o + 3])[0] @ Rb, tb + p[o + 3:o + 6]))
    return A, R, xf, poses


def _num_jac(fun, n: int, h: float = 1e-6) -> np.ndarray:
    return np.column_stack([(fun(h * e) - fun(-h * e)) / (2 * h) for e in np.eye(n)])


def phys_model(sc: dict):
    """(uv(p), n): the predicted pixels of every used board's detected corners, desired image
    then current per board, as a function of _phys's p (n parameters)."""
    tg = sc["target"]
    used = used_boards(sc)
    pts = [(tg.boards[i].corner_xy(sc["des"].boards[i].ids), tg.boards[i].corner_xy(sc["cur"].boards[i].ids))
           for i in used]

    def uv(p):
        A, R, xf, poses = _phys(sc, p)
        out = []
        for (Rb, tb), (bd, bc) in zip(poses, pts):
            for xy, (Rk, tk) in ((bd, (Rb, tb)), (bc, (R @ Rb, R @ tb + xf))):
                q = (xy @ Rk[:, :2].T + tk) @ A.T
                out.append((q[:, :2] / q[:, 2:3]).ravel())
        return np.concatenate(out)
    return uv, 11 + 6 * len(used)


def fit_phys(sc: dict, uv, n: int, obs: np.ndarray, iterations: int = 8) -> np.ndarray:
    """Gauss–Newton of the physical model (bound_boards') on observed pixels, from the truth."""
    p = np.zeros(n)
    for _ in range(iterations):
        r = uv(p) - obs
        J = _num_jac(uv, n)
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        p = p + step
        if np.max(np.abs(step)) < 1e-12:
            break
    return p


def bound_boards(sc: dict, sigma: float, bu: dict) -> tuple[float, float, float, float, float]:
    """crb_boards °: what uvs knows, physically parametrised: A unknown (5, shared by both
    images), every board's pose in the desired camera unknown (6 each: the rig's layout is not
    known), the motion (R, x_f) unknown (6), each board's own geometry (metres) known, i.e. the
    rigid two-view model with A's upper-triangular form and the boards' metric grids. Central
    differences (h 1e-6, parameters of order 1). Returns (bound scored on R̄ = Â R̂ Â⁻¹ through
    the true A, bound scored on R̂, Fisher condition number, and two cross-checks: the same bound
    through uvs's _Problem Jacobian times ∂x/∂θ (relative difference), and the rotation map of
    _Problem times ∂X/∂θ against this one's (largest difference, relative))."""
    A0 = sc["A"]
    R0 = sc["cur_pose"][0] @ sc["des_pose"][0].T
    f = A0[0, 0]
    resid, n = phys_model(sc)
    J = _num_jac(resid, n) / sigma
    F = J.T @ J
    ev = np.linalg.eigvalsh(F)
    C = np.linalg.inv(F)
    L = np.zeros((3, n))
    L[:, :5] = rbar_score_cols(A0, R0, f)
    L[:, 5:8] = R0.T
    b4 = float(np.degrees(np.sqrt(np.trace(L @ C @ L.T))))
    b4R = float(np.degrees(np.sqrt(np.trace(C[5:8, 5:8]))))

    # cross-check through uvs's model: x(θ) in _Problem's canonical gauge, J_uvs ∂x/∂θ
    T = bu["T"]
    cur, des = true_frame(sc, "cur"), true_frame(sc, "des")
    prob, _ = uvs_problem(sc, cur, des, T)
    Ti = np.linalg.inv(T)

    def x_of(p):
        A, R, xf, poses = _phys(sc, p)
        X = T @ A @ R @ np.linalg.inv(A) @ Ti
        Hs = [(T @ A @ np.column_stack([Rb[:, 0], Rb[:, 1], tb])).ravel() for Rb, tb in poses]
        return prob.canonical(np.concatenate([X.ravel()] + Hs + [T @ A @ xf]))

    D = _num_jac(x_of, n)
    _, Ju = prob(bu["x"], True)
    Jc = Ju[:-1] @ D / sigma
    Cc = np.linalg.inv(Jc.T @ Jc)
    Lu = rotation_map(sc, T, bu["x"]) @ D[:9]
    chain = abs(float(np.degrees(np.sqrt(np.trace(Lu @ Cc @ Lu.T)))) / b4 - 1)
    lmap = float(np.max(np.abs(Lu - L)) / np.max(np.abs(L)))
    return b4, b4R, float(ev[-1] / ev[0]), chain, lmap


# ---------------------------------------------------------------------------------------------
# Monte-Carlo checks

def noisy(fc, sigma, rng):
    return replace(fc, boards=tuple(replace(b, xy=b.xy + sigma * rng.standard_normal(b.xy.shape)) for b in fc.boards))


def mc_check(sc: dict, sigma: float, bu: dict, n: int, rng) -> dict:
    A = sc["A"]
    (R_d, t_d), (R_c, t_c) = sc["des_pose"], sc["cur_pose"]
    R_true = R_c @ R_d.T
    cur, des = true_frame(sc, "cur"), true_frame(sc, "des")
    tg, used, T, x0 = sc["target"], bu["used"], bu["T"], bu["x"]
    Xd, Xc = rig_world(sc, des), rig_world(sc, cur)
    e_ml, e_pnp, e_phys, bad, t0 = [], [], [], 0, time.process_time()
    uv, n_phys = phys_model(sc)
    for _ in range(n):
        c, d = noisy(cur, sigma, rng), noisy(des, sigma, rng)
        Hc = [board_homography(tg.boards[i], c.boards[i])[0] for i in used]
        Hd = [board_homography(tg.boards[i], d.boards[i])[0] for i in used]
        fit = ml_rbar([tg.boards[i] for i in used], [c.boards[i] for i in used], [d.boards[i] for i in used],
                      Hc, Hd, np.eye(3), T, T, SIMILARITY_WEIGHT, True, start=x0)
        if fit.converged:
            e_ml.append(bs.rbar_error_deg(fit.rbar, A, R_true))
        else:
            bad += 1
        obs = np.concatenate([np.concatenate([d.boards[i].xy.ravel(), c.boards[i].xy.ravel()]) for i in used])
        Ap, Rp, _, _ = _phys(sc, fit_phys(sc, uv, n_phys, obs))
        e_phys.append(bs.rbar_error_deg(Ap @ Rp @ np.linalg.inv(Ap), A, R_true))
        Rs = [bs.pnp(Xd, np.vstack([b.xy for b in d.boards if len(b)]), A),
              bs.pnp(Xc, np.vstack([b.xy for b in c.boards if len(b)]), A)]
        e_pnp.append(rot_angle_deg((Rs[1] @ Rs[0].T).T @ R_true))
    e_ml, e_pnp, e_phys = np.array(e_ml), np.array(e_pnp), np.array(e_phys)
    return {"rms_ml": float(np.sqrt(np.mean(e_ml ** 2))), "rms_pnp": float(np.sqrt(np.mean(e_pnp ** 2))),
            "rms_phys": float(np.sqrt(np.mean(e_phys ** 2))),
            "med_ml": float(np.median(e_ml)), "med_pnp": float(np.median(e_pnp)),
            "not_converged": bad, "n": n, "cpu_s": time.process_time() - t0}


# ---------------------------------------------------------------------------------------------

def measured(sc: dict) -> tuple[str, float | None, float | None]:
    """bench_scenes' own scores of this scene: best's status and error, PnP's error (true A)."""
    (R_d, t_d), (R_c, t_c) = sc["des_pose"], sc["cur_pose"]
    R_true = R_c @ R_d.T
    vr = measure(sc["target"], sc["cur"], sc["des"], "best")
    e = bs.rbar_error_deg(vr.rbar, sc["A"], R_true) if vr.ok else None
    Rs = []
    for fc in (sc["des"], sc["cur"]):
        img = [b.xy for b in fc.boards if len(b)]
        Rs.append(bs.pnp(rig_world(sc, fc), np.vstack(img), sc["A"]) if img else None)
    p = rot_angle_deg((Rs[1] @ Rs[0].T).T @ R_true) if all(r is not None for r in Rs) else None
    return vr.status, e, p


def corner_errors(sc: dict) -> np.ndarray:
    """(k,2) detected − true pixel errors of both images."""
    out = []
    for which in ("des", "cur"):
        truth = project_corners(sc["target"], sc["place"], sc["A"], *sc[which + "_pose"])
        for i, b in enumerate(sc[which].boards):
            if len(b):
                out.append(b.xy - truth[i][b.ids])
    return np.vstack(out)


def run(fams, n_scenes: int, seed: int, n_mc: int, mc_scenes: int) -> dict:
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for fam in fams:
            t0 = time.process_time()
            rng = np.random.default_rng([seed, zlib.crc32(fam.name.encode())])   # bench_scenes' stream
            scenes = [detected_scene(fam, rng, Path(tmp), i) for i in range(n_scenes)]
            err = np.vstack([corner_errors(s) for s in scenes])
            sigma = float(np.sqrt(np.mean(err ** 2)))                             # per axis, pooled
            mad = float(1.4826 * np.median(np.abs(err - np.median(err, axis=0))))
            rows = []
            for i, sc in enumerate(scenes):
                if len(used_boards(sc)) < 2 or min(sc["des"].n_corners, sc["cur"].n_corners) < 6:
                    rows.append({"i": i, "skip": "fewer than 2 boards with 4 corners in both images"})
                    continue
                b1, b3, b3R, jerr = bounds_known_rig(sc, sigma)
                bu = bound_uvs(sc, sigma)
                b4, b4R, c4, chain, lmap = bound_boards(sc, sigma, bu)
                status, e_best, e_pnp = measured(sc)
                row = {"i": i, "b1": b1, "b3": b3, "b3R": b3R, "b4": b4, "b4R": b4R, "b4_cond": c4, "chain": chain, "lmap": lmap, "jac_err": jerr, "status": status, "best": e_best,
                       "pnp": e_pnp, "true_deg": rot_angle_deg(sc["cur_pose"][0] @ sc["des_pose"][0].T),
                       "n": (sc["des"].n_corners, sc["cur"].n_corners), "nb": len(bu["used"]),
                       **{k: v for k, v in bu.items() if k not in ("x", "T", "used")}}
                if len(rows) - sum("skip" in r for r in rows) < mc_scenes and n_mc > 0:
                    row["mc"] = mc_check(sc, sigma, bu, n_mc, np.random.default_rng([seed, i, 7]))
                rows.append(row)
                print(f"{fam.name} {i}: crb_pnp {b1:.4f}° crb_uvs {bu['crb_uvs']:.4f}° "
                      f"({bu['crb_uvs'] / b1:.2f}×) crb_boards {b4:.4f}° ({b4 / b1:.2f}×) crb_noA {b3:.4f}° ({b3 / b1:.2f}×) "
                      f"resid {bu['resid_px']:.1e} px best {status} "
                      + (f"mc ml/crb {row['mc']['rms_ml'] / bu['crb_uvs']:.2f} pnp/crb {row['mc']['rms_pnp'] / b1:.2f}"
                         if "mc" in row else ""), flush=True)
            res[fam.name] = {"sigma": sigma, "sigma_mad": mad, "bias": err.mean(axis=0), "n_err": len(err),
                             "rows": rows, "cpu_s": time.process_time() - t0}
            print(f"{fam.name}: σ {sigma:.4f} px (MAD {mad:.4f}), {time.process_time() - t0:.0f} s CPU", flush=True)
    return res


def _med(x):
    x = [v for v in x if v is not None]
    return float(np.median(x)) if x else float("nan")


def write(res: dict, fams, n_scenes: int, seed: int, n_mc: int) -> str:
    L = ["# Cramér–Rao bounds for R on the ChArUco scene families (bench/bench_crb.py)", "",
         f"The first {n_scenes} scenes of each family of bench/bench_scenes.py (seed {seed}: the same scenes, "
         "renders and detections as there). Per scene, i.i.d. isotropic Gaussian noise σ on the detected "
         "corners of both images, placed at their true projections; bounds are the RMS rotation angle "
         "sqrt(trace Cov ω) of R = R_cur R_desᵀ:", "",
         "- **crb_pnp**: A and the rig's layout known, both camera poses unknown (6 + 6) — the information "
         "of bench_scenes' calibrated PnP.",
         "- **crb_uvs**: uvs's rigid ML model exactly (vision.mlfit._Problem as _measure_charuco builds it: "
         "X, H*_b per board, a; reprojection of both images' corners), s(X) = 0 as a constraint (the fit's "
         f"similarity row, weight {SIMILARITY_WEIGHT:g}, is a hard constraint: the weighted and the constrained "
         "bound agree), gauge projected out; Cov X mapped linearly to ω of A⁻¹R̄A. crb_uvs_free: without s(X) = 0.",
         "- **crb_boards**: exactly what uvs knows, physically parametrised: A unknown (5, one A for both "
         "images), each board's pose in the desired camera unknown (6 a board: the layout is not known), "
         "the motion R, x_f unknown (6), each board's metric grid known. This is the floor of any "
         "estimator with uvs's knowledge; crb_uvs ≥ crb_boards because the rigid model relaxes A's "
         "upper-triangular form shared by X and every H*_b (X need only be similar to a rotation, each "
         "H*_b is a free homography).",
         "- **crb_noA**: the rig's layout known, A unknown (fx, fy, skew, cx, cy) + both poses (17): the "
         "best any estimator can do without A.", "",
         "The ratios do not depend on σ (every bound is proportional to it). σ: per-axis RMS of "
         "bench_scenes' detections against the renderer's true corners, pooled over the family's scenes.", "",
         "## Summary", "",
         "| family | σ px (MAD) | scenes | median crb_pnp ° | median crb_uvs / crb_pnp | median crb_boards / crb_pnp | "
         "median crb_noA / crb_pnp | crb_uvs / crb_pnp, best-accepted scenes | measured best / PnP, these scenes "
         "(accepted) | measured best / PnP, scenes.md (40) | measured / bound, PnP & best (accepted) | 1.5× possible? |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    scenes_md = {"near": 1.99, "dicts": 1.78, "far_small": 2.20, "skew_jpeg_blur": 0.91}
    mc_lines = []
    for fam in fams:
        r = res[fam.name]
        rows = [x for x in r["rows"] if "skip" not in x]
        q2 = [x["crb_uvs"] / x["b1"] for x in rows]
        q3 = [x["b3"] / x["b1"] for x in rows]
        q4 = [x["b4"] / x["b1"] for x in rows]
        acc = [x for x in rows if x["best"] is not None and x["pnp"] is not None]
        q2a = [x["crb_uvs"] / x["b1"] for x in acc]
        meas = (_med([x["best"] for x in acc]) / _med([x["pnp"] for x in acc])) if acc else float("nan")
        m2, m3, m4 = _med(q2), _med(q3), _med(q4)
        verdict = ("no: not even with the rig's layout" if m3 > 1.5 else
                   "only with the rig's layout (no estimator with uvs's knowledge)" if m4 > 1.5 else
                   "with uvs's knowledge but not uvs's rigid model (needs A's structure)" if m2 > 1.5 else
                   "yes, within uvs's rigid model")
        L.append(f"| {fam.name} | {r['sigma']:.3f} ({r['sigma_mad']:.3f}) | {len(rows)} | {_med([x['b1'] for x in rows]):.4f} | "
                 f"{m2:.2f} (range {min(q2):.2f}–{max(q2):.2f}) | {m4:.2f} (range {min(q4):.2f}–{max(q4):.2f}) | "
                 f"{m3:.2f} (range {min(q3):.2f}–{max(q3):.2f}) | "
                 f"{_med(q2a):.2f} ({len(acc)}) | {meas:.2f} ({len(acc)}) | {scenes_md.get(fam.name, float('nan')):.2f} | "
                 f"{_med([x['pnp'] / x['b1'] for x in acc]):.2f}, {_med([x['best'] / x['crb_uvs'] for x in acc]):.2f} | {verdict} |")
        for x in rows:
            if "mc" in x:
                m = x["mc"]
                mc_lines.append(f"| {fam.name} {x['i']} | {x['crb_uvs']:.4f} | {m['rms_ml']:.4f} | "
                                f"{m['rms_ml'] / x['crb_uvs']:.2f} | {x['b4']:.4f} | {m['rms_phys']:.4f} | "
                                f"{m['rms_phys'] / x['b4']:.2f} | {x['b1']:.4f} | {m['rms_pnp']:.4f} | "
                                f"{m['rms_pnp'] / x['b1']:.2f} | {m['rms_ml'] / m['rms_pnp']:.2f} | "
                                f"{m['rms_phys'] / m['rms_pnp']:.2f} | {m['not_converged']}/{m['n']} |")
    L += ["", "measured / bound: median over the accepted scenes of (the scene's error on bench_scenes' own "
          "detections) / (its bound at the family's σ); for a Gaussian error with the bound's covariance "
          "the median angle is about 0.9× the RMS (0.89 if isotropic), so ≈ 0.9 means the detections behave "
          "like i.i.d. σ noise for that estimator and much more means errors the i.i.d. model does not have "
          "(correlated or biased corners).", ""]
    L += ["Caveat (skew): cv2.solvePnP and solvePnPRefineLM ignore A's skew A[0,1] (OpenCV's camera model "
          "has fx, fy, cx, cy only; checked: cv2.projectPoints of a skewed A differs from A·X by skew·y/z). In "
          "skew_jpeg_blur (skew 0–8 px) bench_scenes' 'calibrated' PnP is therefore mis-modelled, which its "
          "Monte-Carlo row below shows (PnP RMS 1.26× crb_pnp on true corners with i.i.d. noise, the other "
          "families 0.96–1.01×), and the measured best / PnP of 0.91 there compares against a handicapped "
          "reference; crb_pnp is the bound of a PnP that models the skew.", ""]
    L += ["", f"## Monte-Carlo checks ({n_mc} draws of σ noise on the true corners)", "",
          "ML = ml_rbar (rigid, the fit's weight, started from the truth) against crb_uvs; phys = Gauss–Newton "
          "of crb_boards' model (A, board poses, motion; R̄ = Â R̂ Â⁻¹ scored like best) against crb_boards; "
          "PnP = bench_scenes.pnp (SQPnP + LM, true A, per image) against crb_pnp. RMS rotation error °.", "",
          "| scene | crb_uvs | ML RMS | ML / crb_uvs | crb_boards | phys RMS | phys / crb_boards | crb_pnp | PnP RMS | "
          "PnP / crb_pnp | ML / PnP (RMS) | phys / PnP (RMS) | ML not converged |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"] + mc_lines
    L += ["", "## Per scene", "",
          "crb_boards (R̂), crb_noA (R̂): the same bounds scored on the estimated R itself instead of R̄ = Â R̂ Â⁻¹ "
          "through the true A (what an estimator that outputs R, not R̄, would be held to).", "",
          "| scene | boards | corners des/cur | true R ° | crb_pnp ° | crb_uvs ° | crb_uvs_free ° | crb_boards ° | crb_boards (R̂) ° | "
          "crb_noA ° | crb_noA (R̂) ° | uvs/pnp | boards/pnp | noA/pnp | best status | best ° | PnP ° | "
          "true-parameter residual px | Fisher cond (uvs, boards) |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for fam in fams:
        for x in res[fam.name]["rows"]:
            if "skip" in x:
                L.append(f"| {fam.name} {x['i']} | {x['skip']} |" + " |" * 18)
                continue
            L.append(f"| {fam.name} {x['i']} | {x['nb']} | {x['n'][0]}/{x['n'][1]} | {x['true_deg']:.1f} | {x['b1']:.4f} | "
                     f"{x['crb_uvs']:.4f} | {x['crb_uvs_free']:.4f} | {x['b4']:.4f} | {x['b4R']:.4f} | {x['b3']:.4f} | {x['b3R']:.4f} | "
                     f"{x['crb_uvs'] / x['b1']:.2f} | "
                     f"{x['b4'] / x['b1']:.2f} | {x['b3'] / x['b1']:.2f} | {x['status']} | "
                     + (f"{x['best']:.4f}" if x["best"] is not None else "–") + " | "
                     + (f"{x['pnp']:.4f}" if x["pnp"] is not None else "–")
                     + f" | {x['resid_px']:.1e} | {x['crb_uvs_cond']:.1e}, {x['b4_cond']:.1e} |")
    jmax = max(x["jac_err"] for f in fams for x in res[f.name]["rows"] if "skip" not in x)
    wdev = max(abs(x["crb_uvs_w"] / x["crb_uvs"] - 1) for f in fams for x in res[f.name]["rows"] if "skip" not in x)
    leak = max(x["gauge_leak"] for f in fams for x in res[f.name]["rows"] if "skip" not in x)
    uerr = max(x["unit_err"] for f in fams for x in res[f.name]["rows"] if "skip" not in x)
    chain = max(x["chain"] for f in fams for x in res[f.name]["rows"] if "skip" not in x)
    lmap = max(x["lmap"] for f in fams for x in res[f.name]["rows"] if "skip" not in x)
    rmax = max(x["resid_px"] for f in fams for x in res[f.name]["rows"] if "skip" not in x)
    L += ["", f"Checks: the analytic pose/intrinsics Jacobian matches central differences to {jmax:.1e} (relative); "
          f"the bound with the fit's weighted similarity row differs from the constrained one by at most {wdev:.1e} "
          f"(relative); the rotation map annihilates the gauge directions to {leak:.1e}; the true parameters of "
          f"_Problem reproduce the true corners to {rmax:.1e} px; _Problem's residuals are pixels (a 1 px shift of "
          f"the observations moves them by 1 to {uerr:.1e}); crb_boards recomputed through _Problem's Jacobian "
          f"times ∂x/∂θ (the physical model embedded in uvs's) agrees to {chain:.1e} (relative) and _Problem's "
          f"rotation map times ∂X/∂θ equals crb_boards' to {lmap:.1e}, so crb_boards ≤ crb_uvs is a nesting, "
          "not an accident of two codes.", ""]
    return "\n".join(L)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--families", default=",".join(CHARUCO))
    ap.add_argument("--mc", type=int, default=200)
    ap.add_argument("--mc-scenes", type=int, default=1, help="Monte-Carlo checks on the first N scenes of each family")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "crb.md")
    a = ap.parse_args()
    fams = [f for f in bs.FAMILIES if f.name in a.families.split(",") and f.kind == "charuco"]
    res = run(fams, a.scenes, a.seed, a.mc, a.mc_scenes)
    text = write(res, fams, a.scenes, a.seed, a.mc)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
