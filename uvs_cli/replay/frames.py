"""The replay's worker side: decode an image message, detect or track its corners, measure.

Two ways, both giving :class:`~uvs_cli.replay.step.FrameInput` for the sequential step:

- frame by frame (:func:`decode_detect`): one frame per task, its corners detected; the step
  carries corners from the previous frame into them itself. With ``des``, the worker also
  measures the detected corners, which the step reuses whenever tracking leaves them as they
  were (most frames), so the costly reconstruction runs in parallel without changing a number.
- in segments (:func:`run_segment`): consecutive frames (replay.tracking.starts_segment) tracked and measured from
  the segment's own first frame (replay.tracking). A segment depends on nothing outside itself,
  so segments run in any process and any order and give the same numbers: the output does not
  depend on --jobs or on the machine's timing. Each worker reads its segment's frames itself,
  from the input file, when the MCAP's index says where they are (logs.mcap_index.locate): the
  main process sends it a few numbers per frame, never the pixels. For other logs the main
  process reads the frames and sends them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, ContextManager, Iterable, Iterator

import numpy as np

from uvs_cli.errors import opencv_reason
from uvs_cli.logs.mcap_index import Located, read_located
from uvs_cli.logs.mcap_chunks import RawMessage
from uvs_cli.logs.reader import frame_of
from uvs_cli.replay.step import FrameInput
from uvs_cli.status import Status
from uvs_cli.replay.tracking import ImageKey, SegmentFrontend, other_size, segment_starts, starts_segment
from uvs_cli.vision.detect import detect_corners, to_gray
from uvs_cli.vision.camera import camera_view, measure_many_with_camera
from uvs_cli.vision.estimators import measure, measure_many
from uvs_cli.vision.features import board_homographies
from uvs_cli.vision.frontend import Counts
from uvs_cli.vision.target import load_target

if TYPE_CHECKING:
    from uvs_cli.replay.execution import WarmUp

__all__ = ["decode_detect", "detect_in_worker", "run_segment", "run_segments", "measure_segment", "Segment", "Job", "frame_pool",
           "segments_of_locs", "segments_of_raws", "tracking_enabled", "TRACK_ENV", "WORKER_PRELOAD"]

TRACK_ENV = "UVS_TRACK"  # "0": detect every frame (the detect-then-fill-in replay)

# Imported once in the fork server, so no worker pays for them on its first frame (~0.1 s each:
# rosbags builds its ROS 2 store from the older distributions' modules). A module missing here
# is only imported later, never an error.
WORKER_PRELOAD = ("uvs_cli.replay.frames", "rosbags.typesys.stores.ros2_humble",
                  "rosbags.typesys.stores.ros1_noetic", "rosbags.serde.primitives")


def tracking_enabled(option: bool | None = None) -> bool:
    """Track-then-verify on? The option when given, else UVS_TRACK (default on)."""
    if option is not None:
        return bool(option)
    return os.environ.get(TRACK_ENV, "1").strip().lower() not in ("0", "false", "no", "off")


# ---------------------------------------------------------------- the worker processes

_TARGETS: dict[str, Any] = {}


def _target(path: str) -> Any:
    """The target of ``path``, loaded once per process."""
    if path not in _TARGETS:
        _TARGETS[path] = load_target(Path(path))
    return _TARGETS[path]


# The workers' niceness above the main process's. The main process's own work is a chain the
# workers' results wait on (the causal camera estimate's refits, the servo loop): with -j N on
# N cores it shares a core with a worker. At +5, on bench_replay's 90-frame 7×5 log, 3 runs each:
# the refits took 157–178 ms against 185–209, the first to the last frame 0.47–0.61 s against
# 0.60–0.65. The workers still get every cycle the main process leaves.
WORKER_NICE = 5


def worker_init(target_path: str) -> None:
    """Each worker loads the target once (signals, parent watch, threads: workers), and yields
    to the main process (WORKER_NICE)."""
    from uvs_cli.workers import worker_started

    worker_started()
    os.nice(WORKER_NICE)
    _TARGETS.clear()
    _TARGETS[""] = _target(target_path)


def frame_pool(jobs: int, target_path: Path, family: str | None = None, warmed: bool = False
               ) -> ContextManager[tuple[Any, "WarmUp"]]:
    """The replay's pool of ``jobs`` workers, each with the target of ``target_path`` loaded."""
    from uvs_cli.replay import execution

    return execution.worker_pool(jobs, worker_init, (str(target_path),), WORKER_PRELOAD, family, warmed)


def detect_in_worker(raw: RawMessage, des: Any = None, estimator: str = "best") -> FrameInput:
    """:func:`decode_detect` with the worker's target (see worker_init)."""
    return decode_detect(_TARGETS[""], raw, des, estimator)


