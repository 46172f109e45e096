"""Maximum-likelihood R̄ from every corner of both images (the ``refined`` and ``rigid`` estimators).

Model, in image coordinates conditioned by one similarity T for both images (so that
X = T R̄ T⁻¹ is similar to R̄): desired corners p*_i ~ H*_b b_i, current corners
p_i ~ H_b b_i for the board points b_i = (x, y, 1) of board b, with

- ``refined``: H_b = [X h*_b1, X h*_b2, h_b3] (a free third column per board);
- ``rigid``:   H_b = X H*_b + a e3ᵀ, one a = A x_f for all boards (X = R X* + x_f, SPEC §1).

Unknowns: X, every H*_b, and a (rigid) or every h_b3 (refined). The cost is the squared pixel
reprojection error of all corners in both images plus w² s(X)², where
s(X) = c2(X)/det(X)^⅔ - tr(X)/det(X)^⅓ is zero exactly when X is similar to a rotation
(sum of principal 2×2 minors = trace at det 1) — true of every A R A⁻¹.

Gauge (parameter changes that move no residual), fixed here instead of left to the damping:
rigid: X → sX with a → sa, and every H*_b → sH*_b with a → sa (2 directions); refined: X → sX
with every h_b3 → s h_b3, and per board H*_b → s H*_b with h_b3 → s h_b3 (1 + n_boards). The
canonical gauge is det X = 1 and unit mean ‖H*_b‖ (rigid) or unit ‖H*_b‖ each (refined). s(X)
is homogeneous of degree 0, so the gauge leaves it unchanged too. The Jacobian is analytic and
the residuals of all corners are evaluated at once (no loop over corners or boards).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uvs_cli.geometry.lsq import LsqResult, levenberg_marquardt
from uvs_cli.vision.features import homogeneous


# Weight (per pixel of reprojection error) of the "similar to a rotation" invariant in
# ``refined``; large enough to act as a hard constraint (swept on bench/bench_vision.py).
ML_SIMILARITY_WEIGHT = 1e5


def similarity_defect(X: np.ndarray) -> float:
    """s(X) = c2(X)/det(X)^⅔ - tr(X)/det(X)^⅓: zero exactly when X/∛det X has the
    characteristic polynomial of a rotation; independent of the scale of X."""
    return float(similarity_defect_grad(X)[0])


_EYE = np.eye(3)
_EYE9 = np.eye(9)
# ∂²c2/∂X_ij∂X_kl = δij δkl - δjk δil (row-major 9×9)
_D2C2 = (np.einsum("ij,kl->ijkl", _EYE, _EYE) - np.einsum("jk,il->ijkl", _EYE, _EYE)).reshape(9, 9)


def similarity_defect_grad(X: np.ndarray) -> tuple[float, np.ndarray]:
    """s(X) and ∂s/∂X (3,3), from ∂c2/∂X = tr(X) I - Xᵀ, ∂tr/∂X = I, ∂det/∂X = det X⁻ᵀ."""
    det = float(np.linalg.det(X))
    cb = float(np.cbrt(det))
    tr = float(np.trace(X))
    c2 = 0.5 * (tr * tr - float(np.sum(X * X.T)))
    Xit = np.linalg.inv(X).T
    eye = _EYE
    s = c2 / cb ** 2 - tr / cb
    grad = (tr * eye - X.T) / cb ** 2 - (2.0 / 3.0) * (c2 / cb ** 2) * Xit \
        - eye / cb + (1.0 / 3.0) * (tr / cb) * Xit
    return s, grad


def similarity_defect_hessian(X: np.ndarray) -> np.ndarray:
    """∂²s/∂X∂X (9,9), row-major X, for s = c2 φ² - tr φ with φ = det(X)^(-⅓)."""
    det = float(np.linalg.det(X))
    phi = 1.0 / float(np.cbrt(det))
    tr = float(np.trace(X))
    c2 = 0.5 * (tr * tr - float(np.sum(X * X.T)))
    Xi = np.linalg.inv(X)
    Xit = Xi.T
    dc2 = (tr * _EYE - X.T).ravel()
    dtr = _EYE.ravel()
    dphi = (-phi / 3.0) * Xit.ravel()
    d2c2 = _D2C2
    # ∂²φ/∂X_ij∂X_kl = φ/9 Xit_ij Xit_kl + φ/3 Xi_jk Xi_li
    d2phi = (phi / 9.0) * np.outer(Xit.ravel(), Xit.ravel()) \
        + (phi / 3.0) * np.einsum("jk,li->ijkl", Xi, Xi).reshape(9, 9)
    H = (d2c2 * phi ** 2 + 2 * phi * (np.outer(dc2, dphi) + np.outer(dphi, dc2))
         + 2 * c2 * (np.outer(dphi, dphi) + phi * d2phi)
         - (np.outer(dtr, dphi) + np.outer(dphi, dtr)) - tr * d2phi)
    return H


@dataclass(frozen=True)
class MLFit:
    rbar: np.ndarray        # (3,3), det 1
    rms_px: float           # RMS reprojection error per corner (both images), px
    iterations: int
    converged: bool
    params: np.ndarray      # the solution in the canonical gauge (a warm start for the next frame)
    fit: LsqResult
    scale_ratio: float      # min/max ‖H*_b‖ (rigid: below ML_RIGID_SCALE_MIN the fit is degenerate)

    @property
    def usable(self) -> bool:
        """Converged, finite, and (rigid) away from the degenerate boundary."""
        return (self.converged and bool(np.all(np.isfinite(self.rbar)))
                and self.scale_ratio >= ML_RIGID_SCALE_MIN)


class _Problem:
    """Residuals and analytic Jacobian of the ML model; parameter layout
    [X (9), H*_1..H*_nb (9 each), a (3) | h_13..h_nb3 (3 each)]."""

    def __init__(self, specs, cur_boards, des_boards, T_cur, T_des, similar_weight, rigid):
        self.nb, self.rigid, self.w = len(specs), rigid, similar_weight
        self.sc, self.sd = T_cur[0, 0], T_des[0, 0]
        BC, PC, IC, BD, PD, ID = [], [], [], [], [], []
        for b, (spec, c, d) in enumerate(zip(specs, cur_boards, des_boards)):
            BC.append(homogeneous(spec.corner_xy(c.ids)))
            PC.append((homogeneous(np.asarray(c.xy, float)) @ T_cur.T)[:, :2])
            IC.append(np.full(len(c), b))
            BD.append(homogeneous(spec.corner_xy(d.ids)))
            PD.append((homogeneous(np.asarray(d.xy, float)) @ T_des.T)[:, :2])
            ID.append(np.full(len(d), b))
        self.BC, self.PC, self.IC = np.vstack(BC), np.vstack(PC), np.concatenate(IC)
        self.BD, self.PD, self.ID = np.vstack(BD), np.vstack(PD), np.concatenate(ID)
        self.o_h = 9                                 # first H*_b entry
        self.o_t = 9 + 9 * self.nb                   # a, or the first h_b3
        self.n_par = self.o_t + (3 if rigid else 3 * self.nb)
        nc, nd = len(self.BC), len(self.BD)
        self.n_res = 2 * nc + 2 * nd + (1 if similar_weight > 0 else 0)
        # column indices of each corner's H*_b block / h_b3 block (fancy-index scatter)
        self.cols_hd = self.o_h + 9 * self.ID[:, None] + np.arange(9)
        self.cols_hc = self.o_h + 9 * self.IC[:, None] + np.arange(9)
        self.cols_t = (self.o_t + np.arange(3))[None, :].repeat(nc, 0) if rigid else \
            self.o_t + 3 * self.IC[:, None] + np.arange(3)
        # constant parts of ∂q/∂θ: the translation block of the current corners, and all of
        # the desired corners' (q* = H*_b b is linear: row i holds b on H*_b[i, :])
        self._bc = self.BC if rigid else np.column_stack([self.BC[:, :2], np.zeros(nc)])
        self._n3 = np.arange(nc)[:, None, None]
        self._i3 = np.arange(3)[None, :, None]
        self._Jq_const = np.zeros((nc, 3, self.n_par))
        self._Jq_const[np.arange(nc)[:, None], np.arange(3)[None, :], self.cols_t] = self.BC[:, 2:3]
        vals = np.zeros((nd, 3, 9))
        for i in range(3):
            vals[:, i, 3 * i:3 * i + 3] = self.BD
        self._Jd = np.zeros((nd, 3, self.n_par))
        self._Jd[np.arange(nd)[:, None, None], np.arange(3)[None, :, None], self.cols_hd[:, None, :]] = vals
        self._onehot = (self.IC[:, None] == np.arange(self.nb)).astype(float)
        self._x_rows = [3 * np.arange(3) + m for m in range(3)]

    def unpack(self, x):
        X = x[:9].reshape(3, 3)
        Hd = x[self.o_h:self.o_t].reshape(self.nb, 3, 3)
        t = x[self.o_t:].reshape(-1, 3)              # (1,3) a, or (nb,3) h_b3
        return X, Hd, t

    @staticmethod
    def _project(q, obs, scale):
        """Residuals (uv - obs)/scale, their derivative D = ∂r/∂q (n,2,3), and
        W = Σ_k r_k ∂²r_k/∂q² (n,3,3) for the Newton term."""
        w = 1.0 / q[:, 2]
        uv = q[:, :2] * w[:, None]
        r = (uv - obs) / scale
        D = np.zeros((len(q), 2, 3))
        D[:, 0, 0] = D[:, 1, 1] = w / scale
        D[:, :, 2] = -uv * (w / scale)[:, None]
        # u = q_k/q_3: ∂²u/∂q_k∂q_3 = -w², ∂²u/∂q_3² = 2 u w²
        w2 = (w * w / scale)[:, None]
        W = np.zeros((len(q), 3, 3))
        W[:, :2, 2] = W[:, 2, :2] = -r * w2
        W[:, 2, 2] = 2.0 * np.sum(r * uv, axis=1) * w2[:, 0]
        return r, D, W

    def __call__(self, x, jac):
        X, Hd, t = self.unpack(x)
        HdD = Hd[self.ID]                                      # (nd,3,3)
        qd = np.einsum("nij,nj->ni", HdD, self.BD)
        HdC = Hd[self.IC]
        if self.rigid:
            Bd = np.einsum("nij,nj->ni", HdC, self.BC)         # H*_b b
            qc = Bd @ X.T + t[0] * self.BC[:, 2:3]
        else:
            Bd = np.einsum("nij,nj->ni", HdC[:, :, :2], self.BC[:, :2])
            qc = Bd @ X.T + t[self.IC] * self.BC[:, 2:3]
        rc, Dc, Wc = self._project(qc, self.PC, self.sc)
        rd, Dd, Wd = self._project(qd, self.PD, self.sd)
        parts = [rc.ravel(), rd.ravel()]
        if self.w > 0:
            s, grad = similarity_defect_grad(X)
            parts.append(np.array([self.w * s]))
        r = np.concatenate(parts)
        if not jac:
            return r, None
        nc, P = len(qc), self.n_par
        # ∂q/∂θ of the current corners (nc,3,P): X block (H*_b b)_m on row i, H*_b block
        # X[i,m] b_l, translation block constant
        Jq = self._Jq_const.copy()
        for i in range(3):
            Jq[:, i, 3 * i:3 * i + 3] = Bd
        Jq[self._n3, self._i3, self.cols_hc[:, None, :]] = \
            (X[None, :, :, None] * self._bc[:, None, None, :]).reshape(nc, 3, 9)
        J = np.empty((self.n_res, P))
        J[:2 * nc] = (Dc @ Jq).reshape(2 * nc, P)
        J[2 * nc:2 * nc + 2 * len(qd)] = (Dd @ self._Jd).reshape(-1, P)
        if self.w > 0:
            J[-1] = 0.0
            J[-1, :9] = self.w * grad.ravel()
        self._last = (x, X, Jq, Dc, Wc, Wd, rc, r[-1] if self.w > 0 else 0.0)
        return r, J

    def second_order(self, x, r):
        """Σ r_i ∇²r_i (P,P) at the x of the last Jacobian evaluation: the projections'
        curvature through ∂q/∂θ, the bilinear X·H*_b coupling, and the similarity term's."""
        x_last, X, Jq, Dc, Wc, Wd, rc, r_sim = self._last
        assert x_last is x or np.array_equal(x_last, x)
        nc, P = len(self.BC), self.n_par
        bc = self._bc
        S = Jq.reshape(-1, P).T @ (Wc @ Jq).reshape(-1, P) \
            + self._Jd.reshape(-1, P).T @ (Wd @ self._Jd).reshape(-1, P)
        # bilinear q = X (H*_b b): ∂²q_i/∂X[i,m]∂H*_b[m,l] = b_l, weighted by g = Σ_k r_k ∂r_k/∂q
        g = np.einsum("nk,nki->ni", rc.reshape(nc, 2), Dc)
        M = np.einsum("nb,ni,nl->bil", self._onehot, g, bc)
        for b in range(self.nb):
            o = self.o_h + 9 * b
            for m in range(3):
                S[self._x_rows[m], o + 3 * m:o + 3 * m + 3] += M[b]
                S[o + 3 * m:o + 3 * m + 3, self._x_rows[m]] += M[b].T
        if self.w > 0:
            S[:9, :9] += r_sim * self.w * similarity_defect_hessian(X)
        return S

    def gauge(self, x):
        X, Hd, t = self.unpack(x)
        G = []
        g = np.zeros(self.n_par)
        g[:9] = X.ravel()
        g[self.o_t:] = t.ravel()
        G.append(g)
        if self.rigid:
            g = np.zeros(self.n_par)
            g[self.o_h:self.o_t] = Hd.ravel()
            g[self.o_t:] = t.ravel()
            G.append(g)
        else:
            for b in range(self.nb):
                g = np.zeros(self.n_par)
                g[self.o_h + 9 * b:self.o_h + 9 * b + 9] = Hd[b].ravel()
                g[self.o_t + 3 * b:self.o_t + 3 * b + 3] = t[b]
                G.append(g)
        return np.array(G)

    def canonical(self, x):
        x = x.copy()
        X, Hd, t = self.unpack(x)          # views into x
        c = np.cbrt(np.linalg.det(X))
        if not np.isfinite(c) or c == 0:
            return x
        X /= c
        t /= c
        if self.rigid:
            m = np.sqrt(np.mean(np.sum(Hd * Hd, axis=(1, 2))))
            Hd /= m
            t /= m
        else:
            m = np.sqrt(np.sum(Hd * Hd, axis=(1, 2)))
            Hd /= m[:, None, None]
            t /= m[:, None]
        return x


