"""How much a replay amplifies a tiny change of the detected corners.

Replays a log twice in this process: once as detected, once with every detected corner of every
frame moved by ``--delta`` px (1e-9 by default) in a fixed pseudo-random direction. Both runs
measure every frame in the main process on float64 corners, so the only difference between
them is the perturbation. For each output field it reports the largest change over the replay,
relative to the field's largest magnitude, and that relative change divided by the relative
size of the perturbation (delta / the image's corner spread): the amplification. A well
conditioned pipeline gives amplification of order 1–1e3; a free gauge or a fit stopped before
convergence gives 1e6 and more. It also lists the discrete decisions (status, ML fallbacks)
that differ between the two runs and the smallest margin of each threshold seen.

Run:  python bench/amplification.py [--log fixtures/logs/approach.mcap]
                                     [--config fixtures/configs/replay_approach.yaml] [--delta 1e-9]
Prints a markdown table (``--out FILE`` also writes it).
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

FIELDS = {  # output field -> how to read it from a /uvs/state or /uvs/cmd message
    "cmd.linear": lambda c, s: [c["twist"]["linear"][k] for k in "xyz"],
    "cmd.angular": lambda c, s: [c["twist"]["angular"][k] for k in "xyz"],
    "state.rbar": lambda c, s: s["rbar"],
    "state.alpha": lambda c, s: s["alpha"],
    "state.e": lambda c, s: s["e"],
    "state.qv": lambda c, s: s["qv"],
    "state.phi1": lambda c, s: s["phi1"],
    "state.phi2": lambda c, s: s["phi2"],
    "state.phi3": lambda c, s: s["phi3"],
    "state.points": lambda c, s: s["points"],
    "state.vanishing_points": lambda c, s: s["vanishing_points"],
}


def _perturbed(corners, delta: float, rng_seed: int, frame: int):
    """The same FrameCorners with float64 xy moved by ``delta`` px (a unit direction per corner)."""
    if corners is None:
        return None
    rng = np.random.default_rng([rng_seed, frame])
    boards = []
    for b in corners.boards:
        xy = np.asarray(b.xy, float)
        d = rng.normal(size=xy.shape)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        boards.append(replace(b, xy=xy + delta * d))
    return replace(corners, boards=tuple(boards))


def run(log: Path, config: Path, delta: float, out: Path, seed: int = 0) -> tuple[dict, list]:
    """Replay ``log`` with corners moved by ``delta``; returns (derived channels, quality per frame)."""
    from uvs_cli.config import load_config
    from uvs_cli.logs.readback import read_derived
    from uvs_cli.replay import step as step_module
    from uvs_cli.replay.run import ReplayOptions, replay

    qualities: dict[int, dict] = {}
    frame_fn, measure_fn = step_module.ServoStep.step, step_module.measure
    count, inside = [0], [None]

    def frame(self, det):
        k = count[0]
        count[0] += 1
        inside[0] = k
        try:
            # without a measurement, the step measures the moved corners itself (whether the
            # workers tracked them already or the step tracks them)
            det = replace(det, corners=_perturbed(det.corners, delta, seed, k), vision=None)
            return frame_fn(self, det)
        finally:
            inside[0] = None

    def measure(target, cur, des, estimator="best"):
        vr = measure_fn(target, cur, des, estimator=estimator)
        if inside[0] is not None:   # the servo's own measurement of frame k (not a speculative one)
            qualities[inside[0]] = {"status": vr.status, **vr.quality}
        return vr

    step_module.ServoStep.step, step_module.measure = frame, measure
    try:
        replay(ReplayOptions(log=log, config=load_config(config), out=out, jobs=2))
    finally:
        step_module.ServoStep.step, step_module.measure = frame_fn, measure_fn
    return read_derived(out), [qualities.get(k, {"status": "no_image"}) for k in range(count[0])]


def amplification(base: dict, pert: dict, delta: float, spread_px: float) -> list[tuple]:
    rows = []
    for name, get in FIELDS.items():
        a = [np.asarray(get(c, s), float) for c, s in zip(base["/uvs/cmd"], base["/uvs/state"])]
        b = [np.asarray(get(c, s), float) for c, s in zip(pert["/uvs/cmd"], pert["/uvs/state"])]
        scale = max((np.nanmax(np.abs(x)) for x in a if x.size), default=0.0)
        worst, at = 0.0, -1
        for k, (x, y) in enumerate(zip(a, b)):
            if x.shape != y.shape or not x.size:
                continue
            d = np.nanmax(np.abs(x - y)) if np.isfinite(x - y).any() else 0.0
            if d > worst:
                worst, at = float(d), k
        rel = worst / scale if scale > 0 else 0.0
        rows.append((name, scale, worst, at, rel, rel / (delta / spread_px)))
    return rows


def decisions(qa: list[dict], qb: list[dict]) -> list[str]:
    from uvs_cli.vision.estimators import ML_MAX_RMS_PX, VP_CONDITIONING_MIN

    lines = []
    flips = [k for k, (x, y) in enumerate(zip(qa, qb))
             if x["status"] != y["status"] or x.get("ml_rejected") != y.get("ml_rejected")
             or x.get("pinhole_rejected") != y.get("pinhole_rejected")]
    lines.append(f"- frames whose status or ML / pinhole fallback differs: {len(flips)} {flips[:10]}")
    from uvs_cli.vision.pinhole import MAX_SIGMA_F
    sig = [q["pinhole_sigma_f"] for q in qa if "pinhole_sigma_f" in q]
    if sig:
        run_ = [s for s in sig if s <= MAX_SIGMA_F]
        lines.append(f"- pinhole gate: largest σ_f run {max(run_, default=float('nan')):.3g}, smallest left to "
                     f"rigid {min((s for s in sig if s > MAX_SIGMA_F), default=float('nan')):.3g} "
                     f"(threshold {MAX_SIGMA_F:g}); {len(run_)}/{len(sig)} run")
        its = [q["pinhole_iterations"] for q in qa if q.get("pinhole_iterations", 0) > 0]
        if its:
            lines.append(f"- pinhole fit: iterations {int(min(its))}–{int(max(its))}, "
                         f"{sum(1 for q in qa if 'pinhole_iterations' in q and q['pinhole_iterations'] > 0 and 'pinhole_rejected' not in q)} used")
    rms = [q["refined_rms_px"] for q in qa if "refined_rms_px" in q]
    if rms:
        lines.append(f"- refined_rms_px: largest {max(rms):.3g} px against the fallback threshold "
                     f"{ML_MAX_RMS_PX:g} px")
    cond = [q["vp_conditioning"] for q in qa if "vp_conditioning" in q]
    if cond:
        lines.append(f"- vp_conditioning: smallest {min(cond):.3g} against the threshold "
                     f"{VP_CONDITIONING_MIN:g}")
    from uvs_cli.vision.mlfit import ML_RIGID_SCALE_MIN
    ratios = [q["ml_scale_ratio"] for q in qa if "ml_scale_ratio" in q]
    kept = [r for r in ratios if r >= ML_RIGID_SCALE_MIN]
    if ratios:
        below = [r for r in ratios if r < ML_RIGID_SCALE_MIN]
        lines.append(f"- rigid fits: smallest accepted board-scale ratio {min(kept, default=float('nan')):.3g}, "
                     f"largest refused {max(below, default=float('nan')):.3g} "
                     f"(threshold {ML_RIGID_SCALE_MIN:g}); {len(below)} refused")
    its = [q["ml_iterations"] for q in qa if "ml_iterations" in q]
    if its:
        conv = sum(1 for q in qa if q.get("ml_converged") == 1.0)
        lines.append(f"- ML fit: {conv}/{len(its)} frames converged, iterations "
                     f"{int(min(its))}–{int(max(its))}")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, default=ROOT / "fixtures" / "logs" / "approach.mcap")
    ap.add_argument("--config", type=Path, default=ROOT / "fixtures" / "configs" / "replay_approach.yaml")
    ap.add_argument("--delta", type=float, default=1e-9, help="corner perturbation in px")
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        base, qa = run(args.log, args.config, 0.0, Path(d) / "a.uvs.mcap")
        pert, qb = run(args.log, args.config, args.delta, Path(d) / "b.uvs.mcap")
    pts = np.array([s["points"] for s in base["/uvs/state"] if len(s["points"])], float).reshape(-1, 2)
    spread = float(np.sqrt(np.mean(np.sum((pts - pts.mean(0)) ** 2, axis=1)))) if len(pts) else 1.0
    lines = [f"Corner perturbation {args.delta:g} px on {args.log.name} ({len(qa)} frames); "
             f"relative perturbation {args.delta / spread:.2g} (corner spread {spread:.0f} px).", "",
             "| field | max abs | max change | frame | relative change | amplification |",
             "|---|---|---|---|---|---|"]
    for name, scale, worst, at, rel, amp in amplification(base, pert, args.delta, spread):
        lines.append(f"| {name} | {scale:.3g} | {worst:.3g} | {at} | {rel:.3g} | {amp:.3g} |")
    lines += [""] + decisions(qa, qb)
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
