"""Benchmark of the validity rules of SPEC §2 (uvs_cli/geometry/validity.py): on rendered frames,
how many good frames each rule refuses (it should be none) and how many bad frames it catches.

Good frames: rendered, detected and tracked exactly as `uvs replay` does —
- ChArUco: the reference two-face rig of bench/bench_vision.py (800×600, noise σ = 2 grey levels,
  skewed true A, converging motion 10–25° from the desired pose);
- points: the textured cube of bench/bench_points.py (points clicked with up to 1 px error,
  tracked by the points tracker, orbiting 25–35°).
Bad frames are made from each good frame's corners, as they go wrong on real images:
- ``swapped``: two corners exchanged (a mislabelled corner: diagonal neighbours on a board,
  any two points of a points target);
- ``wrong_line``: one line of a family off by 4 px (a whole board row, or one pair's end);
- ``drifted``: one corner drifted 4–8 px in a random direction;
- ``flipped``: (points) one family's pairs labelled end for end;
- ``not_rotation``: the current corners are the desired ones moved by a homography with real
  eigenvalues (1.35, 1, 0.74) — R̄ is then that homography, no rotation at all.
For each class and estimator: the share of frames each rule fails (every rule is evaluated, so
the columns overlap), the share refused, and the true rotation error of the frames accepted
(a bad frame whose R̄ is still right may be accepted: the rules judge R̄, not the corners).

Run:  python bench/bench_validity.py [--sequences 2] [--frames 12] [--seed 0]
Writes bench/results/validity.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_points as bp  # noqa: E402
import bench_vision as bv  # noqa: E402
from uvs_cli.geometry.se3 import exp_so3  # noqa: E402
from uvs_cli.geometry.validity import RULES  # noqa: E402
from uvs_cli.sim.render import render_rig  # noqa: E402
from uvs_cli.sim.render_box import reference_target_dict, render_box  # noqa: E402
from uvs_cli.vision.detect import BoardCorners, detect_corners  # noqa: E402
from uvs_cli.vision.estimators import measure  # noqa: E402
from uvs_cli.vision.target import load_target  # noqa: E402
from uvs_cli.vision.track import Tracker  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ESTIMATORS = ("paper", "best")
CLASSES = ("good", "swapped", "wrong_line", "drifted", "flipped", "not_rotation")


def _warp_matrix(rng: np.random.Generator) -> np.ndarray:
    axis = rng.normal(size=3)
    S = bv.A_TRUE @ exp_so3(axis / np.linalg.norm(axis) * rng.uniform(0.3, 1.2))
    M = S @ np.diag([1.35, 1.0, 0.74]) @ np.linalg.inv(S)
    return M / np.cbrt(np.linalg.det(M))


def _warp(xy: np.ndarray, M: np.ndarray) -> np.ndarray:
    p = np.c_[xy, np.ones(len(xy))] @ M.T
    return p[:, :2] / p[:, 2:3]


# ------------------------------------------------------------------ ChArUco frames

def _charuco_variants(target, cur, des, rng):
    """{class: FrameCorners} made from one good frame (``flipped`` has no ChArUco analogue:
    a board's corner ids fix its directions)."""
    out = {"good": cur}

    def with_board(frame, i, xy):
        boards = list(frame.boards)
        b = boards[i]
        boards[i] = BoardCorners(b.ids, xy, b.tracked)
        return replace(frame, boards=tuple(boards))

    b0 = cur.boards[0]
    spec = target.boards[0]
    if len(b0) >= 8:
        n_row = spec.squares[0] - 1
        ids = b0.ids.tolist()
        pairs = [(i, ids.index(k + n_row + 1)) for i, k in enumerate(ids)
                 if (k + n_row + 1) in ids and (k % n_row) < n_row - 1]
        if pairs:
            i, j = pairs[rng.integers(len(pairs))]
            xy = b0.xy.copy()
            xy[[i, j]] = xy[[j, i]]
            out["swapped"] = with_board(cur, 0, xy)
        xy = b0.xy.copy()
        k = rng.integers(len(xy))
        ang = rng.uniform(0, 2 * np.pi)
        xy[k] += rng.uniform(4, 8) * np.array([np.cos(ang), np.sin(ang)])
        out["drifted"] = with_board(cur, 0, xy)
    b1 = cur.boards[1]
    if len(b1) >= 8:
        row, _ = target.boards[1].corner_row_col(b1.ids)
        r = rng.choice(np.unique(row))
        sel = row == r
        if sel.sum() >= 2:
            P = b1.xy[sel]
            d = P[-1] - P[0]
            n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
            xy = b1.xy.copy()
            xy[sel] += 4.0 * n
            out["wrong_line"] = with_board(cur, 1, xy)
    M = _warp_matrix(rng)
    boards = [BoardCorners(b.ids, _warp(b.xy, M), b.tracked) if len(b) else b for b in des.boards]
    out["not_rotation"] = replace(des, boards=tuple(boards))
    return out


def charuco_frames(n_seq: int, n_frames: int, rng: np.random.Generator):
    target = bv.load_target(bv.TARGET)
    rig = bv.reference_placements()
    for _ in range(n_seq):
        eye_d, (R_d, t_d) = bv.desired_pose(rng)
        eye_s, R_s = bv.start_pose(target, rig, R_d, eye_d, rng)
        des = detect_corners(target, render_rig(target, rig, bv.A_TRUE, R_d, t_d, bv.SIZE, bv.SIGMA, rng))
        w_total = bv.log_so3(R_s @ R_d.T)
        tracker = Tracker(target)
        for k in range(n_frames):
            sk = 1.0 - np.exp(-k / 12.0)
            R_c = exp_so3((1 - sk) * w_total) @ R_d
            t_c = -R_c @ (eye_s + sk * (eye_d - eye_s))
            img = render_rig(target, rig, bv.A_TRUE, R_c, t_c, bv.SIZE, bv.SIGMA, rng)
            cur = tracker.update(img, detect_corners(target, img))
            yield target, des, _charuco_variants(target, cur, des, rng), R_c @ R_d.T


# ------------------------------------------------------------------ points frames

def _points_variants(target, cur, des, rng):
    n = target.n_points
    pos = cur.positions(n)

    def make(xy):
        ok = np.isfinite(xy).all(axis=1)
        ids = np.flatnonzero(ok)
        return replace(cur, boards=(BoardCorners(ids, xy[ok], np.ones(len(ids), bool)),))

    out = {"good": cur}
    held = np.flatnonzero(np.isfinite(pos).all(axis=1))
    if len(held) >= 2:
        i, j = rng.choice(held, 2, replace=False)
        xy = pos.copy()
        xy[[i, j]] = xy[[j, i]]
        out["swapped"] = make(xy)
        xy = pos.copy()
        k = rng.choice(held)
        ang = rng.uniform(0, 2 * np.pi)
        xy[k] += rng.uniform(4, 8) * np.array([np.cos(ang), np.sin(ang)])
        out["drifted"] = make(xy)
    fam = target.families[rng.integers(len(target.families))]
    a, b = fam[rng.integers(len(fam))]
    if np.isfinite(pos[[a, b]]).all():
        d = pos[b] - pos[a]
        xy = pos.copy()
        xy[b] += 4.0 * np.array([-d[1], d[0]]) / np.linalg.norm(d)
        out["wrong_line"] = make(xy)
    xy = pos.copy()
    for a, b in target.families[rng.integers(len(target.families))]:
        xy[[a, b]] = pos[[b, a]]
    out["flipped"] = make(xy)
    out["not_rotation"] = make(_warp(des.positions(n), _warp_matrix(rng)))
    return out


def points_frames(n_seq: int, n_frames: int, rng: np.random.Generator):
    with tempfile.TemporaryDirectory() as tmp:
        for s in range(n_seq):
            poses = bp.sequence(rng, n_frames)
            doc = reference_target_dict(bp.BOX, bp.A_TRUE, *poses[0], click_error_px=1.0, rng=rng)
            path = Path(tmp) / f"box{s}.yaml"
            path.write_text(yaml.safe_dump(doc, sort_keys=False))
            target = load_target(path)
            tracker, des = Tracker(target), None
            R0 = poses[0][0]
            for k, (R, t) in enumerate(poses):
                c = tracker.update(render_box(bp.BOX, bp.A_TRUE, R, t, bp.SIZE, bp.SIGMA, rng), None)
                des = c if des is None else des
                if k == 0:
                    continue
                yield target, des, _points_variants(target, c, des, rng), R @ R0.T


# ------------------------------------------------------------------ run and write

def _error_deg(rbar: np.ndarray, R_true: np.ndarray) -> float:
    U, _, Vt = np.linalg.svd(np.linalg.inv(bv.A_TRUE) @ rbar @ bv.A_TRUE)
    R = U @ Vt
    return float(np.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1))))


