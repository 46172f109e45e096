"""`uvs replay LOG -c CONFIG`: detect → reconstruct → control over every frame of a log (SPEC §6–7).

Structure (why): decoding, detection and reconstruction are independent per frame and are the
expensive part, so they run in a pool of worker processes (forkserver); the tracker (LK fill-in
needs the previous frame), the causal R̄ filter and the controller (φ̂ integrates (41) over time)
are sequential and run in the main process, consuming worker results strictly in frame order.
A worker's reconstruction is of the *detected* corners; the main process uses it only when the
tracker left those corners exactly as they were (otherwise it measures again), so the output is
bit for bit that of a plain sequential loop. At most ``window`` frames are in flight and the
writer queue is bounded, so memory is bounded by those, not by the log. Every input message is
copied byte for byte into OUT as it is read; the derived channels (/uvs/cmd, /uvs/state,
/uvs/annotations) follow each frame once its result is in; a writer thread encodes and compresses.
OUT is written through a temporary file renamed at the very end (logs.OutputWriter), so an
interrupted run — Ctrl-C included, which also stops the workers — leaves no OUT.
"""

from __future__ import annotations

import gc
import queue
import threading
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from uvs_cli import __version__
from uvs_cli.control.controller import ControlOutput, Controller, Measurement
from uvs_cli.errors import UvsError, WorkerDied
from uvs_cli.logs.messages import ServoState
from uvs_cli.logs.reader import RawMessage, frame_of, open_log
from uvs_cli.logs.outputs import check_family, default_out, output_format, output_log, refuse_existing
from uvs_cli.logs.writer import OutputWriter, check_output_path
from uvs_cli.segments import replay_segments
from uvs_cli.vision.detect import (NO_MARKER_AT_ALL, NOT_FULLY_VISIBLE, detect_corners,
                                    explain_missing_target, to_gray)
from uvs_cli.vision.estimators import estimator_used, filter_for, measure, resolve_estimator
from uvs_cli.vision.explain import explain, point_states, present
from uvs_cli.vision.target import load_target
from uvs_cli.vision.track import Tracker
from uvs_cli.workers import (capped_jobs, fork_context, fork_is_safe, forkserver_context, stop_pool,
                             watch_pool, worker_started)

__all__ = ["ReplayOptions", "ReplaySummary", "replay", "default_out_path", "convergence_time"]


@dataclass
class ReplayOptions:
    log: Path
    config: Any  # uvs_cli.config.Config (not imported: config sits beside us, not below)
    out: Path | None = None  # default <stem>.uvs.mcap beside log
    jobs: int | None = None  # default os.cpu_count(); 0: no pool, every frame in this process
    compression: str = "auto"  # input chunks as they are where possible, else zstd; or zstd, lz4, none
    track: bool | None = None  # track-then-verify (segments.py); None: UVS_TRACK, default on
    estimator: str | None = None  # overrides config.estimator
    min_valid: float = 0.5  # SPEC §6: fewer valid frames than this share fails the run (exit 1)
    force: bool = False  # replace an existing OUT
    out_format: str | None = None  # mcap, rosbag1, rosbag2; default from OUT's name (logs.outputs)


@dataclass
class ReplaySummary:
    out: Path
    frames: int
    valid: int
    invalid_by_status: dict[str, int]
    time_to_convergence: float | None
    final_e_norm: float | None
    final_qv_norm: float | None
    seconds: float
    fps: float
    warnings: list[str] = field(default_factory=list)
    valid_fraction: float = 0.0            # valid / frames (0 for an empty log)
    min_valid: float = 0.5                 # the --min-valid threshold applied
    min_valid_ok: bool = True              # valid_fraction >= min_valid (and some frame valid)
    verdict: str = "ok"                    # "ok", or why the run fails its check, in words
    converged: bool = False                # ended converged over its valid frames (not the goal frame)
    desired_frame: int | None = None       # index of the desired image in the log, when it is one
    reasons: dict[str, str] = field(default_factory=dict)  # invalid status -> its first reason

    def to_dict(self) -> dict:
        d = asdict(self)
        d["out"] = str(self.out)
        return d


# ---------------------------------------------------------------- output path rules (SPEC §6–7)

def default_out_path(log: Path, fmt: str = "mcap") -> Path:
    """`<LOG stem>.uvs.mcap` beside LOG; a ROS 2 bag directory gets it beside the directory."""
    return default_out(log, fmt)


def _check_out_path(log: Path, out: Path, fmt: str = "mcap", force: bool = False) -> None:
    """Before any work: the writer's own refusals (see check_output_path), OUT a directory, an
    existing OUT without ``force``."""
    check_output_path(out, log)
    refuse_existing(out, fmt, force)


# ---------------------------------------------------------------- worker side

_WORKER_TARGET = None


def _worker_init(target_path: str) -> None:
    """Each worker loads the target once (signals, parent watch, threads: worker_started)."""
    global _WORKER_TARGET
    worker_started()
    _WORKER_TARGET = load_target(Path(target_path))


@dataclass
class _Detected:
    """What a worker sends back for one frame (picklable; small but for the grey image)."""
    stamp_ns: int            # header stamp (log time where there is no header)
    frame_id: str
    gray: np.ndarray | None
    corners: Any             # vision FrameCorners, as detected
    status: str
    reason: str
    vision: Any = None       # VisionResult of measure() on exactly these corners (speculative)


def _safe_decode_detect(raw: RawMessage, des: Any = None, estimator: str | None = None) -> _Detected:
    """Header, pixels and corners of one image message (runs in a worker); with ``des``, also
    measure() on the detected corners — the sequential side reuses it whenever the tracker
    leaves the corners untouched, which is most frames, so the costly reconstruction runs in
    parallel too without changing a single number."""
    return decode_detect(_WORKER_TARGET, raw, des, estimator)