def initial_params(problem: _Problem, Hs_cur, Hs_des, rbar0, T_cur, T_des) -> np.ndarray:
    """Start from the linear estimate: X = T R̄0 T⁻¹, H*_b scaled to best match H_b through X
    (this absorbs the board scales μ_b), a the mean of the boards' third-column offsets."""
    X0 = T_cur @ rbar0 @ np.linalg.inv(T_des)
    Hds, ts = [], []
    for Hc_px, Hd_px in zip(Hs_cur, Hs_des):
        Hd = T_des @ Hd_px
        Hc = T_cur @ Hc_px
        pred = X0 @ Hd[:, :2]
        Hd = float(np.sum(pred * Hc[:, :2]) / np.sum(pred * pred)) * Hd
        Hds.append(Hd.ravel())
        ts.append(Hc[:, 2] - X0 @ Hd[:, 2] if problem.rigid else Hc[:, 2])
    t = np.mean(ts, axis=0) if problem.rigid else np.concatenate(ts)
    return np.concatenate([X0.ravel()] + Hds + [t])


# The rigid model's boards' relative scale (‖H*_b‖) is seen only through the translation a:
# as the camera reaches the goal (a -> 0) the fit can shrink one board's H*_b with a and so
# give that board a free third column of its own, a boundary of the model that lowers the cost
# for ever without converging. The fit is abandoned once the smallest/largest ‖H*_b‖ falls
# below ML_RIGID_SCALE_ABORT and refused below ML_RIGID_SCALE_MIN. On the shipped fixtures the
# fits that converge end above 0.4, the degenerate ones run to 0.01–0.2 (bench/amplification.py
# prints the smallest accepted ratio, so the margin is checked on every run of it).
ML_RIGID_SCALE_MIN = 0.3
ML_RIGID_SCALE_ABORT = 0.2
ML_MAX_ITERATIONS = 100