def run(n_seq: int, n_frames: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    stats: dict = {}
    t_check: list[float] = []
    for kind, frames in (("charuco", charuco_frames(n_seq, n_frames, rng)),
                         ("points", points_frames(n_seq, 2 * n_frames, rng))):
        for target, des, variants, R_true in frames:
            for cls, cur in variants.items():
                for est in ESTIMATORS:
                    t0 = time.perf_counter()
                    vr = measure(target, cur, des, est)
                    t_check.append(time.perf_counter() - t0)
                    st = stats.setdefault((kind, est, cls), {"n": 0, "measured": 0, "refused": 0,
                                                            "rules": dict.fromkeys(RULES, 0),
                                                            "status": {}, "err_ok": [],
                                                            "err_refused": []})
                    st["n"] += 1
                    st["status"][vr.status] = st["status"].get(vr.status, 0) + 1
                    failed = vr.checks.get("failed", ()) if vr.checks else ()
                    if vr.checks and "failed" in vr.checks:
                        st["measured"] += 1          # the rules ran (the estimator gave an R̄)
                    for r in failed:
                        st["rules"][r] += 1
                    err = _error_deg(vr.rbar, R_true) if vr.rbar is not None else np.nan
                    if vr.ok:
                        st["err_ok"].append(err)
                    else:
                        st["refused"] += 1
                        st["err_refused"].append(err)
    return {"stats": stats, "t_measure": t_check}


def _pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.0f} %" if n else "-"


