"""The replay's vision in segments: runs of KEYFRAME_EVERY consecutive frames, each tracked and
measured from its own first frame (vision.frontend) by one process.

Why segments: tracking makes frames depend on the frame before, so frames can no longer go to
workers one by one. A segment depends on nothing outside itself (its first frame is detected,
nothing is carried into it), so segments run in any process and any order and give the same
numbers: the output does not depend on --jobs or on the machine's timing.

Who does what. Each worker reads its segment's frames itself, from the input file, when the
MCAP's index says where they are (logs.mcap_index.locate): the main process sends it a few
numbers per frame, never the pixels. For other logs the main process reads the frames and sends
them. A worker decodes, tracks (detecting when a check fails), measures, and sends back corners
and the VisionResult of each frame: a few kB. The main process runs the causal parts (the R̄
filter, the controller) and the output in frame order, and takes segments itself whenever the
pool is still starting or already holds ``per_worker`` segments for each worker, so neither
core waits while work is queued.
"""

from __future__ import annotations

import os
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from uvs_cli.logs.mcap_index import Located, read_located
from uvs_cli.logs.reader import RawMessage, frame_of
from uvs_cli.vision.detect import to_gray
from uvs_cli.vision.estimators import measure_many
from uvs_cli.vision.frontend import KEYFRAME_EVERY, Counts, TrackingFrontend
from uvs_cli.vision.target import load_target

TRACK_ENV = "UVS_TRACK"  # "0": detect every frame (the detect-then-fill-in replay)


def tracking_enabled(option: bool | None = None) -> bool:
    """Track-then-verify on? The option when given, else UVS_TRACK (default on)."""
    if option is not None:
        return bool(option)
    return os.environ.get(TRACK_ENV, "1").strip().lower() not in ("0", "false", "no", "off")


@dataclass
class Seen:
    """One frame as a segment saw it: what the sequential side needs, final (no pixels)."""
    stamp_ns: int
    frame_id: str
    log_time: int
    status: str                  # "ok", or why the image is bad ("skipped": in a damaged chunk)
    reason: str
    corners: Any = None          # FrameCorners the frontend gave
    vision: Any = None           # measure() of exactly those corners
    size: tuple[int, int] | None = None
    final: bool = True           # the sequential side neither tracks nor measures again
    gray: None = None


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
    channels: dict
    target_path: str
    des: Any
    estimator: str
    max_track_frames: int
    validate_crc: bool = True
    des_key: tuple | None = None  # image_key of the desired image, when it is one of the log's


def image_key(gray: Any) -> tuple:
    """A grey image's shape and CRC-32 (~20 µs for 800×600): a frame with the desired image's key
    is detected, not tracked, so it gets the desired corners exactly and e = 0 there. (A CRC
    collision would only cost one detection.)"""
    import numpy as np

    from uvs_cli.logs.crc import crc32

    g = np.ascontiguousarray(gray)
    return (g.shape, crc32(memoryview(g).cast("B")))


_TARGETS: dict[str, Any] = {}


def _target(path: str) -> Any:
    if path not in _TARGETS:
        _TARGETS[path] = load_target(Path(path))
    return _TARGETS[path]


def run_segment(job: Job, seg: Segment, target: Any = None) -> tuple[list[Seen], Counts, dict]:
    """Decode, track and measure one segment's frames (in a worker, or in the main process
    with its own ``target``). Also returns the chunks whose CRC it checked (offset -> '' or why
    damaged), so the copy of the input need not read them again."""
    import cv2

    target = target if target is not None else _target(job.target_path)
    checked: dict[int, str] = {}
    if seg.locs:
        pairs = read_located(Path(job.path), list(seg.locs), job.channels, job.validate_crc, checked)
    else:
        pairs = [(raw, "") for raw in seg.raws]
    fe = TrackingFrontend(target, job.max_track_frames)
    out: list[Seen] = []

    def lead_in(gray: Any) -> Any:
        """The first frame's corners carried from the frame before the segment, when detection
        found nothing in the first frame (a blurred frame on a segment boundary): as a
        frame-by-frame replay would carry them, since tracking is what such a frame needs."""
        nonlocal fe
        lead = seg.lead_raw
        if seg.lead_loc is not None:
            lead = read_located(Path(job.path), [seg.lead_loc], job.channels, job.validate_crc)[0][0]
        fr0 = frame_of(lead, decode=True) if lead is not None else None
        if fr0 is None or fr0.image is None:
            return None
        fe2 = TrackingFrontend(target, job.max_track_frames)
        if fe2.update(to_gray(fr0.image)).n_corners == 0:
            return None
        fe = fe2
        return fe.update(gray)

    for k, (raw, why) in enumerate(pairs):
        if raw is None:  # its chunk is damaged: the copy leaves it out, and so does the replay
            out.append(Seen(0, "", seg.locs[k].log_time, "skipped", why))
            continue
        fr = frame_of(raw, decode=True)
        lt = int(raw.log_time)
        if fr.image is None:
            out.append(Seen(fr.stamp_ns, fr.frame_id, lt, fr.status or "bad_image", fr.reason))
            continue
        try:
            gray = to_gray(fr.image)
            desired = job.des_key is not None and image_key(gray) == job.des_key
            corners = fe.update(gray, detect=desired)
            if k == 0 and not desired and corners.n_corners == 0:
                corners = lead_in(gray) or corners
        except cv2.error as ex:
            reason = f"OpenCV: {str(ex).strip().splitlines()[-1]}"
            out.append(Seen(fr.stamp_ns, fr.frame_id, lt, "bad_image", reason))
            continue
        out.append(Seen(fr.stamp_ns, fr.frame_id, lt, "ok", "", corners, None,
                        (int(gray.shape[1]), int(gray.shape[0]))))
    # the segment's frames measured together: the same numbers as one by one, for less work
    seen = [s for s in out if s.status == "ok"]
    for s, vr in zip(seen, measure_many(target, [s.corners for s in seen], job.des, job.estimator)):
        s.vision = vr
    return out, fe.counts, checked