def decode_detect(target: Any, raw: RawMessage, des: Any = None,
                  estimator: str = "best") -> FrameInput:
    """Header, pixels and detected corners of one image message; with ``des``, also measure()
    of those corners (a guess the step reuses when tracking leaves them as they were). A frame
    OpenCV chokes on is a bad image of the log, not a crash of the run."""
    import cv2

    fr = frame_of(raw, decode=True, gray=True)
    lt = int(raw.log_time)
    if fr.image is None:
        return FrameInput(fr.stamp_ns, fr.frame_id, lt, Status(fr.status) if fr.status else Status.BAD_IMAGE, fr.reason)
    try:
        gray = to_gray(fr.image)
        corners = detect_corners(target, gray)
    except cv2.error as ex:
        reason = opencv_reason(ex)
        return FrameInput(fr.stamp_ns, fr.frame_id, lt, Status.BAD_IMAGE, reason)
    vision = None
    if des is not None:
        try:
            vision = measure(target, corners, des, estimator=estimator)
        except Exception:  # noqa: BLE001 - only a guess: the step measures for real
            vision = None
    return FrameInput(fr.stamp_ns, fr.frame_id, lt, size=(int(gray.shape[1]), int(gray.shape[0])),
                      gray=gray, corners=corners, vision=vision)


# ---------------------------------------------------------------- segments

@dataclass(frozen=True)
class Segment:
    """Frames of one segment: located in the input file, or the raw messages themselves; with
    the frame just before it (``lead_*``, None for the first segment), which is read only when
    the segment's first frame shows no target."""
    index: int
    locs: tuple[Located, ...] = ()
    raws: tuple[RawMessage, ...] = ()
    lead_loc: Located | None = None
    lead_raw: RawMessage | None = None


@dataclass(frozen=True)
class Job:
    """What every segment needs besides its frames (small, picklable)."""
    path: str
    channels: dict[int, Any]
    target_path: str
    des: Any
    estimator: str
    max_track_frames: int
    validate_crc: bool = True
    des_key: ImageKey | None = None  # image_key of the desired image, when it is one of the log's
    des_size: tuple[int, int] | None = None  # (w, h) of the desired image, when ``des`` is not given yet
    # how a segment's frames are measured: "estimator" (their measure_many), "camera" (with
    # ``camera``, when it is determined), "later" (not here: measure_segment, once the causal
    # camera estimate has reached them); ``views``: their camera_view too
    measure: str = "estimator"
    camera: Any = None
    views: bool = False


SegmentResult = tuple[list[FrameInput], Counts, dict[int, str]]


def _lead_gray(job: Job, seg: Segment) -> np.ndarray | None:
    """The grey frame just before ``seg``, or None (none, or it cannot be decoded)."""
    lead = seg.lead_raw
    if seg.lead_loc is not None:
        lead = read_located(Path(job.path), [seg.lead_loc], job.channels, job.validate_crc)[0][0]
    fr0 = frame_of(lead, decode=True, gray=True) if lead is not None else None
    if fr0 is None or fr0.image is None:
        return None
    return to_gray(fr0.image)


def run_segment(job: Job, seg: Segment, target: Any = None) -> SegmentResult:
    """Decode, track and measure one segment's frames (in a worker, or in the main process
    with its own ``target``). Also returns the chunks whose CRC it checked (offset -> '' or why
    damaged), so the copy of the input need not read them again."""
    return run_segments(job, (seg,), target)[0]


def run_segments(job: Job, segs: tuple[Segment, ...], target: Any = None) -> list[SegmentResult]:
    """run_segment of each of ``segs``, each tracked on its own, their frames measured in one
    call: the same numbers to the last bit (a frame's measurement does not depend on the frames
    batched with it), for less of the interpreter's work a frame. A measuring call has a fixed
    cost (the batched fits' iterations): with a settled camera, 60 frames at once took 3.6 ms a
    frame against 4.2 ms in twenties."""
    target = target if target is not None else _target(job.target_path)
    tracked = [_track_segment(job, seg, target) for seg in segs]
    if job.measure != "later":
        camera = job.camera if job.measure == "camera" and job.camera is not None and job.camera.determined else None
        where = [(s, i) for s, t in enumerate(tracked) for i in t[3]]
        homs = None if not job.views else [h for t in tracked for h in t[4]]
        vrs = _measure_together(target, job, [tracked[s][0][i].corners for s, i in where], camera, homs)
        for (s, i), vr in zip(where, vrs):
            out = tracked[s][0]
            out[i] = replace(out[i], vision=vr, camera_version=camera.version if camera is not None else 0,
                             homs=None)
    return [(out, counts, checked) for out, counts, checked, _, _ in tracked]


