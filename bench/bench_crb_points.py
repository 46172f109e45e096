"""Cramér–Rao lower bound for R of a ``kind: points`` target, against calibrated PnP.

How accurate can any (unbiased) estimator of R̄ be from what a points target tells uvs? A points
target gives named pixels in the desired image, which of them lie on one plane (the coplanar set)
and families of point pairs on parallel 3-D lines. The calibration A, the 3-D points and the
motion are unknown. Calibrated PnP, the reference of bench_scenes, knows A and every 3-D point.

Per scene of bench_scenes' ``points_box`` family (the same scenes: same seed, same draws), with
i.i.d. isotropic Gaussian noise σ on every corner of both images, at their TRUE projections:

1. ``crb_pnp``: A and the box's 3-D points known; unknowns the desired and the current camera
   poses (6 + 6). R = R_cur R_desᵀ; the bound is sqrt(trace Cov ω) of ω = ω_cur − R ω_des.
2. ``crb_points``: what the target tells uvs, and nothing else. In the affine frame of the two
   views (P* = [I | 0], P = [R̄ | e], e = A x_f), every point is X̃_j = (u_j, v_j, 1)/ρ_j, which
   is A times its 3-D position in the desired camera (ρ_j its inverse depth), so parallelism
   and coplanarity hold for X̃ as for the metric points. Unknowns: R̄ (9), e (3), each point's
   true desired pixel (2) and ρ_j (1). Residuals: every point's projection in both images.
   Constraints: each family's lines parallel (d_1 × d_k = 0), the coplanar set on one plane,
   R̄ similar to a rotation (c1³ det − c2³ = 0, the rule of vision.measurement for any scale),
   and the two gauges fixed (‖R̄‖ and Σρ at their true values). The bound is the constrained
   Cramér–Rao bound G U (Uᵀ F U)⁻¹ Uᵀ Gᵀ (U: null space of the constraints' Jacobian) of
   ω = vee(skew(Rᵀ M)), M = A⁻¹ R̄ A / det(R̄)^⅓ with the true A: exactly the score of
   bench_scenes (the angle of SO(3)-projected A⁻¹R̄A against the true R), linearised.

Both bounds scale with σ, so their ratio does not depend on it. Every Jacobian is analytic and
checked against central differences on the first scene; the true parameters satisfy every
constraint and reproduce every corner (printed).

Run:  python bench/bench_crb_points.py [--scenes 120] [--seed 0]
Writes bench/results/crb_points.md. On demand, not a test.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import zlib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_scenes  # noqa: E402
from uvs_cli.geometry.se3 import skew  # noqa: E402
from uvs_cli.sim.render_box import points_world, project_points  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _dpi(q: np.ndarray) -> np.ndarray:
    """(n,2,3) ∂(q1/q3, q2/q3)/∂q."""
    w = 1.0 / q[:, 2]
    D = np.zeros((len(q), 2, 3))
    D[:, 0, 0] = D[:, 1, 1] = w
    D[:, 0, 2] = -q[:, 0] * w * w
    D[:, 1, 2] = -q[:, 1] * w * w
    return D


def vee(S: np.ndarray) -> np.ndarray:
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


# ---------------------------------------------------------------------------------------------
# 1. calibrated PnP

def whiten(J: np.ndarray, rho: float) -> np.ndarray:
    """Rows [desired (2n) | current (2n)] of a Jacobian, whitened for noise whose error of one
    corner coordinate in the current image correlates by ρ with the same one in the desired
    image (covariance [[1, ρ], [ρ, 1]] per pair): L⁻¹ J, L the pair's Cholesky factor."""
    m = len(J) // 2
    Jd, Jc = J[:m], J[m:]
    return np.vstack([Jd, (Jc - rho * Jd) / np.sqrt(1.0 - rho ** 2)])


