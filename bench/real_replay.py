"""The real-image sequences through ``uvs replay``, as a user runs it, in each ``--calibration``
mode (bench/bench_real.py).

The frames are written once as a small ROS 2 MCAP (mono8 sensor_msgs/Image, 30 Hz); ``uvs
replay`` runs on it per (calibration mode, desired frame, estimator), and R̄ read back from
/uvs/state is scored against the calibrated reference; /uvs/quality says whether the frame was
measured with the camera estimate (``camera_used``) or why not (``camera_no_metric_plane``,
``camera_undetermined``), and /uvs/camera_info how many estimates of A were published.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import yaml

from bench_scenes import project_so3, rot_angle_deg

MODES = ("per-frame", "causal", "whole-log")      # before, then the two "after" modes
RATE = 30.0
T0_NS = 1_700_000_000_000_000_000


def stamp_ns(k: int, rate: float = RATE) -> int:
    return T0_NS + int(round(k * 1e9 / rate))


def desired_spec(d: int, n_frames: int, rate: float = RATE) -> str | float:
    """The config's ``desired`` for frame d: first, last, or its time from the log start."""
    if d == 0:
        return "first"
    if d == n_frames - 1:
        return "last"
    return (stamp_ns(d, rate) - T0_NS) / 1e9


def write_log(frames: list[np.ndarray], path: Path, rate: float = RATE) -> Path:
    from uvs_cli.logs.writer import OutputWriter

    if path.exists():
        return path
    with OutputWriter(path, "ros2", compression="zstd") as w:
        for k, img in enumerate(frames):
            stamp = stamp_ns(k, rate)
            sec, nsec = divmod(stamp, 1_000_000_000)
            w.write_message("/camera/image_raw", "sensor_msgs/msg/Image",
                            {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "camera"},
                             "height": img.shape[0], "width": img.shape[1], "encoding": "mono8",
                             "is_bigendian": 0, "step": img.shape[1], "data": img.reshape(-1)}, stamp)
    return path


def bounds_for(A: np.ndarray) -> dict:
    """Bounds a user would give: ±30 % on the focal lengths around a nominal focal length."""
    f = float(A[0, 0])
    return {"a11": [0.7 * f, 1.3 * f], "a22": [0.7 * f, 1.3 * f], "a12_max": 10.0,
            "a13_max": 1.3 * float(A[0, 2]), "a23_max": 1.3 * float(A[1, 2])}


def _quality_values(msg: dict) -> dict[str, str]:
    return {v["key"]: v["value"] for v in msg.get("values", [])}


def run_replay(frames: list[np.ndarray], target_path: Path, A: np.ndarray, tmp: Path, *,
               calibration: str, desired: int = 0, estimator: str = "best", bounds: dict | None = None) -> dict:
    """One ``uvs replay`` run (``bounds``: bounds_for(A) unless given): {rc, error} when it
    exits 2, else {rc, states, quality, camera_info} read back (one state per frame, in order)."""
    from uvs_cli.logs.readback import read_derived

    log = write_log(frames, tmp / "seq.mcap")
    cfg = {"target": str(target_path), "topic": "/camera/image_raw",
           "desired": desired_spec(desired, len(frames)), "bounds": bounds or bounds_for(A), "estimator": estimator}
    tag = f"{calibration}_{desired}_{estimator}"
    cp = tmp / f"replay_{tag}.yaml"
    cp.write_text(yaml.safe_dump(cfg))
    out = tmp / f"out_{tag}.mcap"
    run = subprocess.run(["uvs", "replay", str(log), "-c", str(cp), "-o", str(out), "-j", "1",
                          "--calibration", calibration, "--force"], capture_output=True, text=True)
    if not out.exists() or run.returncode == 2:
        err = " ".join((run.stderr or run.stdout).strip().splitlines()[-1:])
        return {"rc": run.returncode, "error": err.replace(str(tmp), "<tmp>")}
    got = read_derived(out, prefixes=("/uvs/state", "/uvs/quality", "/uvs/camera_info"))
    return {"rc": run.returncode, "states": got.get("/uvs/state", []),
            "quality": [_quality_values(q) for q in got.get("/uvs/quality", [])],
            "camera_info": got.get("/uvs/camera_info", [])}


