"""The per-frame controller: (30), (40), (41) with state φ̂ kept between frames."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry.arrays import FloatArray
from ..status import Status
from ..geometry.quaternion import measurable_quaternion
from .gains import RotationGains
from .regressors import N1, N2, N3
from .translation import Phi, linear_velocity, update_phi

__all__ = ["Measurement", "ControllerConfig", "ControlOutput", "Controller"]


@dataclass(frozen=True)
class Measurement:
    """What vision hands the controller for one frame (pixel coordinates)."""

    rbar: FloatArray        # (3,3) R̄ = A R A⁻¹ estimate
    alpha: FloatArray       # (4,) depth ratios z*/z_i of O_1..O_4
    points: FloatArray      # (4,2) current pixels of O_1..O_4
    points_des: FloatArray  # (4,2) desired pixels of O_1..O_4


Gamma = FloatArray | float   # a diagonal of Γ_i, or one value for all of it


@dataclass(frozen=True)
class ControllerConfig:
    gains: RotationGains
    kv: FloatArray                                          # (3,) of (40)
    gamma: tuple[Gamma, Gamma, Gamma]                       # diagonals of Γ1 (15,), Γ2 (13,), Γ3 (5,)
    feature_index: int = 1                                  # 1-based index of the point used in e
    max_gap: float = 0.5                                    # s; longer gaps skip the update (41)
    T: FloatArray | None = None                             # optional preconditioning (SPEC §3)


@dataclass(frozen=True)
class ControlOutput:
    """One frame's command and state. e, q̄ and R̄ are in raw pixel coordinates even with T."""

    valid: bool
    status: Status
    omega: FloatArray
    v: FloatArray
    e: FloatArray
    q0: float
    qv: FloatArray
    rbar: FloatArray
    alpha: FloatArray
    points: FloatArray
    phi1: FloatArray
    phi2: FloatArray
    phi3: FloatArray


def _gamma_diag(gamma: Gamma, n: int) -> FloatArray:
    g = np.asarray(gamma, dtype=float)
    return np.full(n, float(g)) if g.ndim == 0 else g.reshape(n)


class Controller:
    """Robust adaptive uncalibrated visual servo controller of the paper, one frame at a time."""

    def __init__(self, config: ControllerConfig, phi0: Phi | None = None) -> None:
        self.config = config
        self._kv = np.asarray(config.kv, dtype=float).reshape(3)
        g1, g2, g3 = (_gamma_diag(g, n) for g, n in zip(config.gamma, (N1, N2, N3)))
        self._gammas: Phi = (g1, g2, g3)
        self._k = config.gains.diag()
        self._i = config.feature_index - 1
        if not 0 <= self._i < 4:
            raise ValueError(f"feature_index must be 1..4, got {config.feature_index}")
        self._T: FloatArray | None = None
        if config.T is not None:
            self._T = np.asarray(config.T, dtype=float).reshape(3, 3)
        if phi0 is None:
            phi0 = (np.zeros(N1), np.zeros(N2), np.zeros(N3))
        p1, p2, p3 = (np.array(p, dtype=float).reshape(n) for p, n in zip(phi0, (N1, N2, N3)))
        self.phi_hat: Phi = (p1, p2, p3)
        for a in self.phi_hat:
            a.flags.writeable = False
        self.t_prev: float | None = None

    def _invalid(self, status: Status) -> ControlOutput:
        z3 = np.zeros(3)
        return ControlOutput(False, status, z3, z3.copy(), z3.copy(), 0.0, z3.copy(), np.zeros((3, 3)),
                             np.zeros(4), np.zeros((4, 2)), *(p.copy() for p in self.phi_hat))

    def step(self, meas: Measurement | None, t: float, status: Status = Status.OK,
             late: bool = False) -> ControlOutput:
        """Commands (30) then (40) for this frame, then the update (41) with Δt from the previous frame.

        meas None -> valid False, zero command, φ̂ unchanged, ``status`` passed through.
        A gap Δt > max_gap (or a negative Δt) keeps the command but skips the update: status GAP.
        ``late``: the caller knows from exact stamps that the frame is out of time order, where
        ``t`` in float seconds cannot tell (ns apart since 1970): a negative Δt all the same.
        """
        # Δt_k = t_k - t_{k-1} counts from the previous frame, valid or not (SPEC §3): a frame
        # without a measurement updates nothing, and is no gap in the log either. A frame stamped
        # before the previous one (late, out of time order) does not move that reference back:
        # the next frame's Δt counts from the latest time seen, not over the late frame's lag
        dt = 0.0 if self.t_prev is None else t - self.t_prev
        if late and self.t_prev is not None:
            dt = min(dt, -1e-9)
        if self.t_prev is not None and t < self.t_prev:
            t = self.t_prev
        if meas is None:
            self.t_prev = t
            return self._invalid(status)
        alpha = np.asarray(meas.alpha, dtype=float)
        i = self._i
        a_i = float(alpha[i])
        if not (math.isfinite(a_i) and a_i > 0):
            self.t_prev = t
            return self._invalid(Status.BAD_DEPTH)
        rbar = np.asarray(meas.rbar, dtype=float)
        if not math.isfinite(sum(rbar.ravel().tolist())):
            self.t_prev = t
            return self._invalid(Status.BAD_RBAR)
        p, p_des = np.asarray(meas.points, dtype=float), np.asarray(meas.points_des, dtype=float)
        q0, qv = measurable_quaternion(rbar)
        (u, v), (u_d, v_d) = p[i].tolist(), p_des[i].tolist()
        e = np.array([u - u_d, v - v_d, -math.log(a_i)])  # (26)-(27)
        if self._T is None:
            qv_c, uc, vc, e_c = qv, u, v, e
        else:
            # T R̄ T⁻¹ = (TA) R (TA)⁻¹: its null vector is T ū with the same sign rule, same |q̄_v|
            T = self._T
            Tq = T @ qv
            nq = float(np.sqrt(Tq @ Tq))
            qv_c = Tq * (float(np.sqrt(qv @ qv)) / nq) if nq > 0 else qv
            (t11, t12, t13), (_, t22, t23) = T[0].tolist(), T[1].tolist()
            uc, vc = t11 * u + t12 * v + t13, t22 * v + t23
            e_c = np.array([t11 * (u - u_d) + t12 * (v - v_d), t22 * (v - v_d), e[2]])
        omega = -self._k * qv_c  # (30), as rotation.angular_velocity (inlined: per-frame hot path)
        vel, Ys = linear_velocity(e_c, a_i, uc, vc, omega, self.phi_hat, self._kv)
        out_status = status
        if dt > self.config.max_gap or dt < 0:
            out_status = Status.GAP
        else:
            self.phi_hat = update_phi(self.phi_hat, Ys, e_c, self._gammas, dt)
            for a in self.phi_hat:  # shared with the outputs, so never mutable in place
                a.flags.writeable = False
        self.t_prev = t
        ph = self.phi_hat
        return ControlOutput(True, out_status, omega, vel, e, q0, qv, rbar.copy(), alpha.copy(), p.copy(),
                             ph[0], ph[1], ph[2])