def crb_pnp(X: np.ndarray, A: np.ndarray, Pd, Pc, rho: float = 0.0) -> float:
    """RMS rotation bound (rad, σ = 1 px) of calibrated PnP on both images."""
    blocks = []
    for R, t in (Pd, Pc):
        Xc = X @ R.T + t
        D = _dpi(Xc @ A.T) @ A                                    # ∂uv/∂X_cam
        J = np.concatenate([D @ -np.stack([skew(p) for p in X @ R.T]), D], axis=2)   # (n,2,6)
        blocks.append(J.reshape(-1, 6))
    n = len(X)
    J = np.zeros((4 * n, 12))
    J[:2 * n, :6], J[2 * n:, 6:] = blocks
    J = whiten(J, rho)
    C = np.linalg.inv(J.T @ J)
    R = Pc[0] @ Pd[0].T
    G = np.zeros((3, 12))
    G[:, 0:3], G[:, 6:9] = -R, np.eye(3)
    return float(np.sqrt(np.trace(G @ C @ G.T)))


# ---------------------------------------------------------------------------------------------
# 2. what a points target tells uvs

class PointsModel:
    """θ = [R̄ (9, row-major) | e (3) | u_j, v_j (2n) | ρ_j (n)]."""

    def __init__(self, n: int, families: list[list[tuple[int, int]]], coplanar: list[int]):
        self.n, self.families, self.coplanar = n, families, coplanar

    def split(self, th):
        n = self.n
        return th[:9].reshape(3, 3), th[9:12], th[12:12 + 2 * n].reshape(n, 2), th[12 + 2 * n:]

    def size(self) -> int:
        return 12 + 3 * self.n

    def residuals(self, th):
        Rb, e, uv, rho = self.split(th)
        x = np.column_stack([uv, np.ones(self.n)])
        q = x @ Rb.T + rho[:, None] * e
        return np.concatenate([uv.ravel(), (q[:, :2] / q[:, 2:3]).ravel()])

    def jacobian(self, th):
        Rb, e, uv, rho = self.split(th)
        n = self.n
        x = np.column_stack([uv, np.ones(n)])
        q = x @ Rb.T + rho[:, None] * e
        D = _dpi(q)
        J = np.zeros((4 * n, self.size()))
        for j in range(n):
            J[2 * j, 12 + 2 * j] = J[2 * j + 1, 12 + 2 * j + 1] = 1.0
            r = slice(2 * n + 2 * j, 2 * n + 2 * j + 2)
            dq = np.zeros((3, self.size()))
            for i in range(3):
                dq[i, 3 * i:3 * i + 3] = x[j]                 # ∂q_i/∂R̄_ik = x_k
            dq[:, 9:12] = rho[j] * np.eye(3)
            dq[:, 12 + 2 * j] = Rb[:, 0]
            dq[:, 12 + 2 * j + 1] = Rb[:, 1]
            dq[:, 12 + 2 * n + j] = e
            J[r] = D[j] @ dq
        return J

    def _X(self, th):
        _, _, uv, rho = self.split(th)
        return np.column_stack([uv, np.ones(self.n)]) / rho[:, None]

    def _dX(self, th, j):
        """(3, size) ∂X̃_j/∂θ."""
        _, _, uv, rho = self.split(th)
        n = self.n
        out = np.zeros((3, self.size()))
        out[0, 12 + 2 * j] = out[1, 12 + 2 * j + 1] = 1.0 / rho[j]
        out[:, 12 + 2 * n + j] = -np.array([uv[j, 0], uv[j, 1], 1.0]) / rho[j] ** 2
        return out

    def constraints(self, th, ref):
        """(values, Jacobian): parallel families, coplanar set, similarity, the two gauges."""
        Rb, _, _, rho = self.split(th)
        X = self._X(th)
        vals, rows = [], []
        for fam in self.families:
            a0, b0 = fam[0]
            d1 = X[b0] - X[a0]
            dd1 = self._dX(th, b0) - self._dX(th, a0)
            for a, b in fam[1:]:
                dk = X[b] - X[a]
                ddk = self._dX(th, b) - self._dX(th, a)
                vals.extend(np.cross(d1, dk))
                rows.extend(-skew(dk) @ dd1 + skew(d1) @ ddk)
        s = self.coplanar
        if len(s) >= 4:
            a, b = X[s[1]] - X[s[0]], X[s[2]] - X[s[0]]
            da, db = self._dX(th, s[1]) - self._dX(th, s[0]), self._dX(th, s[2]) - self._dX(th, s[0])
            for k in s[3:]:
                c = X[k] - X[s[0]]
                dc = self._dX(th, k) - self._dX(th, s[0])
                vals.append(float(np.linalg.det(np.column_stack([a, b, c]))))
                rows.append(np.cross(b, c) @ da + np.cross(c, a) @ db + np.cross(a, b) @ dc)
        c1 = np.trace(Rb)
        c2 = 0.5 * (c1 ** 2 - np.trace(Rb @ Rb))
        det = np.linalg.det(Rb)
        vals.append(c1 ** 3 * det - c2 ** 3)
        g = 3 * c1 ** 2 * det * np.eye(3) + c1 ** 3 * det * np.linalg.inv(Rb).T - 3 * c2 ** 2 * (c1 * np.eye(3) - Rb.T)
        row = np.zeros(self.size())
        row[:9] = g.ravel()
        rows.append(row)
        Rb_ref, rho_ref = ref
        vals.append(float(np.sum(Rb ** 2) - np.sum(Rb_ref ** 2)))
        row = np.zeros(self.size())
        row[:9] = 2 * Rb.ravel()
        rows.append(row)
        vals.append(float(rho.sum() - rho_ref.sum()))
        row = np.zeros(self.size())
        row[12 + 2 * self.n:] = 1.0
        rows.append(row)
        return np.array(vals), np.array(rows)

    def score_jacobian(self, th, A, R):
        """(3, size) ∂ω/∂θ, ω = vee(skew(Rᵀ M)), M = A⁻¹R̄A/det(R̄)^⅓, at det R̄ = 1."""
        Rb = self.split(th)[0]
        Ai = np.linalg.inv(A)
        G = np.zeros((3, self.size()))
        Rbi = np.linalg.inv(Rb)
        for k in range(9):
            E = np.zeros(9)
            E[k] = 1.0
            E = E.reshape(3, 3)
            dM = Ai @ E @ A - np.trace(Rbi @ E) / 3.0 * (Ai @ Rb @ A)
            S = R.T @ dM
            G[:, k] = vee(0.5 * (S - S.T))
        return G