def score_replay(rp: dict, A: np.ndarray, ref_poses, desired: int) -> list[tuple]:
    """(d, k, true rotation °, error ° or None, status, camera_used) per frame k ≠ d: error of
    the SO(3)-projected A⁻¹R̄A against the reference's R_k R_dᵀ."""
    states, qual = rp["states"], rp["quality"]
    if len(states) != len(ref_poses):
        raise RuntimeError(f"uvs replay wrote {len(states)} states for {len(ref_poses)} frames")
    Rd = ref_poses[desired][0]
    rows = []
    for k, st in enumerate(states):
        if k == desired:
            continue
        R_ref = ref_poses[k][0] @ Rd.T
        err = None
        if st["valid"]:
            rbar = np.array(st["rbar"], float).reshape(3, 3)
            err = rot_angle_deg(project_so3(np.linalg.inv(A) @ rbar @ A).T @ R_ref)
        q = qual[k] if k < len(qual) else {}
        rows.append((desired, k, rot_angle_deg(R_ref), err, st["status"], q))
    return rows


def replay_modes(frames, target_path: Path, A: np.ndarray, ref_poses, tmp: Path, desired: list[int],
                 estimators: tuple[str, ...] = ("best",)) -> dict:
    """{(estimator, mode, d): run} for every mode, desired frame and estimator; a run holds
    ``rows`` (score_replay) and the raw R̄ per frame (to compare the modes frame by frame)."""
    out = {}
    for e in estimators:
        for d in desired:
            for mode in MODES:
                rp = run_replay(frames, target_path, A, tmp, calibration=mode, desired=d, estimator=e)
                if "states" in rp:
                    rp["rows"] = score_replay(rp, A, ref_poses, d)
                    rp["rbar"] = [np.array(s["rbar"], float) if s["valid"] else None for s in rp["states"]]
                    del rp["states"]
                out[(e, mode, d)] = rp
    return out


# ---------------------------------------------------------------------------------------------
# the table

def summary(rows: list[tuple]) -> dict:
    """Accepted fraction, error quantiles, frames worse than their true rotation, camera use."""
    errs = np.array([x[3] for x in rows if x[3] is not None])
    worse = sum(1 for x in rows if x[3] is not None and x[3] > x[2])
    st: dict[str, int] = {}
    for x in rows:
        st[x[4]] = st.get(x[4], 0) + 1
    cam = {k: sum(1 for x in rows if x[5].get(k) == "1") for k in ("camera_used", "camera_no_metric_plane",
                                                                   "camera_undetermined")}
    return dict(n=len(rows), accepted=len(errs), errs=errs, worse=worse, statuses=st, camera=cam)


def same_as(a: dict, b: dict) -> str:
    """How run a's R̄ compares with run b's frame by frame: 'identical', or the differences."""
    if "rbar" not in a or "rbar" not in b:
        return "–"
    va = [x is not None for x in a["rbar"]]
    vb = [x is not None for x in b["rbar"]]
    if va != vb:
        return f"accepted set differs on {sum(p != q for p, q in zip(va, vb))} frames"
    d = [float(np.max(np.abs(x - y))) for x, y in zip(a["rbar"], b["rbar"]) if x is not None]
    return "identical" if not d or max(d) == 0.0 else f"max |ΔR̄| {max(d):.2g}"