def decode_detect(target: Any, raw: RawMessage, des: Any = None,
                  estimator: str | None = None) -> _Detected:
    """See :func:`_safe_decode_detect`. A frame OpenCV chokes on is a bad image of the log,
    not a crash of the run."""
    import cv2
    fr = frame_of(raw, decode=True)
    if fr.image is None:
        return _Detected(fr.stamp_ns, fr.frame_id, None, None, fr.status or "bad_image", fr.reason)
    try:
        gray = to_gray(fr.image)
        corners = detect_corners(target, gray)
    except cv2.error as ex:
        reason = f"OpenCV: {str(ex).strip().splitlines()[-1]}"
        return _Detected(fr.stamp_ns, fr.frame_id, None, None, "bad_image", reason)
    vision = None
    if des is not None:
        try:
            vision = measure(target, corners, des, estimator=estimator)
        except Exception:  # noqa: BLE001 - only a guess: the main process measures for real
            vision = None
    return _Detected(fr.stamp_ns, fr.frame_id, gray, corners, "ok", "", vision)


def same_value(a: Any, b: Any) -> bool:
    """Exact structural equality of corner records (dataclasses, tuples, numpy arrays)."""
    if a is b:
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape
                and a.dtype == b.dtype and np.array_equal(a, b))
    if hasattr(a, "__dataclass_fields__"):
        return type(a) is type(b) and all(same_value(getattr(a, f), getattr(b, f))
                                          for f in a.__dataclass_fields__)
    if isinstance(a, (tuple, list)):
        return (type(a) is type(b) and len(a) == len(b)
                and all(same_value(x, y) for x, y in zip(a, b)))
    return type(a) is type(b) and a == b


# ---------------------------------------------------------------- annotations (foxglove)

_GREEN = {"r": 0.1, "g": 0.9, "b": 0.2, "a": 1.0}
_CYAN = {"r": 0.0, "g": 0.8, "b": 1.0, "a": 1.0}
_ORANGE = {"r": 1.0, "g": 0.55, "b": 0.0, "a": 0.9}
_RED = {"r": 1.0, "g": 0.15, "b": 0.15, "a": 1.0}
_CLEAR = {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0}
_BLACK = {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.6}
_WHITE = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 0.8}
_YELLOW = {"r": 1.0, "g": 0.9, "b": 0.0, "a": 0.9}
_LINE_LOOP, _LINE_LIST = 2, 4  # foxglove.PointsAnnotationType


def clip_line(line: np.ndarray, width: int, height: int) -> list[tuple[float, float]] | None:
    """The segment of the homogeneous image line a·u + b·v + c = 0 inside [0,w]×[0,h], or None."""
    a, b, c = (float(x) for x in line)
    pts: list[tuple[float, float]] = []
    if abs(b) > 1e-12:
        for u in (0.0, float(width)):
            v = -(a * u + c) / b
            if 0.0 <= v <= height:
                pts.append((u, v))
    if abs(a) > 1e-12:
        for v in (0.0, float(height)):
            u = -(b * v + c) / a
            if 0.0 <= u <= width:
                pts.append((u, v))
    uniq: list[tuple[float, float]] = []
    for p in pts:
        if all(abs(p[0] - q[0]) + abs(p[1] - q[1]) > 1e-6 for q in uniq):
            uniq.append(p)
    return uniq[:2] if len(uniq) >= 2 else None