def crb_points(model: PointsModel, th: np.ndarray, A: np.ndarray, R: np.ndarray, rho: float = 0.0) -> float:
    """RMS rotation bound (rad, σ = 1 px) of any unbiased estimator with the target's knowledge."""
    J = whiten(model.jacobian(th), rho)
    _, C = model.constraints(th, (model.split(th)[0], model.split(th)[3]))
    _, sv, vt = np.linalg.svd(C)
    rank = int(np.sum(sv > 1e-9 * sv[0]))
    U = vt[rank:].T
    F = U.T @ J.T @ J @ U
    G = model.score_jacobian(th, A, R) @ U
    return float(np.sqrt(np.trace(G @ np.linalg.solve(F, G.T))))


def truth(box, target, A, Pd, Pc):
    names = list(target.names)
    X = points_world(box, names)
    (R_d, t_d), (R_c, t_c) = Pd, Pc
    R = R_c @ R_d.T
    x_f = t_c - R @ t_d
    Xd = X @ R_d.T + t_d
    q = Xd @ A.T
    uv = q[:, :2] / q[:, 2:3]
    Rb = A @ R @ np.linalg.inv(A)
    th = np.concatenate([Rb.ravel(), A @ x_f, uv.ravel(), 1.0 / q[:, 2]])
    Xc = X @ R_c.T + t_c
    qc = Xc @ A.T
    obs = np.concatenate([uv.ravel(), (qc[:, :2] / qc[:, 2:3]).ravel()])
    fams = [[(int(a), int(b)) for a, b in f] for f in target.families]
    return PointsModel(len(names), fams, list(target.coplanar)), th, obs, X, R