def board_scale_ratio(prob: "_Problem", x: np.ndarray) -> float:
    """min/max of ‖H*_b‖ over the boards (1 for one board)."""
    n = np.linalg.norm(prob.unpack(x)[1], axis=(1, 2))
    return float(n.min() / n.max())


def ml_rbar(specs, cur_boards, des_boards, Hs_cur, Hs_des, rbar0, T_cur, T_des,
            similar_weight: float, rigid: bool, start: np.ndarray | None = None,
            max_iterations: int = ML_MAX_ITERATIONS) -> MLFit:
    """The ML fit (module docstring), from the linear estimate ``rbar0`` or, when given, from
    ``start`` (the ``params`` of a previous fit on the same boards and T: a warm start).
    A rigid fit that runs off to the degenerate boundary (see ML_RIGID_SCALE_ABORT) returns
    with ``converged`` False."""
    prob = _Problem(specs, cur_boards, des_boards, T_cur, T_des, similar_weight, rigid)
    x0 = start if start is not None and len(start) == prob.n_par else \
        initial_params(prob, Hs_cur, Hs_des, rbar0, T_cur, T_des)
    abort = (lambda x: board_scale_ratio(prob, x) < ML_RIGID_SCALE_ABORT) if rigid and prob.nb > 1 else None
    res = levenberg_marquardt(prob, x0, prob.gauge, prob.canonical, prob.second_order, abort,
                              max_iterations=max_iterations)
    X = res.x[:9].reshape(3, 3)
    R = np.linalg.solve(T_cur, X @ T_des)
    R = R / np.cbrt(np.linalg.det(R))
    n_corners = (prob.n_res - (1 if similar_weight > 0 else 0)) // 2
    rms = float(np.sqrt(res.cost / max(n_corners, 1)))
    ratio = board_scale_ratio(prob, res.x)
    return MLFit(R, rms, res.iterations, res.converged, res.x, res, ratio)
