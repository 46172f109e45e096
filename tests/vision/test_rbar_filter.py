"""The causal R̄ filter: exact on constant-rate motion, noise reduction at rest, past-only, resets."""

import dataclasses

import numpy as np

from uvs_cli.geometry.se3 import exp_so3
from uvs_cli.vision.estimators import VisionResult
from uvs_cli.vision.rbar_filter import RbarFilter, filter_for

A = np.array([[800.0, 4.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])
AI = np.linalg.inv(A)


def _res(R, status="ok"):
    return VisionResult(status, A @ R @ AI, np.ones(4), np.zeros((4, 2)), np.zeros((4, 2)), None, [], {})


def _err_deg(rbar, R):
    M = AI @ rbar @ A
    U, _, Vt = np.linalg.svd(M)
    return np.degrees(np.arccos(np.clip((np.trace(U @ Vt @ R.T) - 1) / 2, -1, 1)))


def test_constant_rate_rotation_is_tracked_without_lag():
    f = RbarFilter(0.5, 0.1)
    w = np.array([0.3, -0.2, 0.1])
    errs = []
    for k in range(40):
        R = exp_so3(w * k / 30)               # constant rate about a fixed axis
        out = f.update(_res(R), k / 30)
        errs.append(_err_deg(out.rbar, R))
        assert abs(np.linalg.det(out.rbar) - 1) < 1e-12
    assert max(errs[-10:]) < 1e-4      # arccos of the trace resolves ~1e-6°


def test_reduces_noise_at_rest_and_uses_past_only():
    rng = np.random.default_rng(0)
    R0 = exp_so3([0.2, 0.1, -0.3])
    noisy = [exp_so3(rng.normal(0, 2e-3, 3)) @ R0 for _ in range(60)]
    f = RbarFilter(0.3, 0.02)
    outs = [f.update(_res(R), k / 30).rbar for k, R in enumerate(noisy)]
    raw = np.median([_err_deg(A @ R @ AI, R0) for R in noisy[20:]])
    filt = np.median([_err_deg(o, R0) for o in outs[20:]])
    assert filt < 0.7 * raw
    # causality: changing a future measurement leaves earlier outputs unchanged
    g = RbarFilter(0.3, 0.02)
    changed = noisy[:30] + [exp_so3([0.5, 0, 0]) @ R0] + noisy[31:]
    outs2 = [g.update(_res(R), k / 30).rbar for k, R in enumerate(changed)]
    np.testing.assert_array_equal(np.array(outs[:30]), np.array(outs2[:30]))
    assert np.abs(outs[31] - outs2[31]).max() > 1e-6


def test_invalid_frames_pass_and_gap_restarts():
    f = RbarFilter(0.3, 0.02, max_gap=0.5)
    R0, R1 = exp_so3([0.1, 0, 0]), exp_so3([0, 0.4, 0])
    for k in range(5):
        f.update(_res(R0), k / 30)
    bad = dataclasses.replace(_res(R0), status="no_target", rbar=None, alpha=None)
    assert f.update(bad, 0.2) is bad
    out = f.update(_res(R1), 2.0)               # 1.8 s later: restart, take the measurement
    np.testing.assert_allclose(out.rbar, A @ R1 @ AI)


def test_filter_for_names():
    assert filter_for("best") is None and filter_for("paper") is None
    assert isinstance(filter_for("refined_filtered"), RbarFilter)
    assert isinstance(filter_for("rigid_filtered"), RbarFilter)
    assert isinstance(filter_for("paper_filtered"), RbarFilter)