def check(model: PointsModel, th: np.ndarray, obs: np.ndarray) -> tuple[float, float, float]:
    """(largest residual at the truth px, largest constraint at the truth (relative), largest
    relative error of the analytic Jacobians against central differences)."""
    res = float(np.abs(model.residuals(th) - obs).max())
    ref = (model.split(th)[0], model.split(th)[3])
    cv, CJ = model.constraints(th, ref)
    scale = np.abs(CJ).max(axis=1) * np.abs(th).max()
    con = float(np.max(np.abs(cv) / scale))
    J = model.jacobian(th)
    Jn, Cn = np.zeros_like(J), np.zeros_like(CJ)
    for k in range(len(th)):
        h = 1e-6 * max(1.0, abs(th[k]))
        tp, tm = th.copy(), th.copy()
        tp[k] += h
        tm[k] -= h
        Jn[:, k] = (model.residuals(tp) - model.residuals(tm)) / (2 * h)
        Cn[:, k] = (model.constraints(tp, ref)[0] - model.constraints(tm, ref)[0]) / (2 * h)
    jerr = max(float(np.abs(J - Jn).max() / np.abs(J).max()),
               float(np.max(np.abs(CJ - Cn).max(axis=1) / np.abs(CJ).max(axis=1))))
    return res, con, jerr


def run(n_scenes: int, seed: int) -> list[dict]:
    fam = next(f for f in bench_scenes.FAMILIES if f.name == "points_box")
    rng = np.random.default_rng([seed, zlib.crc32(fam.name.encode())])   # bench_scenes' draws
    seen, pixels = [], []
    original, original_pnp = bench_scenes._run_box, bench_scenes.pnp

    def recording(fam_, rng_, box, target, A, Pd, Pc, n_frames):
        out = original(fam_, rng_, box, target, A, Pd, Pc, n_frames)
        seen.append((box, target, A, Pd, Pc, out))
        return out

    def pnp_recording(X, img, A):          # the tracked corners PnP is given (desired, current)
        pixels.append(np.array(img, float))
        return original_pnp(X, img, A)

    bench_scenes._run_box, bench_scenes.pnp = recording, pnp_recording
    rows = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(n_scenes):
                bench_scenes.run_points(fam, rng, Path(tmp), i)
                box, target, A, Pd, Pc, out = seen[-1]
                model, th, obs, X, R = truth(box, target, A, Pd, Pc)
                names = list(target.names)
                ed = pixels[-2] - project_points(box, names, A, *Pd)
                ec = pixels[-1] - project_points(box, names, A, *Pc)
                ok = np.isfinite(ed).all(1) & np.isfinite(ec).all(1)
                row = {"true_deg": out["true_deg"], "n": model.n, "n_families": len(model.families),
                       "pnp": crb_pnp(X, A, Pd, Pc), "points": crb_points(model, th, A, R),
                       "measured_best": out["est"]["best"][1],
                       "measured_pnp": out["pnp"], "corner_px": out["corner_px"],
                       "error_corr": float(np.corrcoef(ed[ok].ravel(), ec[ok].ravel())[0, 1])}
                # the same bounds for the noise as the tracker makes it: correlated between the
                # two images by this scene's measured ρ
                row["pnp_corr"] = crb_pnp(X, A, Pd, Pc, row["error_corr"])
                row["points_corr"] = crb_points(model, th, A, R, row["error_corr"])
                if i == 0:
                    row["check"] = check(model, th, obs)
                rows.append(row)
                print(f"scene {i}: R {row['true_deg']:.1f}°, {model.n} points, bound ratio "
                      f"{row['points'] / row['pnp']:.2f}", flush=True)
    finally:
        bench_scenes._run_box, bench_scenes.pnp = original, original_pnp
    return rows


