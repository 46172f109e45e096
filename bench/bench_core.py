"""Per-frame cost of the reconstruction and of Controller.step, in µs (medians over many reps).

Each stage is timed side by side with a textbook numpy reference (np.linalg.svd DLT, SVD null
vector, np.linalg.solve, np.median) in interleaved rounds, so the ratio stays meaningful on a
loaded machine; the reference results are checked equal to the library's first.

Run: python bench/bench_core.py  -> prints the table and writes bench/results/core.md.
Aim (issue #2): under 100 µs per frame in total.
"""

from __future__ import annotations

import itertools
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from uvs_cli.control.controller import Controller, ControllerConfig, Measurement
from uvs_cli.control.gains import Bounds, damping_gains_from_bounds, preconditioned_bounds, preconditioner
from uvs_cli.geometry.depth import depth_ratios, pixel_homography
from uvs_cli.geometry.quaternion import measurable_quaternion
from uvs_cli.geometry.rbar import rbar_from_vanishing_points
from uvs_cli.geometry.se3 import exp_so3

REPS, ROUNDS = 200, 40
AIM_US = 100.0  # issue #2: reconstruction + Controller.step per frame (exit status 1 when missed)


# ---- textbook references -------------------------------------------------------------------
def _ref_cond(x):
    fin = np.abs(x[:, 2]) > 1e-9 * np.linalg.norm(x, axis=1)
    xy = x[fin, :2] / x[fin, 2:3]
    c = np.median(xy, axis=0)
    s = np.sqrt(2) / np.median(np.linalg.norm(xy - c, axis=1))
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])


def _ref_dlt(src, dst):
    Ts, Td = _ref_cond(src), _ref_cond(dst)
    s = src @ Ts.T
    d = dst @ Td.T
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rows = []
    for si, di in zip(s, d):
        cx = np.array([[0, -di[2], di[1]], [di[2], 0, -di[0]], [-di[1], di[0], 0]])
        rows.append(np.kron(cx, si[None, :]))
    H = np.linalg.svd(np.vstack(rows))[2][-1].reshape(3, 3)
    H = np.linalg.inv(Td) @ H @ Ts
    return H / np.linalg.norm(H)


def _ref_rbar(vc, vd):
    H = _ref_dlt(vd, vc)
    H = H / H[2, 2]
    return H / np.cbrt(np.linalg.det(H))


def _ref_quat(rbar):
    tr = np.clip(np.trace(rbar), -1, 3)
    u = np.linalg.svd(rbar - np.eye(3))[2][2]
    x = np.eye(3)[np.argmin(np.abs(u))]
    if np.linalg.det(np.array([u, x, (rbar - np.linalg.inv(rbar)) @ x])) > 0:
        u = -u
    return 0.5 * np.sqrt(1 + tr), 0.5 * np.sqrt(3 - tr) * u


def _ref_depth(G, rbar, p_des):
    lam = np.median(np.linalg.eigvals(np.linalg.solve(rbar, G)).real)
    return lam / (np.column_stack([p_des, np.ones(len(p_des))]) @ G[2])


def _ref_hom(p_des, p_cur):
    h = lambda p: np.column_stack([p, np.ones(len(p))])
    return _ref_dlt(h(p_des), h(p_cur))


# ---- timing --------------------------------------------------------------------------------
def _time_pair(fn, ref) -> tuple[float, float, float]:
    """Medians (µs per call) over ROUNDS interleaved rounds of REPS calls each, and fn's best
    round (the uncontended cost on a shared machine)."""
    fn(), ref()
    a, b = [], []
    for _ in range(ROUNDS):
        for f, acc in ((fn, a), (ref, b)):
            t0 = time.perf_counter()
            for _ in range(REPS):
                f()
            acc.append((time.perf_counter() - t0) / REPS * 1e6)
    return float(np.median(a)), float(np.median(b)), float(np.min(a))