def annotations(stamp_ns: int, vr: Any, size: tuple[int, int] | None, status: str,
                e_norm: float | None, corners: Any = None,
                point_marks: list[tuple[Any, str, str, str]] | None = None) -> dict:
    """foxglove.ImageAnnotations (json) of one frame: every corner the controller's vision used
    (small: white detected, yellow carried by the tracker), O_1..O_4 (green), their desired
    positions (cyan) joined by the pixel error, the coplanar quadrilateral, the fitted family
    lines (orange) and a status text; stamped like the image so Foxglove overlays it there."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    ts = {"sec": sec, "nsec": nsec}

    def pt(p: Any) -> dict:
        return {"x": float(p[0]), "y": float(p[1])}

    def circle(p: Any, color: dict, d: float, name: str | None = None) -> dict:
        c = {"timestamp": ts, "position": pt(p), "diameter": d, "thickness": 2.0,
             "fill_color": _CLEAR, "outline_color": color, "metadata": []}
        if name:
            c["metadata"] = [{"key": "point", "value": name}]
        return c

    def poly(kind: int, points: list, color: dict, thickness: float) -> dict:
        return {"timestamp": ts, "type": kind, "points": [pt(p) for p in points],
                "outline_color": color, "outline_colors": [], "fill_color": _CLEAR,
                "thickness": thickness, "metadata": []}

    circles: list[dict] = []
    polys: list[dict] = []
    for b in getattr(corners, "boards", None) or ():
        tracked = np.asarray(getattr(b, "tracked", np.zeros(len(b.ids), bool)), bool)
        for p, tr in zip(np.asarray(b.xy).reshape(-1, 2), tracked):
            circles.append(circle(p, _YELLOW if tr else _WHITE, 4.0))
    cur = getattr(vr, "points", None) if vr is not None else None
    des = getattr(vr, "points_des", None) if vr is not None else None
    if des is not None:
        circles += [circle(p, _CYAN, 10.0, f"O{i + 1} desired") for i, p in enumerate(np.asarray(des))]
        polys.append(poly(_LINE_LOOP, list(np.asarray(des)), _CYAN, 1.0))
    if cur is not None:
        circles += [circle(p, _GREEN, 12.0, f"O{i + 1}") for i, p in enumerate(np.asarray(cur))]
        polys.append(poly(_LINE_LOOP, list(np.asarray(cur)), _GREEN, 2.0))
        if des is not None:
            seg = [q for pair in zip(np.asarray(cur), np.asarray(des)) for q in pair]
            polys.append(poly(_LINE_LIST, seg, _RED, 1.5))
    if vr is not None and size is not None:
        segs: list = []
        for line in getattr(vr, "lines", None) or []:
            s = clip_line(np.asarray(line, float), *size)
            if s:
                segs += s
        if segs:
            polys.append(poly(_LINE_LIST, segs, _ORANGE, 1.0))
    texts_pts: list[dict] = []
    for xy, name, state, why in point_marks or ():
        if xy is None:
            continue
        color = {"tracked": _WHITE, "redetected": _CYAN}.get(state, _RED)
        circles.append(circle(xy, color, 7.0))
        label = name if state == "tracked" else f"{name} {state}" + (f" ({why})" if why else "")
        texts_pts.append({"timestamp": ts, "position": {"x": float(xy[0]) + 5.0, "y": float(xy[1]) - 5.0},
                          "text": label, "font_size": 10.0, "text_color": color,
                          "background_color": _BLACK,
                          "metadata": [{"key": "point", "value": name}, {"key": "state", "value": state}]})
    text = status if e_norm is None else f"{status}  |e| = {e_norm:.3g}"
    texts = [{"timestamp": ts, "position": {"x": 8.0, "y": 20.0}, "text": text, "font_size": 16.0,
              "text_color": _GREEN if status in ("ok", "gap") else _RED, "background_color": _BLACK,
              "metadata": []}]
    meta = [{"key": "status", "value": status}]
    if e_norm is not None:
        meta.append({"key": "e_norm", "value": f"{e_norm:.6g}"})
    # foxglove.ImageAnnotations of Foxglove schemas 2.1: root timestamp and metadata
    return {"timestamp": ts, "circles": circles, "points": polys, "texts": texts + texts_pts, "metadata": meta}


# ---------------------------------------------------------------- summary helpers

def convergence_time(t: np.ndarray, valid: np.ndarray, e_norm: np.ndarray, qv_norm: np.ndarray,
                     e_tol: float, qv_tol: float) -> float | None:
    """First time (s since the first frame) from which every valid frame has ‖e‖ ≤ e_tol and
    ‖q̄_v‖ ≤ qv_tol up to the end of the log; None when the run does not end converged.

    Invalid frames neither break nor make convergence: they carry no measurement.
    """
    ok = valid & (e_norm <= e_tol) & (qv_norm <= qv_tol)
    bad = valid & ~ok
    if not ok.any():
        return None
    last_bad = int(np.flatnonzero(bad)[-1]) if bad.any() else -1
    after = np.flatnonzero(ok[last_bad + 1:])
    if after.size == 0:
        return None
    k = last_bad + 1 + int(after[0])
    return float(t[k] - t[0])


@dataclass
class _Trace:
    """Per-frame scalars kept for the summary (a few floats a frame: bounded enough)."""
    t: list[float] = field(default_factory=list)
    valid: list[bool] = field(default_factory=list)
    e_norm: list[float] = field(default_factory=list)
    qv_norm: list[float] = field(default_factory=list)
    status: dict[str, int] = field(default_factory=dict)
    reasons: dict[str, str] = field(default_factory=dict)
    gaps: int = 0
    log_ns: list[int] = field(default_factory=list)      # log time of each frame
    decoded: list[bool] = field(default_factory=list)    # the frame's image could be decoded
    trivial: list[bool] = field(default_factory=list)    # the frame is the desired image itself

    def add(self, t: float, out: ControlOutput, reason: str = "", log_ns: int = 0,
            decoded: bool = True, trivial: bool = False) -> None:
        self.log_ns.append(int(log_ns))
        self.trivial.append(bool(trivial))
        self.decoded.append(bool(decoded))
        if not out.valid and reason and out.status not in self.reasons:
            self.reasons[out.status] = reason
        self.t.append(t)
        self.valid.append(bool(out.valid))
        self.e_norm.append(float(np.linalg.norm(out.e)) if out.valid else np.nan)
        self.qv_norm.append(float(np.linalg.norm(out.qv)) if out.valid else np.nan)
        if not out.valid:
            self.status[out.status] = self.status.get(out.status, 0) + 1
        elif out.status == "gap":
            self.gaps += 1


def servo_state(stamp_ns: int, frame_id: str, out: ControlOutput, vr: Any, n_families: int) -> ServoState:
    """SPEC §7 ServoState of one frame; invalid frames keep zeros but φ̂ (unchanged) and,
    when vision got that far, the vanishing points (they say why R̄ failed)."""
    vp = getattr(vr, "vanishing_points", None) if vr is not None else None
    vp = np.zeros(3 * n_families) if vp is None else np.asarray(vp, float).reshape(-1)
    st = ServoState(stamp_ns=stamp_ns, frame_id=frame_id, valid=bool(out.valid), status=out.status,
                    vanishing_points=vp, phi1=np.asarray(out.phi1, float),
                    phi2=np.asarray(out.phi2, float), phi3=np.asarray(out.phi3, float))
    if out.valid:
        st.e = np.asarray(out.e, float)
        st.q0 = float(out.q0)
        st.qv = np.asarray(out.qv, float)
        st.rbar = np.asarray(out.rbar, float).reshape(9)
        st.alpha = np.asarray(out.alpha, float)
        st.points = np.asarray(out.points, float).reshape(8)
    return st


# quality values written for every frame that has them, in this order (SPEC §7 /uvs/quality)
_QUALITY_KEYS = (
    "n_corners", "n_tracked", "n_corners_des", "n_families", "line_rms_px", "g_rms_px",
    "refined_rms_px", "corner_sigma_px", "sigma_used_px", "line_residual_px",
    "line_residual_bound_px", "line_residual_max_z", "line_residual_z_bound",
    "corner_residual_max_px", "corner_residual_bound_px", "vp_conditioning", "vp_rms", "eigen_defect", "eigen_tolerance",
    "rbar_noise", "orientation_min_cos", "quaternion_norm_defect",
    "pinhole_iterations", "pinhole_sigma_f", "pinhole_rejected",   # pinhole only (its fit, its fallback)
)
VALIDITY_STATUSES = ("bad_fit", "not_a_rotation", "flipped_vanishing_point")


def _fmt(x: Any) -> str:
    if isinstance(x, (float, np.floating)):
        return f"{float(x):.6g}"
    return str(x)


def quality_status(out: ControlOutput, vr: Any, reason: str, estimator: str,
                   points: list[tuple[str, str, str]] | None = None,
                   trivial: bool = False) -> dict:
    """diagnostic_msgs/DiagnosticStatus of one frame (SPEC §7): level 0 OK (a valid measurement),
    1 WARN (valid, but a gap skipped the update of φ̂, or the frame is the desired image itself),
    2 ERROR (no valid measurement); message = the status and its reason in words; values = the
    measurement's quality: corners found and tracked, fit residuals (px), vanishing-point
    conditioning, eigenvalue defect of R̄, which check failed, and for a points target each
    point's state."""
    status = out.status
    if not out.valid:
        level = 2
    elif status == "gap" or trivial:
        level = 1
    else:
        level = 0
    q = dict(getattr(vr, "quality", None) or {}) if vr is not None else {}
    words = {"gap": "valid, but more than max_gap after the previous frame: φ̂ not updated"}
    message = status
    if reason:
        message = f"{status}: {reason}"
    elif status in words:
        message = f"{status}: {words[status]}"
    if trivial:
        message += " (this is the desired image itself: trivially at the goal)"
    values = [("status", status), ("valid", "true" if out.valid else "false"),
              ("estimator", estimator_used(estimator, q) if q else estimator)]
    values.append(("failed_check", status if status in VALIDITY_STATUSES else ""))
    failed = (getattr(vr, "checks", None) or {}).get("failed", ()) if vr is not None else ()
    values.append(("failed_rules", ", ".join(failed)))
    for k in _QUALITY_KEYS:
        if k in q:
            values.append((k, _fmt(q[k])))
    for k in sorted(q):
        if k.startswith("homography_rms_px_"):
            values.append((k, _fmt(q[k])))
    if points:
        lost = [f"{n} ({why})" for n, st, why in points if st == "lost"]
        again = [n for n, st, _ in points if st == "redetected"]
        values.append(("points_lost", ", ".join(lost)))
        values.append(("points_redetected", ", ".join(again)))
    if out.valid:
        values.append(("e_norm", _fmt(float(np.linalg.norm(out.e)))))
        values.append(("qv_norm", _fmt(float(np.linalg.norm(out.qv)))))
    return {"level": level, "name": "uvs", "message": message, "hardware_id": "",
            "values": [{"key": k, "value": v} for k, v in values]}