def write(rows: list[dict], n_scenes: int, seed: int) -> str:
    ratio = np.array([r["points"] / r["pnp"] for r in rows])
    ratio_c = np.array([r["points_corr"] / r["pnp_corr"] for r in rows])
    e = np.concatenate([r["corner_px"] for r in rows])
    sigma = float(np.sqrt(np.mean(e ** 2) / 2))          # per axis, pooled
    res, con, jerr = rows[0]["check"]
    mb = [(r["measured_best"], r["measured_pnp"]) for r in rows
          if r["measured_best"] is not None and r["measured_pnp"] is not None]
    meas = np.median([b for b, _ in mb]) / np.median([p for _, p in mb]) if mb else float("nan")
    L = [
        "# Cramér–Rao bound for a points target (bench/bench_crb_points.py)", "",
        f"bench_scenes' `points_box` family, the same {n_scenes} scenes (seed {seed}). "
        "`PnP`: calibrated PnP's bound (A and the 3-D points known). `target`: the bound of any "
        "unbiased estimator that knows what a points target tells uvs (the pixels, the coplanar "
        "set, the parallel families; A, the points and the motion unknown). Both are RMS "
        "rotation errors of A⁻¹R̄A (bench_scenes' score), for the corners' measured noise "
        f"σ = {sigma:.3f} px per axis (pooled, tracked corners against the render's truth); "
        "their ratio does not depend on σ.", "",
        "| | median | p10 | p90 | min |",
        "|---|---|---|---|---|",
        f"| bound ratio target / PnP | {np.median(ratio):.2f} | {np.quantile(ratio, 0.1):.2f} | "
        f"{np.quantile(ratio, 0.9):.2f} | {ratio.min():.2f} |",
        f"| bound ratio, noise correlated between the images (each scene's measured ρ) | "
        f"{np.median(ratio_c):.2f} | {np.quantile(ratio_c, 0.1):.2f} | {np.quantile(ratio_c, 0.9):.2f} | {ratio_c.min():.2f} |",
        f"| PnP bound ° (σ = {sigma:.3f} px) | {np.degrees(np.median([r['pnp'] for r in rows])) * sigma:.4f} | | | |",
        f"| target bound ° (σ = {sigma:.3f} px) | {np.degrees(np.median([r['points'] for r in rows])) * sigma:.4f} | | | |",
        f"| measured `best` ° (bench_scenes) | {np.median([b for b, _ in mb]):.4f} | | | |",
        f"| measured PnP ° (bench_scenes) | {np.median([p for _, p in mb]):.4f} | | | |",
        "",
        f"Measured on the same scenes (bench_scenes): `best` / PnP = {meas:.2f} (ratio of medians). "
        "The bounds assume independent noise in the two images. The tracked corners' errors are "
        "not independent: the tracker carries a corner's offset from frame to frame (correlation "
        f"of a corner's error in the desired and the current image: median "
        f"{np.median([r['error_corr'] for r in rows]):.2f} over the scenes), so much of it is the "
        "same in both images and cancels in PnP's R_cur R_desᵀ, which lands below its own "
        "bound. Measured against the same-σ bound, `best` is close to what the target's "
        f"knowledge allows; no scene's bound ratio is below {ratio.min():.2f} for independent "
        f"noise, nor below {ratio_c.min():.2f} for noise correlated as measured, so 1.5× "
        "calibrated PnP is out of reach of any unbiased estimator on these targets.",
        "",
        f"Checks (first scene): largest residual at the truth {res:.1e} px; largest constraint "
        f"at the truth {con:.1e} (relative); analytic Jacobians against central differences "
        f"{jerr:.1e} (relative).", "",
    ]
    return "\n".join(L)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=120)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "crb_points.md")
    a = ap.parse_args()
    rows = run(a.scenes, a.seed)
    text = write(rows, a.scenes, a.seed)
    a.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