def _track_segment(job: Job, seg: Segment, target: Any
                   ) -> tuple[list[FrameInput], Counts, dict[int, str], list[int], list[Any]]:
    """One segment's frames decoded and tracked (with their camera views when ``job.views``):
    (frames, counts, chunks checked, the indices of the frames with corners, their board
    homographies when ``job.views``, else [])."""
    import cv2

    checked: dict[int, str] = {}
    if seg.locs:
        pairs = read_located(Path(job.path), list(seg.locs), job.channels, job.validate_crc, checked)
    else:
        pairs = [(raw, "") for raw in seg.raws]
    fe = SegmentFrontend(target, job.max_track_frames, job.des_key, lambda: _lead_gray(job, seg))
    out: list[FrameInput] = []
    for k, (raw, why) in enumerate(pairs):
        if raw is None:  # its chunk is damaged: the copy leaves it out, and so does the replay
            out.append(FrameInput(0, "", seg.locs[k].log_time, Status.SKIPPED, why))
            continue
        fr = frame_of(raw, decode=True, gray=True)
        lt = int(raw.log_time)
        if fr.image is None:
            out.append(FrameInput(fr.stamp_ns, fr.frame_id, lt, Status(fr.status) if fr.status else Status.BAD_IMAGE, fr.reason))
            continue
        # the desired image's size: a frame of another is refused here, before its camera view
        why = other_size((int(fr.image.shape[1]), int(fr.image.shape[0])), _des_size(job))
        if why:
            out.append(FrameInput(fr.stamp_ns, fr.frame_id, lt, Status.BAD_IMAGE, why))
            continue
        try:
            gray = to_gray(fr.image)
            corners = fe.update(gray, first=k == 0)
        except cv2.error as ex:
            reason = opencv_reason(ex)
            out.append(FrameInput(fr.stamp_ns, fr.frame_id, lt, Status.BAD_IMAGE, reason))
            continue
        out.append(FrameInput(fr.stamp_ns, fr.frame_id, lt, size=(int(gray.shape[1]), int(gray.shape[0])),
                              corners=corners))
    ok = [i for i, s in enumerate(out) if s.status == Status.OK]
    homs: list[Any] = []
    if job.views:   # the homographies once, for the views and the measurement alike
        nb = len(target.boards)
        flat = board_homographies([(target.boards[b], out[i].corners.boards[b]) for i in ok for b in range(nb)])
        homs = [flat[nb * j:nb * (j + 1)] for j in range(len(ok))]
        for i, h in zip(ok, homs):
            out[i] = replace(out[i], view=camera_view(target, out[i].corners, h), homs=h)
    return out, fe.counts, checked, ok, homs


def _des_size(job: Job) -> tuple[int, int] | None:
    """The desired image's (w, h): given, or its corners'."""
    return job.des_size if job.des_size is not None else getattr(job.des, "size", None)


def _measure_together(target: Any, job: Job, corners: list[Any], camera: Any, homs: Any = None) -> list[Any]:
    """Frames measured together (the same numbers as one by one, for less work): with
    ``camera`` (a determined CameraModel), or else by the job's estimator; ``homs``: their
    board homographies, when computed already."""
    if camera is not None:
        return measure_many_with_camera(target, corners, job.des, camera, homs=homs)
    return measure_many(target, corners, job.des, job.estimator, homs=homs)


def measure_segment(job: Job, groups: list[tuple[Any, list[Any], Any]], target: Any = None) -> list[list[Any]]:
    """The second step of a segment under a causal camera estimate (``job.measure`` "later"):
    each group of its frames' corners (with their board homographies, or None) measured
    together with its Â (None: by the estimator), once the estimate has reached them
    (ServoStep.advance_many, in frame order in the main process)."""
    target = target if target is not None else _target(job.target_path)
    return [_measure_together(target, job, corners, camera, homs) for camera, corners, homs in groups]


def segments_of_locs(locs: list[Located]) -> Iterator[Segment]:
    starts = segment_starts(len(locs)) + [len(locs)]
    for n, (i, j) in enumerate(zip(starts[:-1], starts[1:])):
        yield Segment(n, locs=tuple(locs[i:j]), lead_loc=locs[i - 1] if i else None)


def segments_of_raws(raws: Iterable[RawMessage], topic: str, copy: Callable[[RawMessage], None]
                     ) -> Iterator[Segment]:
    """Segments of the frames on ``topic`` while every message is handed to ``copy`` as read."""
    batch: list[RawMessage] = []
    lead: RawMessage | None = None
    k, frame = 0, 0
    for raw in raws:
        copy(raw)
        if raw.topic == topic:
            if batch and starts_segment(frame):
                yield Segment(k, raws=tuple(batch), lead_raw=lead)
                batch, k, lead = [], k + 1, batch[-1]
            batch.append(raw)
            frame += 1
    if batch:
        yield Segment(k, raws=tuple(batch), lead_raw=lead)