# ---------------------------------------------------------------- desired image (SPEC §5)

def _desired_gray(reader: Any, topic: str, spec: Any, target: Any, log: Path) -> tuple[np.ndarray, Any, str]:
    """(grey image, FrameCorners, description) of the desired image. Decoded and detected in
    the main process while the workers are still starting (detection does not depend on the
    number of OpenCV threads: the golden tests would see it)."""
    kind = spec.kind
    if kind == "image":
        import cv2
        path = Path(spec.path)
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise UvsError(f"{path}: desired image cannot be read as an image")
        gray = to_gray(img)
        return gray, detect_corners(target, gray), str(path)
    if kind == "topic":
        raw = reader.find_raw(spec.topic, "first")
        what = f"first message of {spec.topic}"
        if raw is None:
            raise UvsError(f"{log}: desired: topic {spec.topic} has no messages in this log")
    else:
        raw = reader.find_raw(topic, kind, spec.seconds)
        what = {"first": "first frame", "last": "last frame"}.get(kind, f"frame at {spec.seconds} s")
        what = f"{what} of {topic}"
        if raw is None:
            raise UvsError(f"{log}: desired: no {what} (the log is shorter)")
    det = decode_detect(target, raw)
    if det.gray is None:
        raise UvsError(f"{log}: desired image ({what}) cannot be decoded: {det.reason}")
    return det.gray, det.corners, what


def _estimator_ran(target: Any, estimator: str) -> str:
    """The concrete estimator behind a config/CLI name, for the output metadata."""
    if getattr(target, "kind", "charuco") == "points":
        from uvs_cli.vision.vanishing import points_estimator
        return points_estimator(estimator)
    return resolve_estimator(estimator)


def _desired_points(reader: Any, topic: str, spec: Any, target: Any, cfg: Any,
                    log: Path) -> tuple[Any, Any, str]:
    """(target seeded for tracking from the first frame, desired PointCorners, description) for
    a ``kind: points`` target: its points exist only where tracking carries them, so the desired
    positions come from the vision pre-pass over this very log (the replay's tracker then sees
    exactly those frames again)."""
    from uvs_cli.vision.points import prepare_points, timed_grays

    if spec.kind not in ("first", "last", "time"):
        raise UvsError(f"{cfg.path}: desired: {spec.kind} needs a ChArUco target; the points target "
                       f"{Path(target.path).name} is tracked through the log, so desired must be "
                       f"first, last or <seconds>")
    try:
        seeded, des = prepare_points(target, timed_grays(reader.iter_all(topic), to_gray),
                                     spec.kind, spec.seconds)
    except ValueError as ex:
        raise UvsError(f"{log}: {Path(target.path).name}: {ex}") from None
    what = {"first": "first frame", "last": "last frame"}.get(spec.kind, f"frame at {spec.seconds} s")
    return seeded, des, f"{what} of {topic} (tracked points)"