def _err(v: list[float]) -> str:
    v = np.asarray([x for x in v if np.isfinite(x)])
    if not v.size:
        return "-"
    return f"{np.median(v):.3g}° / {np.max(v):.3g}°"


def write(res: dict, n_seq: int, n_frames: int, seed: int) -> str:
    lines = ["# Validity rules (SPEC §2) on rendered frames", "",
             f"`python bench/bench_validity.py --sequences {n_seq} --frames {n_frames} --seed {seed}`"
             f" (ChArUco: {n_seq}×{n_frames} frames; points: {n_seq}×{2 * n_frames - 1} frames).",
             "", "Each cell of a rule column: the share of the frames (of those the estimator gave an "
             "R̄ for) on which that rule fails; every rule is evaluated, so a frame can count in "
             "several columns. *refused*: the frame's status is not ok (any reason, the rules "
             "included). *error accepted / refused*: true rotation error of A⁻¹R̄A, median / max.",
             ""]
    for kind in ("charuco", "points"):
        lines += [f"## {kind}", "",
                  "| frames | estimator | n | " + " | ".join(RULES) + " | refused | error accepted | error refused |",
                  "|---|---|---|" + "---|" * len(RULES) + "---|---|---|"]
        for cls in CLASSES:
            for est in ESTIMATORS:
                st = res["stats"].get((kind, est, cls))
                if st is None:
                    continue
                m = st["measured"]
                cells = [_pct(st["rules"][r], m) for r in RULES]
                lines.append(f"| {cls} | {est} | {st['n']} | " + " | ".join(cells)
                             + f" | {_pct(st['refused'], st['n'])} | {_err(st['err_ok'])} | {_err(st['err_refused'])} |")
        lines.append("")
        lines += ["Statuses:", ""]
        for cls in CLASSES:
            for est in ESTIMATORS:
                st = res["stats"].get((kind, est, cls))
                if st is not None:
                    s = ", ".join(f"{k} {v}" for k, v in sorted(st["status"].items(), key=lambda kv: -kv[1]))
                    lines.append(f"- {cls}, {est}: {s}")
        lines.append("")
    t = np.asarray(res["t_measure"]) * 1e3
    lines += [f"measure() including the rules: median {np.median(t):.1f} ms a frame.", ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=2)
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    res = run(a.sequences, a.frames, a.seed)
    text = write(res, a.sequences, a.frames, a.seed)
    out = ROOT / "bench" / "results" / "validity.md"
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