def _scene(rng, n_plane: int):
    A = np.array([[800.0, 4.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])
    R = exp_so3(np.array([0.2, -0.3, 0.1]))
    x_f = np.array([0.05, -0.02, 0.1])
    g = np.linspace(-0.1, 0.1, int(np.ceil(np.sqrt(n_plane))))
    X = np.array([[x, y, 0.8] for x in g for y in g])[:n_plane]
    proj = lambda X: (X @ A.T)[:, :2] / (X @ A.T)[:, 2:3]
    dirs = rng.normal(size=(4, 3))
    return dict(vp_cur=dirs @ (A @ R).T, vp_des=dirs @ A.T, p_des=proj(X), p_cur=proj(X @ R.T + x_f))


def _same_h(H1, H2):
    H1, H2 = H1 / np.linalg.norm(H1), H2 / np.linalg.norm(H2)
    assert min(np.abs(H1 - H2).max(), np.abs(H1 + H2).max()) < 1e-9


def main() -> tuple[str, bool]:
    rng = np.random.default_rng(0)
    s4, s25 = _scene(rng, 4), _scene(rng, 25)
    rbar = rbar_from_vanishing_points(s4["vp_cur"], s4["vp_des"])
    G = pixel_homography(s4["p_des"], s4["p_cur"])
    pd4 = s4["p_des"][:4]
    # the references compute the same numbers
    np.testing.assert_allclose(_ref_rbar(s4["vp_cur"], s4["vp_des"]), rbar, atol=1e-9)
    np.testing.assert_allclose(_ref_quat(rbar)[1], measurable_quaternion(rbar)[1], atol=1e-12)
    _same_h(_ref_hom(s4["p_des"], s4["p_cur"]), G)
    _same_h(_ref_hom(s25["p_des"], s25["p_cur"]), pixel_homography(s25["p_des"], s25["p_cur"]))
    np.testing.assert_allclose(_ref_depth(G, rbar, pd4), depth_ratios(G, rbar, pd4), rtol=1e-10)

    stages = {
        "rbar_from_vanishing_points (4 vanishing points)": _time_pair(
            lambda: rbar_from_vanishing_points(s4["vp_cur"], s4["vp_des"]),
            lambda: _ref_rbar(s4["vp_cur"], s4["vp_des"])),
        "measurable_quaternion": _time_pair(lambda: measurable_quaternion(rbar), lambda: _ref_quat(rbar)),
        "pixel_homography (4 points)": _time_pair(lambda: pixel_homography(s4["p_des"], s4["p_cur"]),
                                                  lambda: _ref_hom(s4["p_des"], s4["p_cur"])),
        "pixel_homography (25 plane points)": _time_pair(lambda: pixel_homography(s25["p_des"], s25["p_cur"]),
                                                         lambda: _ref_hom(s25["p_des"], s25["p_cur"])),
        "depth_ratios": _time_pair(lambda: depth_ratios(G, rbar, pd4), lambda: _ref_depth(G, rbar, pd4)),
    }
    meas = Measurement(rbar=rbar, alpha=depth_ratios(G, rbar, pd4), points=s4["p_cur"][:4], points_des=pd4)
    bounds = Bounds((600.0, 1000.0), (600.0, 1000.0), 10.0, 400.0, 300.0)
    cfg = ControllerConfig(gains=damping_gains_from_bounds(bounds, 1.0, 1.0, 1.0),
                           kv=np.array([0.002, 0.002, 1.0]), gamma=(1e-13, 1e-13, 1e-7))
    T = preconditioner(1 / 800, 320, 240)
    cfg_T = ControllerConfig(gains=damping_gains_from_bounds(preconditioned_bounds(bounds, T), 1.0, 1.0, 1.0),
                             kv=np.array([1.0, 1.0, 1.0]), gamma=(0.01, 0.01, 0.01), T=T)
    ctl, ctl_T = Controller(cfg), Controller(cfg_T)
    clock = (k / 30.0 for k in itertools.count())
    step = _time_pair(lambda: ctl.step(meas, next(clock)), lambda: ctl_T.step(meas, next(clock)))

    recon = lambda hom: tuple(sum(v[i] for k, v in stages.items() if "pixel_homography" not in k or hom in k)
                              for i in (0, 1, 2))
    r4, r25 = recon("(4 points)"), recon("(25 plane")
    row = lambda k, a, b, m: (k, f"{a:.1f}", f"{m:.1f}", f"{b:.1f}", f"{b / a:.1f}×")
    rows = [row(k, *v) for k, v in stages.items()]
    rows += [
        row("**reconstruction** (4 points)", *r4),
        row("**reconstruction** (25 plane points)", *r25),
        ("Controller.step (raw pixels)", f"{step[0]:.1f}", "", "", ""),
        ("Controller.step (with preconditioning T)", f"{step[1]:.1f}", "", "", ""),
        ("**per frame total** (4 points, raw pixels)", f"{r4[0] + step[0]:.1f}", "", "", ""),
        ("**per frame total** (25 plane points, T)", f"{r25[0] + step[1]:.1f}", "", "", ""),
    ]
    lines = [
        "# Core per-frame cost (bench/bench_core.py)",
        "",
        f"numpy {np.__version__}, Python {platform.python_version()}, {platform.machine()}; "
        f"medians over {ROUNDS} interleaved rounds of {REPS} calls. Aim: < {AIM_US:.0f} µs per frame in total "
        f"(4 points): {r4[0] + step[0]:.1f} µs — {'met' if r4[0] + step[0] < AIM_US else 'MISSED'}.",
        f"Load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs "
        "(absolute figures scale with the load; the ratio column does not).",
        "Reference = textbook numpy (np.linalg.svd DLT, SVD null vector, solve, np.median), same results.",
        "Controller.step includes its own measurable_quaternion.",
        "",
        "| stage | uvs median µs | uvs best-round µs | reference median µs | speed-up |",
        "|---|---:|---:|---:|---:|",
        *["| " + " | ".join(r) + " |" for r in rows],
        "",
    ]
    text = "\n".join(lines)
    out = Path(__file__).parent / "results" / "core.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)
    return text, r4[0] + step[0] < AIM_US


if __name__ == "__main__":
    sys.exit(0 if main()[1] else 1)