# ---------------------------------------------------------------- the replay

STOP_GRACE_S = 5.0  # after Ctrl-C, how long workers may take to finish their current frame
FORK_READY_S = 1.0  # how long the main process waits for its first forked worker to answer
DISCARD_JOIN_S = 5.0  # after an exception, how long the writer thread may take to notice


# Imported once in the fork server, so no worker pays for them on its first frame (~0.1 s each:
# rosbags builds its ROS 2 store from the older distributions' modules, and measure() pulls in
# numpy.ma). A module missing here is only imported later, never an error.
WORKER_PRELOAD = ("uvs_cli.pipeline", "rosbags.typesys.stores.ros2_humble",
                  "rosbags.typesys.stores.ros1_noetic", "rosbags.serde.primitives", "numpy.ma")


def _mp_context(family: str | None = None, warmed: bool = False):
    """The workers' start method: see uvs_cli.workers (fork when fork_is_safe, else the fork
    server, one BLAS thread, importing WORKER_PRELOAD once for them all). Forked workers get
    what the main process has imported: unless it has decoded and measured a frame already
    (``warmed``: what that needed is what the workers need), the modules of WORKER_PRELOAD that
    a log of ``family`` needs are imported here first, once, instead of in every worker on its
    first frame."""
    if not fork_is_safe():
        return forkserver_context(WORKER_PRELOAD)
    import importlib

    skip = {"ros1": "ros2_humble", "ros2": "ros1_noetic"}.get(family or "", "")
    for name in () if warmed else WORKER_PRELOAD:
        if not skip or not name.endswith(skip):
            try:
                importlib.import_module(name)
            except ImportError:
                pass
    # Objects that exist now are shared with the workers page by page; the cyclic collector
    # would otherwise visit (and so write, and so copy) every one of them in each process
    gc.freeze()
    return fork_context()


@contextmanager
def _worker_pool(jobs: int, target_path: Path, family: str | None = None, warmed: bool = False
                 ) -> Iterator[tuple[ProcessPoolExecutor, "_WarmUp"]]:
    """A process pool that stops promptly on any exception (Ctrl-C and SIGTERM included):
    queued work is cancelled and the frames already handed to a worker (at most two each) are
    finished. Only a worker still busy STOP_GRACE_S later is killed (stop_pool): one killed while
    sending its result leaves half a message in the result pipe, and the executor's manager
    thread then blocks a normal interpreter exit forever.
    A worker that dies (or fails to start) surfaces as BrokenProcessPool instead of a hang."""
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=_mp_context(family, warmed),
                               initializer=_worker_init, initargs=(str(target_path),))
    warm = _WarmUp(pool, jobs)
    watch_pool(pool)  # after the warm-up's first submit: a fork pool has forked its workers
    try:
        yield pool, warm
    except BaseException as exc:
        warm.join(STOP_GRACE_S)  # its submit() may still be starting workers stop_pool must see
        codes = stop_pool(pool, STOP_GRACE_S, interrupted=isinstance(exc, KeyboardInterrupt))
        if isinstance(exc, BrokenProcessPool):
            raise WorkerDied(codes) from None
        raise
    else:
        pool.shutdown(wait=True)
    finally:
        if pool._mp_context.get_start_method() == "fork":
            gc.unfreeze()  # what _mp_context froze for the forked workers is collectable again


@contextmanager
def _no_pool() -> Iterator[tuple[None, "_WarmUp"]]:
    """jobs=0: no workers. A warm-up that is never ready makes the main process detect every
    frame itself: the same function, so the same numbers (a batch task, or a Dask worker, whose
    processes may not start children of their own)."""
    yield None, _NeverReady()


class _NeverReady:
    ready = False


def _ping() -> None:
    """A no-op task: submitting it starts a worker (and the fork server) ahead of need."""


class _WarmUp:
    """Start the fork server and the workers in the background: their imports overlap with the
    main process opening the log and looking for the desired image. Until the first worker
    answers, the main process detects the first frames itself (same function, same numbers)
    rather than wait with a core idle."""

    def __init__(self, pool: ProcessPoolExecutor, jobs: int) -> None:
        self._pings: list = []
        self._ready = False
        if getattr(pool, "_mp_context", None) is not None and pool._mp_context.get_start_method() == "fork":
            # forked now, from this thread (a fork from another thread could copy a lock this
            # one holds): the first submit starts every worker, in milliseconds
            self._pings = [pool.submit(_ping) for _ in range(jobs)]
            self._thread = threading.Thread(target=lambda: None, name="uvs-pool-warm-up")
            self._thread.start()
            # a forked worker answers within milliseconds: wait for it, or the main process
            # takes the first segment itself and the workers idle through it (0.16-0.3 s)
            wait(self._pings, timeout=FORK_READY_S, return_when=FIRST_COMPLETED)
            return

        def run() -> None:
            try:
                for _ in range(jobs):
                    self._pings.append(pool.submit(_ping))
            except RuntimeError:  # the pool was shut down first (bad input found meanwhile)
                pass

        # Not a daemon: the executor's manager thread, started by the first submit(), inherits
        # this thread's daemon flag. A daemon manager frees the pool's queues as it dies, and
        # interpreter exit does not wait for that, so a semaphore could be unlinked but never
        # unregistered: the resource tracker's "leaked semaphore" warnings after a failed run.
        self._thread = threading.Thread(target=run, name="uvs-pool-warm-up", daemon=False)
        self._thread.start()

    def join(self, timeout: float) -> None:
        self._thread.join(timeout)

    @property
    def ready(self) -> bool:
        if not self._ready:
            self._ready = any(f.done() for f in list(self._pings))
        return self._ready


def _done(value: Any) -> Future:
    f: Future = Future()
    f.set_result(value)
    return f