def segments_of_locs(locs: list[Located], every: int = KEYFRAME_EVERY) -> Iterator[Segment]:
    for i in range(0, len(locs), every):
        yield Segment(i // every, locs=tuple(locs[i:i + every]), lead_loc=locs[i - 1] if i else None)


def segments_of_raws(raws: Iterable[RawMessage], topic: str, copy: Callable[[RawMessage], None],
                     every: int = KEYFRAME_EVERY) -> Iterator[Segment]:
    """Segments of the frames on ``topic`` while every message is handed to ``copy`` as read."""
    batch: list[RawMessage] = []
    lead: RawMessage | None = None
    k = 0
    for raw in raws:
        copy(raw)
        if raw.topic == topic:
            batch.append(raw)
            if len(batch) == every:
                yield Segment(k, raws=tuple(batch), lead_raw=lead)
                batch, k, lead = [], k + 1, batch[-1]
    if batch:
        yield Segment(k, raws=tuple(batch), lead_raw=lead)


def _done(value: Any) -> Future:
    f: Future = Future()
    f.set_result(value)
    return f


def run_all(segments: Iterable[Segment], job: Job, target: Any, pool: Any, ready: Callable[[], bool],
            consume: Callable[[Seen, Segment], None], jobs: int, per_worker: int = 2,
            on_segment: Callable[[Segment, dict], None] | None = None) -> Counts:
    """Every segment through the pool or the main process, results consumed in frame order.

    A segment goes to the pool when it is up and holds fewer than ``per_worker`` segments a
    worker; otherwise the main process runs it at once (at start-up, while the workers are
    still starting, and whenever the pool has enough queued). Done results are consumed between
    segments; at most ``jobs * per_worker + 1`` segments are held, so memory does not grow
    with the log."""
    pending: deque = deque()  # (segment, future, in pool?)
    counts = Counts()

    def drain(block: bool) -> None:
        while pending and (block or pending[0][1].done()):
            seg, fut, _ = pending.popleft()
            seen, c, checked = fut.result()
            counts.add(c)
            if on_segment is not None:
                on_segment(seg, checked)
            for s in seen:
                consume(s, seg)

    for seg in segments:
        in_pool = sum(1 for _, f, p in pending if p and not f.done())
        if ready() and in_pool < jobs * per_worker:
            pending.append((seg, pool.submit(run_segment, job, seg), True))
        else:
            pending.append((seg, _done(run_segment(job, seg, target)), False))
        drain(block=False)
        while len(pending) > jobs * per_worker + 1:
            drain_one = pending[0]
            drain_one[1].result()
            drain(block=False)
    drain(block=True)
    return counts


def replay_segments(reader: Any, log: Path, topic: str, ow: Any, writer: Any, servo: Any, pool: Any,
                    ready: Callable[[], bool], target: Any, des: Any, estimator: str, cfg: Any,
                    compression: str, jobs: int, progress: Callable[[], None],
                    track: bool | None = None, des_gray: Any = None) -> Counts | None:
    """The whole replay loop in segments: copy, vision, servo, output. None (nothing done) when
    tracking is off or the target has nothing to detect (a points target is tracked anyway);
    the caller then runs the frame-by-frame loop.

    ``compression`` "auto" copies an intact MCAP's chunks as they are (logs.passthrough), in
    step with the frames, so OUT stays in log-time order chunk by chunk; any other value, or a
    log that does not qualify, copies message by message through the writer."""
    from uvs_cli.logs import passthrough
    from uvs_cli.logs.mcap_index import channel_records, locate

    if not tracking_enabled(track) or getattr(target, "kind", "charuco") == "points":
        return None
    key = image_key(des_gray) if des_gray is not None else None
    src = reader._source
    paths = getattr(src, "paths", None) or []
    locs = plan = None
    if len(paths) == 1:
        summary = src.summary(paths[0])
        locs = locate(paths[0], summary, topic) if summary is not None else None
        if locs is not None and compression == "auto":
            plan = passthrough.plan(paths[0], summary, getattr(ow, "_writer", None))
    if plan is not None:
        channels = channel_records(summary, {loc.channel_id for loc in locs})
        job = Job(str(paths[0]), channels, str(cfg.target), des, estimator, cfg.max_track_frames,
                  getattr(src, "validate_crcs", True), key)
        writer.call(ow.copy_as_is, plan, reader._warn)
        segs: Iterable[Segment] = segments_of_locs(locs)
    else:
        job = Job("", {}, str(cfg.target), des, estimator, cfg.max_track_frames, des_key=key)
        segs = segments_of_raws(reader.iter_raw(), topic, writer.copy)

    def on_segment(seg: Segment, checked: dict) -> None:
        """Before a segment's output: the input copied up to the end of its last chunk."""
        if plan is not None and seg.locs:
            last = seg.locs[-1]
            writer.call(ow.note_checked, checked)
            writer.call(ow.splice_until, last.chunk_offset + last.chunk_length)

    def consume(seen: Seen, seg: Segment) -> None:
        if seen.status == "skipped":
            return
        servo.frame(seen.log_time, seen)
        progress()

    return run_all(segs, job, target, pool, ready, consume, jobs, on_segment=on_segment)
