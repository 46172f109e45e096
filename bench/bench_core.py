"""Per-frame cost of the reconstruction and of Controller.step, in µs (medians over many reps).

Run: python bench/bench_core.py  -> prints the table and writes bench/results/core.md.
Aim (issue #2): under 100 µs per frame in total.
"""

from __future__ import annotations

import os
import platform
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


def _median_us(fn) -> tuple[float, float]:
    """(median, min) over ROUNDS of the mean time of REPS calls (µs); min shows the uncontended
    cost on a shared machine, median the typical one."""
    fn()
    per = []
    for _ in range(ROUNDS):
        t0 = time.perf_counter()
        for _ in range(REPS):
            fn()
        per.append((time.perf_counter() - t0) / REPS * 1e6)
    return float(np.median(per)), float(np.min(per))


def _scene(rng, n_plane: int):
    A = np.array([[800.0, 4.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])
    R = exp_so3(np.array([0.2, -0.3, 0.1]))
    x_f = np.array([0.05, -0.02, 0.1])
    g = np.linspace(-0.1, 0.1, int(np.ceil(np.sqrt(n_plane))))
    X = np.array([[x, y, 0.8] for x in g for y in g])[:n_plane]
    proj = lambda X: (X @ A.T)[:, :2] / (X @ A.T)[:, 2:3]
    dirs = rng.normal(size=(4, 3))
    return dict(vp_cur=dirs @ (A @ R).T, vp_des=dirs @ A.T, p_des=proj(X), p_cur=proj(X @ R.T + x_f))


def main() -> str:
    rng = np.random.default_rng(0)
    rows = []
    s4, s25 = _scene(rng, 4), _scene(rng, 25)
    rbar = rbar_from_vanishing_points(s4["vp_cur"], s4["vp_des"])
    G = pixel_homography(s4["p_des"], s4["p_cur"])
    t_rbar = _median_us(lambda: rbar_from_vanishing_points(s4["vp_cur"], s4["vp_des"]))
    t_q = _median_us(lambda: measurable_quaternion(rbar))
    t_g4 = _median_us(lambda: pixel_homography(s4["p_des"], s4["p_cur"]))
    t_g25 = _median_us(lambda: pixel_homography(s25["p_des"], s25["p_cur"]))
    t_a = _median_us(lambda: depth_ratios(G, rbar, s4["p_des"][:4]))
    meas = Measurement(rbar=rbar, alpha=depth_ratios(G, rbar, s4["p_des"]), points=s4["p_cur"][:4],
                       points_des=s4["p_des"][:4])
    bounds = Bounds((600.0, 1000.0), (600.0, 1000.0), 10.0, 400.0, 300.0)
    cfg = ControllerConfig(gains=damping_gains_from_bounds(bounds, 1.0, 1.0, 1.0),
                           kv=np.array([0.002, 0.002, 1.0]), gamma=(1e-13, 1e-13, 1e-7))
    T = preconditioner(1 / 800, 320, 240)
    cfg_T = ControllerConfig(gains=damping_gains_from_bounds(preconditioned_bounds(bounds, T), 1.0, 1.0, 1.0),
                             kv=np.array([1.0, 1.0, 1.0]), gamma=(0.01, 0.01, 0.01), T=T)
    ctl, ctl_T = Controller(cfg), Controller(cfg_T)
    import itertools
    clock = (k / 30.0 for k in itertools.count())
    t_step = _median_us(lambda: ctl.step(meas, next(clock)))
    t_step_T = _median_us(lambda: ctl_T.step(meas, next(clock)))
    add = lambda *ts: tuple(map(sum, zip(*ts)))
    recon4 = add(t_rbar, t_q, t_g4, t_a)
    recon25 = add(t_rbar, t_q, t_g25, t_a)
    rows = [
        ("rbar_from_vanishing_points (4 vanishing points)", t_rbar),
        ("measurable_quaternion", t_q),
        ("pixel_homography (4 points)", t_g4),
        ("pixel_homography (25 plane points)", t_g25),
        ("depth_ratios", t_a),
        ("**reconstruction total** (4 points)", recon4),
        ("**reconstruction total** (25 plane points)", recon25),
        ("Controller.step (raw pixels)", t_step),
        ("Controller.step (preconditioned, T)", t_step_T),
        ("**per frame total** (reconstruction 4 pts + step)", add(recon4, t_step)),
        ("**per frame total** (reconstruction 25 pts + step with T)", add(recon25, t_step_T)),
    ]
    lines = [
        "# Core per-frame cost (bench/bench_core.py)",
        "",
        f"numpy {np.__version__}, Python {platform.python_version()}, {platform.machine()}; "
        f"median over {ROUNDS} rounds of {REPS} calls each. Aim: < 100 µs per frame in total.",
        "Note: Controller.step includes its own measurable_quaternion call.",
        "",
        f"Load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs.",
        "",
        "| stage | median µs | min µs |",
        "|---|---:|---:|",
        *[f"| {name} | {med:.1f} | {mn:.1f} |" for name, (med, mn) in rows],
        "",
    ]
    text = "\n".join(lines)
    out = Path(__file__).parent / "results" / "core.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)
    return text


if __name__ == "__main__":
    main()