class _WriterThread:
    """OutputWriter calls run in one thread, in call order, so the chunk compression (zstd/lz4
    release the GIL) and message encoding overlap with the servo loop instead of adding to it.
    What may wait is bounded, however long the log: at most ``heavy`` copies of input messages
    (a raw image each) and ``light`` other calls (the derived messages, a few kB each). The
    derived messages get their own, larger bound so that the servo loop never stops for the
    writer while the writer copies the input or syncs the file: it would stop handing out work
    to the workers meanwhile."""

    def __init__(self, writer: OutputWriter, heavy: int = 16, light: int = 4096) -> None:
        self._w = writer
        self._q: queue.Queue = queue.Queue()
        self._room = {True: threading.BoundedSemaphore(heavy), False: threading.BoundedSemaphore(light)}
        self._error: BaseException | None = None
        self._discard = False
        self._thread = threading.Thread(target=self._run, name="uvs-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                # polled, not a bare get(): a Ctrl-C landing inside the main thread's put() can
                # lose the wake-up, and then a blocking get() never returns (caught in a stack
                # dump: main joining this thread, this thread waiting on an empty-looking queue)
                item = self._q.get(timeout=0.1)
            except queue.Empty:
                if self._discard:
                    return
                continue
            if item is None:
                return
            fn, args, heavy = item
            self._room[heavy].release()
            if self._error is not None or self._discard:
                continue
            try:
                fn(*args)
                self._w.sync_some()     # put the file on disk as it grows (OutputWriter)
            except BaseException as ex:  # noqa: BLE001 - re-raised in the main thread
                self._error = ex

    def _call(self, fn: Callable, *args: Any, heavy: bool = False) -> None:
        room = self._room[heavy]
        while True:
            if self._error is not None:
                raise self._error
            # polled, as in _run: the writer may fail (and stop taking calls) meanwhile
            if room.acquire(timeout=0.1):
                break
        self._q.put((fn, args, heavy))

    def copy(self, raw: RawMessage) -> None:
        self._call(self._w.copy, raw, heavy=True)

    def call(self, fn: Callable, *args: Any) -> None:
        """Any call on the writer, in order with the others (the input copied as it is)."""
        self._call(fn, *args)

    def write_cmd(self, *args: Any) -> None:
        self._call(self._w.write_cmd, *args)

    def write_state(self, *args: Any) -> None:
        self._call(self._w.write_state, *args)

    def write_annotations(self, *args: Any) -> None:
        self._call(self._w.write_annotations, *args)

    def write_quality(self, *args: Any) -> None:
        self._call(self._w.write_quality, *args)

    def finish(self, discard: bool = False) -> None:
        """Wait until every queued call ran (or, with ``discard``, drop what is left)."""
        self._discard = discard
        if discard:  # after an exception: never wait on the writer
            self._q.put_nowait(None)
            self._thread.join(DISCARD_JOIN_S)
            return
        self._q.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error


@contextmanager
def _writer_thread(writer: OutputWriter) -> Iterator[_WriterThread]:
    wt = _WriterThread(writer)
    try:
        yield wt
    except BaseException:
        wt.finish(discard=True)  # before OutputWriter deletes the file under the thread
        raise
    wt.finish()


def _frame_count(reader: Any, topic: str) -> int | None:
    try:
        for info in reader.topics():
            if info.topic == topic:
                n = getattr(info, "count", None)
                return int(n) if n else None
    except Exception:  # noqa: BLE001 - the count only feeds the progress bar
        return None
    return None


class _Servo:
    """The sequential half: tracker → measure → controller → derived channels, in frame order."""

    def __init__(self, cfg: Any, target: Any, des_corners: Any, estimator: str,
                 writer: Any, metadata: dict) -> None:
        self.target, self.des, self.estimator = target, des_corners, estimator
        self.tracker = Tracker(target, max_track_frames=cfg.max_track_frames)
        self.rbar_filter = filter_for(estimator)  # causal (past frames only), or None
        self.ctrl = Controller(cfg.controller_config())
        self.writer, self.metadata = writer, metadata
        self.n_families = len(target.families)
        self.trace = _Trace()
        self.reused = 0
        self.points_kind = getattr(target, "kind", "charuco") == "points"
        self._held: set[int] | None = None          # points held in the previous frame
        self._last_xy: dict[int, np.ndarray] = {}  # last position of every point seen
        self._untouched: deque = deque(maxlen=8)  # did the tracker leave detections as they were?

    @property
    def speculate(self) -> bool:
        """Worth measuring in the workers: the tracker lately kept the detected corners as they
        were (a points target, which only tracking fills, never does: no wasted work there)."""
        return len(self._untouched) < self._untouched.maxlen or any(self._untouched)

    def _control(self, vr: Any, t: float) -> tuple[Any, Any]:
        """The causal R̄ filter (when the estimator has one), then one controller step on the
        measurement, or on its status when it is not ok."""
        if self.rbar_filter is not None:
            vr = self.rbar_filter.update(vr, t)
        if vr.status == "ok":
            m = Measurement(rbar=vr.rbar, alpha=vr.alpha, points=vr.points, points_des=vr.points_des)
            return vr, self.ctrl.step(m, t, "ok")
        return vr, self.ctrl.step(None, t, vr.status)

    def frame(self, log_time_ns: int, det: _Detected) -> None:
        stamp_ns = int(det.stamp_ns)  # frame_of already falls back to log time
        t = stamp_ns * 1e-9
        vr = corners = None
        if getattr(det, "final", False) and det.vision is not None:
            corners, vr = det.corners, det.vision  # tracked and measured already (segments)
            vr, out = self._control(vr, t)
        elif det.gray is None:
            out = self.ctrl.step(None, t, det.status)
        else:
            corners = self.tracker.update(det.gray, det.corners)
            untouched = same_value(corners, det.corners)
            self._untouched.append(untouched)
            if det.vision is not None and untouched:
                vr = det.vision  # what measure() gives on these very corners
                self.reused += 1
            else:
                vr = measure(self.target, corners, self.des, estimator=self.estimator)
            vr, out = self._control(vr, t)
        reason = "" if out.valid else (explain(self.target, corners, vr) if vr is not None
                                       else getattr(det, "reason", ""))
        trivial = self._is_desired(corners)
        decoded = det.gray is not None or (getattr(det, "final", False) and det.vision is not None)
        self.trace.add(t, out, reason, log_time_ns, decoded, trivial)
        marks = None
        states = None
        if self.points_kind and corners is not None:
            states = point_states(self.target, corners, self._held)
            held = present(corners)
            b = corners.boards[0] if corners.boards else None
            if b is not None:
                for i, xy in zip(np.asarray(b.ids, int).tolist(), np.asarray(b.xy, float)):
                    self._last_xy[i] = xy
            marks = [(self._last_xy.get(i), n, st, why) for i, (n, st, why) in enumerate(states)]
            self._held = held
        w = self.writer
        w.write_cmd(stamp_ns, log_time_ns, det.frame_id, out.v, out.omega)
        w.write_state(stamp_ns, log_time_ns, det.frame_id,
                      servo_state(stamp_ns, det.frame_id, out, vr, self.n_families), self.metadata)
        w.write_quality(log_time_ns, quality_status(out, vr, reason, self.metadata.get("estimator", ""),
                                                    states, trivial))
        size = getattr(det, "size", None) if det.gray is None else (det.gray.shape[1], det.gray.shape[0])
        e_norm = float(np.linalg.norm(out.e)) if out.valid else None
        w.write_annotations(stamp_ns, log_time_ns,
                            annotations(stamp_ns, vr, size, out.status, e_norm, corners, marks))

    def _is_desired(self, corners: Any) -> bool:
        """Is this frame the desired image itself (its corners are exactly the desired ones:
        desired first / last / <seconds>, or an image file that is a frame of the log)? Its
        error is zero by construction, which says nothing about convergence."""
        return corners is not None and same_value(corners, self.des)


def replay(opts: ReplayOptions, on_progress: Callable[[int, int | None], None] | None = None) -> ReplaySummary:
    """Run the servo loop over every frame of ``opts.log`` and write OUT (SPEC §6–7).

    Raises UvsError on bad input (exit 2). KeyboardInterrupt propagates after the workers are
    terminated and the temporary output is deleted.
    """
    t_start = time.perf_counter()
    cfg = opts.config
    log = Path(opts.log)
    fmt = output_format(opts.out, opts.out_format)
    out = Path(opts.out) if opts.out is not None else default_out_path(log, fmt)
    _check_out_path(log, out, fmt, opts.force)
    estimator = opts.estimator or cfg.estimator
    inline = opts.jobs == 0  # uvs batch: one log per process already, a pool would only add
    jobs = 1 if inline else capped_jobs(opts.jobs)[0]
    window = 2 * jobs + 2  # enough to keep every worker busy while the main process catches up
    # Bad input is found here, in the main process, before any worker starts: a worker's failing
    # initializer prints its own traceback, one per worker, above the one-line message.
    target = cfg.load_target()
    reader = open_log(log)
    topic = reader.choose_topic(cfg.topic)
    check_family(out, fmt, reader.family)
    # Forked workers inherit what the main process has warmed up (the log's type store and
    # decoder, the detectors, numpy's lazily imported modules, the desired image's features):
    # the desired image is found first, with one OpenCV thread so that the fork stays safe
    # (OpenCV's own pool would make it unsafe). Workers from the fork server start slowly, so
    # they are started first, to overlap with this.
    early = not inline and getattr(target, "kind", "charuco") != "points" and fork_is_safe()
    with _opencv_threads(1 if early else None):
        found = _find_desired(reader, topic, target, cfg, log, estimator, opts) if early else None
        with (_no_pool() if inline else _worker_pool(jobs, cfg.target, reader.family, early)) as (pool, warm):
            if found is None:
                found = _find_desired(reader, topic, target, cfg, log, estimator, opts)
            return _replay_loop(opts, cfg, reader, topic, out, fmt, estimator, jobs, window, pool,
                                warm, found, on_progress, t_start)


@contextmanager
def _opencv_threads(n: int | None) -> Iterator[None]:
    """OpenCV limited to ``n`` threads inside the block (None: left as it is)."""
    if n is None:
        yield
        return
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


@dataclass(frozen=True)
class _Desired:
    target: Any          # for a points target, seeded for tracking from the first frame
    gray: Any            # the grey desired image (None for a points target)
    corners: Any
    what: str


def _find_desired(reader: Any, topic: str, target: Any, cfg: Any, log: Path, estimator: str,
                  opts: ReplayOptions) -> _Desired:
    """The desired image and its corners, checked: UvsError (exit 2) when it does not show the
    target well enough to measure, or when the estimator's name is unknown."""
    des_gray = None
    if getattr(target, "kind", "charuco") == "points":
        target, des_corners, des_what = _desired_points(reader, topic, cfg.desired, target, cfg, log)
    else:
        des_gray, des_corners, des_what = _desired_gray(reader, topic, cfg.desired, target, log)
    try:
        check = measure(target, des_corners, des_corners, estimator=estimator)
    except ValueError as ex:  # an unknown estimator name: the command line's, else the config's
        where = "--estimator" if opts.estimator else f"{cfg.path}: estimator"
        raise UvsError(f"{where}: {ex}") from None
    if check.status != "ok":
        # a wrong dictionary or marker ids say more than which corners are missing; an image
        # with no marker at all gets both
        which = explain(target, des_corners, check)
        cause = explain_missing_target(target, des_gray) if des_gray is not None else NOT_FULLY_VISIBLE
        if cause == NOT_FULLY_VISIBLE:
            why = which or cause
        elif cause.startswith(NO_MARKER_AT_ALL) and which:
            why = f"{which}; {cause}"
        else:
            why = cause
        raise UvsError(f"{log}: desired image ({des_what}): {check.status}: {why}")
    return _Desired(target, des_gray, des_corners, des_what)


def _replay_loop(opts: ReplayOptions, cfg: Any, reader: Any, topic: str, out: Path, fmt: str,
                 estimator: str, jobs: int, window: int, pool: Any, warm: Any, found: _Desired,
                 on_progress: Callable[[int, int | None], None] | None,
                 t_start: float) -> ReplaySummary:
    """Every frame through the servo loop, and OUT written (inside the worker pool)."""
    log = Path(opts.log)
    total = _frame_count(reader, topic)
    target, des_gray, des_corners, des_what = found.target, found.gray, found.corners, found.what
    metadata = {"estimator": _estimator_ran(target, estimator), "config_sha256": cfg.sha256,
                "target_sha256": getattr(target, "sha256", ""), "uvs_version": __version__,
                "desired": des_what, "topic": topic}
    with output_log(out, fmt, opts.force) as (mcap_out, notes), \
            OutputWriter(mcap_out, reader.family, compression=opts.compression, log=log,
                         shown_as=out) as ow, \
            _writer_thread(ow) as writer:
        servo = _Servo(cfg, target, des_corners, estimator, writer, metadata)
        pending: deque = deque()
        done = 0

        def progressed() -> None:
            nonlocal done
            done += 1
            if on_progress is not None:
                on_progress(done, total)

        segmented = replay_segments(reader, log, topic, ow, writer, servo, pool, lambda: warm.ready,
                                    target, des_corners, estimator, cfg, opts.compression, jobs,
                                    progressed, opts.track, des_gray)

        def finish_one() -> None:
            nonlocal done
            log_time_ns, res = pending.popleft()
            servo.frame(log_time_ns, res.result())
            done += 1
            if on_progress is not None:
                on_progress(done, total)

        for raw in (() if segmented is not None else reader.iter_raw()):
            writer.copy(raw)
            if raw.topic == topic:
                guess = des_corners if servo.speculate else None
                if warm.ready:
                    job = pool.submit(_safe_decode_detect, raw, guess, estimator)
                else:
                    job = _done(decode_detect(target, raw, guess, estimator))
                pending.append((int(raw.log_time), job))
                if len(pending) >= window:
                    finish_one()
        while pending:
            finish_one()
    return _summary(out, servo.trace, cfg, time.perf_counter() - t_start,
                    list(reader.warnings) + notes, opts.min_valid)


def _summary(out: Path, tr: _Trace, cfg: Any, seconds: float, warnings: list[str],
             min_valid: float = 0.5) -> ReplaySummary:
    """The run's outcome (SPEC §6): frames, invalid frames by status (with the first reason of
    each), convergence and the final ‖e‖, ‖q̄_v‖ over the valid frames other than the desired
    image itself (whose error is zero by construction), and the --min-valid verdict."""
    t = np.asarray(tr.t, float)
    valid = np.asarray(tr.valid, bool)
    trivial = np.asarray(tr.trivial, bool) if len(tr.trivial) == t.size else np.zeros(t.size, bool)
    e_n, q_n = np.asarray(tr.e_norm, float), np.asarray(tr.qv_norm, float)
    evidence = valid & ~trivial
    conv = cfg.convergence
    ttc = convergence_time(t, evidence, e_n, q_n, conv.e, conv.qv) if t.size else None
    last = np.flatnonzero(evidence)
    desired = int(np.flatnonzero(trivial)[0]) if trivial.any() else None
    if tr.gaps:
        warnings.append(f"{tr.gaps} frame(s) more than max_gap after the previous frame: "
                        f"φ̂ update skipped there")
    if desired is not None:
        warnings.append(f"the desired image is frame {desired + 1} of this log: that frame is at "
                        f"the goal trivially (e = 0, q̄_v = 0), so convergence and the final "
                        f"‖e‖, ‖q̄_v‖ are taken over the other frames")
    n = int(t.size)
    n_valid = int(valid.sum())
    frac = n_valid / n if n else 0.0
    ok = n_valid > 0 and frac >= min_valid
    if n == 0:
        verdict = "the log has no frame on the image topic"
    elif n_valid == 0:
        top = max(tr.status.items(), key=lambda kv: kv[1])[0] if tr.status else "no_target"
        why = tr.reasons.get(top, "")
        verdict = (f"no frame gave a valid measurement (mostly {top}" + (f": {why}" if why else "")
                   + ")")
    elif not ok:
        parts = ", ".join(f"{k} {v}" for k, v in sorted(tr.status.items(), key=lambda kv: -kv[1]))
        verdict = (f"only {n_valid} of {n} frames ({100 * frac:.0f} %) were valid, fewer than "
                   f"--min-valid {min_valid:g}; invalid: {parts}")
    else:
        verdict = "ok"
    if verdict != "ok":
        warnings.append(verdict)
    return ReplaySummary(
        out=out, frames=n, valid=n_valid, invalid_by_status=dict(tr.status),
        time_to_convergence=ttc,
        final_e_norm=float(e_n[last[-1]]) if last.size else None,
        final_qv_norm=float(q_n[last[-1]]) if last.size else None,
        seconds=seconds, fps=(t.size / seconds) if seconds > 0 else 0.0, warnings=warnings,
        valid_fraction=float(frac), min_valid=float(min_valid), min_valid_ok=bool(ok),
        verdict=verdict, converged=ttc is not None and ok, desired_frame=desired,
        reasons=dict(tr.reasons))