def table(runs: dict, n_frames: int) -> list[str]:
    L = ["| estimator | desired | calibration | exit | accepted | median ° | p90 ° | max ° | worse than R | "
         "measured with Â | vs per-frame | statuses / message |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (e, mode, d), rp in runs.items():
        dname = {0: "first (0)", n_frames - 1: f"last ({d})"}.get(d, f"frame {d}")
        group = [runs.get((e, m, d), {}) for m in MODES]
        if "rows" not in rp and all("rows" not in g and g.get("error") == rp["error"] for g in group):
            if mode == MODES[0]:      # refused at the desired image alike in every mode: one row
                L.append(f"| {e} | {dname} | {', '.join(MODES)}: identical | {rp['rc']} | – | – | – | – | – | – | "
                         f"– | {rp['error']} |")
            continue
        if "rows" not in rp:
            L.append(f"| {e} | {dname} | {mode} | {rp['rc']} | – | – | – | – | – | – | – | {rp['error']} |")
            continue
        s = summary(rp["rows"])
        acc = f"{s['accepted']}/{s['n']} ({100 * s['accepted'] / max(s['n'], 1):.0f} %)"
        worse = f"{s['worse']} ({100 * s['worse'] / s['accepted']:.0f} %)" if s["accepted"] else "0"
        q = (lambda p: f"{np.percentile(s['errs'], p):.2f}") if s["accepted"] else (lambda p: "–")
        c = s["camera"]
        cam = f"{c['camera_used']}" + (f" (no metric plane: {c['camera_no_metric_plane']})"
                                       if c["camera_no_metric_plane"] else "")
        vs = "–" if mode == "per-frame" else same_as(rp, runs.get((e, "per-frame", d), {}))
        sts = ", ".join(f"{k} {v}" for k, v in sorted(s["statuses"].items()))
        L.append(f"| {e} | {dname} | {mode} | {rp['rc']} | {acc} | {q(50)} | {q(90)} | {q(100)} | {worse} | "
                 f"{cam} | {vs} | {sts} |")
    return L


def per_mode(runs: dict) -> list[str]:
    """Before and after side by side: per estimator and mode, over every desired frame."""
    ests = list(dict.fromkeys(e for (e, _, _) in runs))
    L = ["| estimator | calibration | runs refused at the desired image | accepted | median ° | p90 ° | max ° | "
         "worse than R | measured with Â | /uvs/camera_info messages |", "|---|---|---|---|---|---|---|---|---|---|"]
    for e in ests:
        for mode in MODES:
            rs = [rp for (e2, m, _), rp in runs.items() if e2 == e and m == mode]
            rows = [x for rp in rs if "rows" in rp for x in rp["rows"]]
            s = summary(rows)
            refused = sum("rows" not in rp for rp in rs)
            acc = f"{s['accepted']}/{s['n']} ({100 * s['accepted'] / s['n']:.0f} %)" if s["n"] else "–"
            q = (lambda p: f"{np.percentile(s['errs'], p):.2f}") if s["accepted"] else (lambda p: "–")
            worse = f"{s['worse']} ({100 * s['worse'] / s['accepted']:.0f} %)" if s["accepted"] else "–"
            n_info = sum(len(rp.get("camera_info", [])) for rp in rs)
            L.append(f"| {e} | {mode} | {refused}/{len(rs)} | {acc} | {q(50)} | {q(90)} | {q(100)} | {worse} | "
                     f"{s['camera']['camera_used']} | {n_info} |")
    return L


def verdict(runs: dict) -> str:
    """Before against after in words, from the runs (accepted, worse than R, camera use, R̄)."""
    after = {(e, m, d): rp for (e, m, d), rp in runs.items() if m != "per-frame"}
    if all("rows" not in rp for rp in runs.values()):
        return ("Every run, before and after, exits 2 at the desired image: its check (replay.desired's "
                "desired_problem) runs the estimator on the desired image alone, before any frame is measured "
                "and whatever the calibration mode, so the mode has nothing to change.")
    fewer = more_worse = used = same = 0
    for (e, m, d), rp in after.items():
        b = runs.get((e, "per-frame", d), {})
        if "rows" not in rp or "rows" not in b:
            same += "rows" not in rp and "rows" not in b and rp.get("error") == b.get("error")
            continue
        sa, sb = summary(rp["rows"]), summary(b["rows"])
        fewer += sa["accepted"] < sb["accepted"]
        more_worse += sa["worse"] > sb["worse"]
        used += sa["camera"]["camera_used"]
        same += same_as(rp, b) == "identical"
    return (f"After against before, run by run: {fewer} after-runs accept fewer frames, {more_worse} have more "
            f"frames worse than R, {used} frames are measured with Â, and {same}/{len(after)} after-runs give "
            f"R̄ (or the refusal) identical to per-frame.")
