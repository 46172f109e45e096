"""Controller.step: command order, (42) with φ̂ = φ, discrete (41), gaps, invalid frames, preconditioning."""

import numpy as np
import pytest

from uvs_cli.control.controller import Controller, ControllerConfig, Measurement
from uvs_cli.control.gains import RotationGains, preconditioner
from uvs_cli.control.regressors import true_phi, y1, y2, y3
from uvs_cli.control.translation import linear_velocity
from uvs_cli.geometry.se3 import exp_so3

GAINS = RotationGains(k11=1.0, k22=1.0, k33=1.0, k21=0.5, k31=2.0, k32=3.0)
A = np.array([[800.0, 4.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])


def _meas(rng, angle=0.3):
    R = exp_so3(rng.normal(size=3) * angle)
    rbar = A @ R @ np.linalg.inv(A)
    pts = rng.uniform(100, 500, (4, 2))
    return Measurement(rbar=rbar, alpha=rng.uniform(0.6, 1.4, 4), points=pts,
                       points_des=pts + rng.normal(0, 20, (4, 2)))


def _config(**kw):
    base = dict(gains=GAINS, kv=np.array([0.002, 0.003, 1.0]),
                gamma=(np.linspace(1, 2, 15) * 1e-9, np.linspace(1, 3, 13) * 1e-9, np.float64(1e-6)))
    base.update(kw)
    return ControllerConfig(**base)


@pytest.mark.parametrize("seed", range(20))
def test_closed_loop_rows_are_42_with_true_phi(seed):
    """With φ̂ = φ, the commands of (40) (v_c3 → v_c2 → v_c1) make (39) into -kv_i e_i exactly."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.3, 2)
    u, v, alpha = rng.uniform(0, 640), rng.uniform(0, 480), rng.uniform(0.5, 2)
    w, e, kv = rng.normal(size=3), rng.normal(size=3) * [50, 50, 0.3], np.array([0.002, 0.003, 1.0])
    vc, (Y1, Y2, Y3) = linear_velocity(e, alpha, u, v, w, true_phi(A, z), kv)
    Ae = np.array([[A[0, 0], A[0, 1], A[0, 2] - u], [0, A[1, 1], A[1, 2] - v], [0, 0, 1.0]])
    m = np.linalg.solve(A, [u, v, 1.0])
    rows = (-alpha * Ae @ vc + z * Ae @ np.cross(m, w)) / [A[0, 0], A[1, 1], 1.0]  # (28) scaled as (39)
    np.testing.assert_allclose(rows, -kv * e, rtol=1e-8, atol=1e-10 * np.abs(rows).max())
    # and the regressors handed back are the ones of the commanded v_c2, v_c3
    np.testing.assert_array_equal(Y1, y1(u, v, w, alpha, vc[1], vc[2]))
    np.testing.assert_array_equal(Y2, y2(u, v, w, alpha, vc[2]))
    np.testing.assert_array_equal(Y3, y3(u, v, w))


def test_update_law_discrete_with_per_parameter_gamma():
    rng = np.random.default_rng(1)
    cfg = _config()
    ctl = Controller(cfg)
    m0, m1 = _meas(rng), _meas(rng)
    out0 = ctl.step(m0, 10.0)
    assert out0.valid and out0.status == "ok"
    assert np.all(out0.phi1 == 0) and np.all(out0.phi2 == 0) and np.all(out0.phi3 == 0)  # Δt = 0
    out1 = ctl.step(m1, 10.25)
    # independent recomputation of (30), (40), (41) for frame 1 (φ̂ = 0 before its update)
    i = 0
    e = np.array([m1.points[i, 0] - m1.points_des[i, 0], m1.points[i, 1] - m1.points_des[i, 1], -np.log(m1.alpha[i])])
    np.testing.assert_allclose(out1.e, e, rtol=1e-15)
    w = -GAINS.diag() * out1.qv
    np.testing.assert_allclose(out1.omega, w, rtol=1e-15)
    u, v, a = m1.points[i, 0], m1.points[i, 1], m1.alpha[i]
    vc3 = cfg.kv[2] * e[2] / a
    vc2 = cfg.kv[1] * e[1] / a
    vc1 = cfg.kv[0] * e[0] / a
    np.testing.assert_allclose(out1.v, [vc1, vc2, vc3], rtol=1e-13)
    dt = 0.25
    np.testing.assert_allclose(out1.phi1, cfg.gamma[0] * y1(u, v, w, a, vc2, vc3) * e[0] * dt, rtol=1e-13)
    np.testing.assert_allclose(out1.phi2, cfg.gamma[1] * y2(u, v, w, a, vc3) * e[1] * dt, rtol=1e-13)
    np.testing.assert_allclose(out1.phi3, 1e-6 * y3(u, v, w) * e[2] * dt, rtol=1e-13)


def test_invalid_frames_gap_and_dt_from_the_previous_frame():
    rng = np.random.default_rng(2)
    ctl = Controller(_config(max_gap=0.5))
    ctl.step(_meas(rng), 0.0)
    ctl.step(_meas(rng), 0.1)
    phi = [p.copy() for p in ctl.phi_hat]
    bad = ctl.step(None, 0.2, status="no_target")
    assert not bad.valid and bad.status == "no_target"
    assert np.all(bad.omega == 0) and np.all(bad.v == 0) and bad.q0 == 0.0
    for p, q in zip(phi, (bad.phi1, bad.phi2, bad.phi3)):
        np.testing.assert_array_equal(p, q)
    # Δt of the next valid frame is measured from t = 0.2 (the previous frame, invalid): SPEC §3
    m = _meas(rng)
    ref = Controller(_config(max_gap=0.5), phi0=phi)
    ref.t_prev = 0.2
    out = ctl.step(m, 0.45)
    np.testing.assert_array_equal(out.phi1, ref.step(m, 0.45).phi1)
    assert out.status == "ok"
    # a gap > max_gap: still a command, no update, status "gap"
    phi = [p.copy() for p in ctl.phi_hat]
    gap = ctl.step(_meas(rng), 1.5)
    assert gap.valid and gap.status == "gap" and np.linalg.norm(gap.omega) > 0
    np.testing.assert_array_equal(gap.phi2, phi[1])
    # and the next frame updates again with Δt from the gap frame
    nxt = ctl.step(_meas(rng), 1.6)
    assert nxt.status == "ok" and not np.array_equal(nxt.phi2, phi[1])


def test_a_gap_free_log_with_a_run_of_invalid_frames_has_no_gap():
    """30 Hz throughout, 25 frames (0.83 s > max_gap) without a measurement: the log has no gap,
    so the next valid frame updates φ̂ with one frame's Δt and is not reported as a gap."""
    rng = np.random.default_rng(4)
    ctl = Controller(_config(max_gap=0.5))
    for k in range(3):
        ctl.step(_meas(rng), k / 30)
    for k in range(3, 28):
        ctl.step(None, k / 30, status="no_target")
    phi = [p.copy() for p in ctl.phi_hat]
    m = _meas(rng)
    out = ctl.step(m, 28 / 30)
    assert out.status == "ok"
    ref = Controller(_config(max_gap=0.5), phi0=phi)
    ref.t_prev = 27 / 30
    np.testing.assert_array_equal(out.phi1, ref.step(m, 28 / 30).phi1)


def test_non_positive_depth_is_invalid():
    rng = np.random.default_rng(3)
    m = _meas(rng)
    m = Measurement(m.rbar, np.array([-0.1, 1, 1, 1.0]), m.points, m.points_des)
    out = Controller(_config()).step(m, 0.0)
    assert not out.valid and np.all(out.v == 0)


def test_feature_index_selects_the_point():
    rng = np.random.default_rng(4)
    m = _meas(rng)
    out = Controller(_config(feature_index=3)).step(m, 0.0)
    np.testing.assert_allclose(out.e[:2], m.points[2] - m.points_des[2])
    assert out.e[2] == pytest.approx(-np.log(m.alpha[2]))
    with pytest.raises(ValueError):
        Controller(_config(feature_index=5))


def test_preconditioning_equals_controller_on_mapped_measurement():
    """With T, step() acts as the plain controller fed T p and T R̄ T⁻¹ (SPEC §3)."""
    rng = np.random.default_rng(5)
    T = preconditioner(1 / 800, 320, 240)
    Ti = np.linalg.inv(T)
    with_T = Controller(_config(T=T, kv=np.array([2.0, 2.0, 1.0]), gamma=(0.1, 0.1, 0.1)))
    plain = Controller(_config(kv=np.array([2.0, 2.0, 1.0]), gamma=(0.1, 0.1, 0.1)))
    mapT = lambda p: p @ T[:2, :2].T + T[:2, 2]
    for k in range(5):
        m = _meas(rng)
        mm = Measurement(T @ m.rbar @ Ti, m.alpha, mapT(m.points), mapT(m.points_des))
        a, b = with_T.step(m, 0.1 * k), plain.step(mm, 0.1 * k)
        np.testing.assert_allclose(a.omega, b.omega, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(a.v, b.v, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(a.phi1, b.phi1, rtol=1e-9, atol=1e-15)
        # the reported state stays in raw pixels
        np.testing.assert_allclose(a.e[:2], m.points[0] - m.points_des[0])
        np.testing.assert_array_equal(a.rbar, m.rbar)
