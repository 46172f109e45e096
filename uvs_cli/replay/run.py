"""`uvs replay LOG -c CONFIG`: every frame of a log through the servo step, and OUT (SPEC §6–7).

The loop is ``for inp in frames: write(step.step(inp))``: a frame source (replay.frames, in
segments or frame by frame, through the worker pool of replay.execution) yields one
FrameInput per image in log order; the ServoStep (replay.step) turns it into commands; the
derived channels (replay.channels) follow each frame. Every input message is copied byte for
byte into OUT as it is read; a writer thread encodes and compresses. OUT is written through a
temporary file renamed at the very end (logs.OutputWriter), so an interrupted run — Ctrl-C
included, which also stops the workers — leaves no OUT.
"""

from __future__ import annotations

import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import partial
from itertools import islice
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

# numpy and OpenCV before uvs_cli.workers (replay.execution): workers counts the native threads
# that exist when it is imported, and forks only while no more have started
from uvs_cli.replay.frames import (Job, Segment, decode_detect, detect_in_worker, frame_pool, measure_segment,
                                   run_segments, segments_of_locs, segments_of_raws, tracking_enabled)
from uvs_cli.replay.step import FrameInput, Goal, ServoStep, estimator_label
from uvs_cli.replay.tracking import image_key, same_value, segment_starts
from uvs_cli.vision.target_kind import kind_of

from uvs_cli.errors import UvsError
from uvs_cli.version import __version__
from uvs_cli.logs.outputs import check_family, default_out, output_format, output_log, refuse_existing
from uvs_cli.logs.reader import open_log
from uvs_cli.logs.writer import OutputWriter, check_output_path, renaming_note
from uvs_cli.replay.calibration import subsample_stride, whole_log_camera
from uvs_cli.replay.channels import write_frame
from uvs_cli.replay.desired import check_estimator, find_desired
from uvs_cli.replay.execution import Task, WriterThread, no_pool, ordered_map, writer_thread
from uvs_cli.replay.summary import ReplaySummary, Trace, summarize
from uvs_cli.workers import capped_jobs, fork_is_safe

__all__ = ["ReplayOptions", "ReplaySummary", "replay", "default_out_path"]

Progress = Callable[[int, "int | None"], None]

PER_WORKER = 2          # segments queued for a worker at most, when they carry their pixels (a bag)
PER_WORKER_LOCATED = 8  # ... when they are located in the input: a few numbers a frame
GROUP_SEGMENTS = 3      # located segments in one task when a worker measures them too ...
TAIL_SEGMENTS = 2       # ... except over this many segments a worker at the end of the log
SPLIT_MIN_FRAMES = 5    # the log's last measuring task is shared by the workers, this many frames each at least


@dataclass
class ReplayOptions:
    log: Path
    config: Any  # uvs_cli.config.Config (not imported: config sits beside us, not below)
    out: Path | None = None  # default <stem>.uvs.mcap beside log
    jobs: int | None = None  # default os.cpu_count(); 0: no pool, every frame in this process
    compression: str = "auto"  # input chunks as they are where possible, else zstd; or zstd, lz4, none
    track: bool | None = None  # track-then-verify (replay.tracking); None: UVS_TRACK, default on
    estimator: str | None = None  # overrides config.estimator
    min_valid: float = 0.5  # SPEC §6: fewer valid frames than this share fails the run (exit 1)
    force: bool = False  # replace an existing OUT
    out_format: str | None = None  # mcap, rosbag1, rosbag2; default from OUT's name (logs.outputs)
    calibration: str | None = None  # causal, whole-log, per-frame; overrides config.calibration
    topic: str | None = None  # the image topic; overrides config.topic
    strict_bounds: bool = False  # a camera estimate outside the bounds fails the run (verdict)

    def __post_init__(self) -> None:
        if isinstance(self.config, (str, Path)):    # a config file's path: loaded, as ServoStep does
            from uvs_cli.config import load_config

            self.config = load_config(Path(self.config))
        # the command line's ranges, for a caller that builds the options itself
        if not 0.0 <= float(self.min_valid) <= 1.0:
            raise UvsError(f"min_valid: {self.min_valid:g} is not a share of the frames (0 to 1)")
        if self.jobs is not None and int(self.jobs) < 0:
            raise UvsError(f"jobs: {self.jobs} worker processes (0: none, every frame in this process)")


def default_out_path(log: Path, fmt: str = "mcap") -> Path:
    """`<LOG stem>.uvs.mcap` beside LOG; a ROS 2 bag directory gets it beside the directory."""
    return default_out(log, fmt)


@dataclass
class _Run:
    """What the frame sources share: the open log and output, the pool, the step."""
    opts: ReplayOptions
    reader: Any
    topic: str
    ow: OutputWriter
    writer: WriterThread
    pool: Any
    warm: Any
    jobs: int
    goal: Goal
    step: ServoStep


def replay(opts: ReplayOptions, on_progress: Progress | None = None) -> ReplaySummary:
    """Run the servo loop over every frame of ``opts.log`` and write OUT (SPEC §6–7).

    Raises UvsError on bad input (exit 2). KeyboardInterrupt propagates after the workers are
    terminated and the temporary output is deleted.
    """
    t_start = time.perf_counter()
    cfg = opts.config
    log = Path(opts.log)
    fmt = output_format(opts.out, opts.out_format)
    out = Path(opts.out) if opts.out is not None else default_out_path(log, fmt)
    check_output_path(out, log)  # before any work: OUT the input, inside it, a directory, ...
    estimator = opts.estimator or cfg.estimator
    # Bad input is found here, in the main process, before any worker starts: a worker's failing
    # initializer prints its own traceback, one per worker, above the one-line message. What the
    # user typed wrong is named before OUT's existence: rerunning with --force would not help.
    target = cfg.load_target()
    check_estimator(target, estimator, cfg, bool(opts.estimator))
    refuse_existing(out, fmt, opts.force)
    inline = opts.jobs == 0  # uvs batch: one log per process already, a pool would only add
    jobs = 1 if inline else capped_jobs(opts.jobs)[0]
    reader = open_log(log)
    named_by = "--topic" if opts.topic else (f"`topic:` in {cfg.path}" if cfg.topic else None)
    topic = reader.choose_topic(opts.topic or cfg.topic, named_by)
    check_family(out, fmt, reader.family)
    # Forked workers inherit what the main process has warmed up (the log's type store and
    # decoder, the detectors, numpy's lazily imported modules, the desired image's features):
    # the desired image is found first, with one OpenCV thread so that the fork stays safe
    # (OpenCV's own pool would make it unsafe). Workers from the fork server start slowly, so
    # they are started first, to overlap with this.
    early = not inline and kind_of(target).detected and fork_is_safe()
    find = partial(find_desired, reader, topic, target, cfg, log, estimator, bool(opts.estimator))
    # one OpenCV thread in the main process whenever there are workers (it tracks a points,
    # dots or faces target and writes): -j N then keeps N + 1 cores busy at most, not N plus
    # OpenCV's own pool of threads in the main process
    with _opencv_threads(1 if early or not inline else None):
        goal = find() if early else None
        pool_cm = no_pool() if inline else frame_pool(jobs, cfg.target, reader.family, early)
        with pool_cm as (pool, warm):
            goal = goal if goal is not None else find()
            trace, notes = _run(opts, reader, topic, out, fmt, pool, warm, jobs, goal, estimator, on_progress)
    if trace.camera_measured and not trace.estimator_measured and (opts.estimator or estimator != "best"):
        # the estimator chosen measured nothing: a comparison of estimators would compare nothing
        mode = opts.calibration or cfg.calibration
        how = "fitted over the whole log" if mode == "whole-log" else "learnt from the desired image and the frames before"
        notes.append(f"estimator {estimator} measured none of the frames: each was measured with "
                     f"the camera estimate Â (calibration: {mode}, {how}); to measure with "
                     f"{estimator}, use --calibration per-frame")
    return summarize(out, trace, cfg, time.perf_counter() - t_start, list(reader.warnings) + notes,
                     opts.min_valid, opts.strict_bounds, reader.damaged)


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


def _metadata(cfg: Any, goal: Goal, estimator: str, topic: str, calibration: str) -> dict[str, str]:
    """The output's /uvs/state channel metadata (SPEC §7), and ``calibration``, where the camera
    estimate came from: the estimator named is what measured the frames without it, and
    --calibration changes the output without changing the config."""
    return {"estimator": estimator_label(goal.target, estimator), "config_sha256": cfg.sha256,
            "target_sha256": getattr(goal.target, "sha256", ""), "uvs_version": __version__,
            "desired": goal.what, "topic": topic, "calibration": calibration}


def _run(opts: ReplayOptions, reader: Any, topic: str, out: Path, fmt: str, pool: Any, warm: Any,
         jobs: int, goal: Goal, estimator: str, on_progress: Progress | None) -> tuple[Trace, list[str]]:
    """Every frame through the step, and OUT written (inside the worker pool)."""
    cfg = opts.config
    total = _frame_count(reader, topic)
    calibration = opts.calibration or cfg.calibration
    metadata = _metadata(cfg, goal, estimator, topic, calibration)
    kind = kind_of(goal.target)
    track = tracking_enabled(opts.track) and kind.detected
    camera = None
    if calibration == "whole-log" and kind.metric_plane:   # none without a metric plane: per frame
        camera = _whole_log(reader, topic, goal, pool, warm, jobs, int(cfg.max_track_frames))
    step = ServoStep.for_goal(cfg, goal, estimator, track=track, label=metadata["estimator"],
                              calibration=calibration, camera=camera)
    trace = Trace()
    with output_log(out, fmt, opts.force) as (mcap_out, notes), \
            OutputWriter(mcap_out, reader.family, compression=opts.compression, log=Path(opts.log),
                         shown_as=out) as ow, \
            writer_thread(ow) as writer:
        run = _Run(opts, reader, topic, ow, writer, pool, warm, jobs, goal, step)
        frames = _in_segments(run) if track else _one_by_one(run)
        for done, inp in enumerate(frames, 1):
            result = step.step(inp)
            trace.add(result)
            write_frame(writer, result, inp.log_time_ns, metadata)
            if on_progress is not None:
                on_progress(done, total)
    renamed = renaming_note(ow.renamed)  # the input's own /uvs/* moved aside: say where
    if opts.track is False and not kind.detected:   # asked for, and nothing it could change
        notes.append(f"--no-track: a {kind.name} target is followed from the frame it is given in, with no "
                     f"detection of its own to replace that: the option changes nothing for it")
    return trace, notes + ([renamed] if renamed else [])


def _one_by_one(run: _Run) -> Iterator[FrameInput]:
    """Frames detected one by one in the workers (the step tracks them itself), while every
    input message is copied as read. The workers also measure a frame's detected corners
    while the step lately reused such guesses."""
    target, estimator = run.goal.target, run.step.estimator

    def tasks() -> Iterator[Task]:
        for raw in run.reader.iter_raw():
            run.writer.copy(raw)
            if raw.topic == run.topic:
                guess = run.goal.corners if run.step.speculate else None
                yield Task(detect_in_worker, partial(decode_detect, target), (raw, guess, estimator))

    yield from ordered_map(tasks(), run.pool, run.warm, window=2 * run.jobs + 2)


def _in_segments(run: _Run) -> Iterator[FrameInput]:
    """Frames tracked and measured in segments (replay.frames). ``compression`` "auto" copies an
    intact MCAP's chunks as they are (logs.passthrough), in step with the frames, so OUT stays
    in log-time order chunk by chunk; any other value, or a log that does not qualify, copies
    message by message through the writer."""
    from uvs_cli.logs.mcap_index import channel_records, locate

    opts, reader, cfg = run.opts, run.reader, run.opts.config
    key = image_key(run.goal.gray) if run.goal.gray is not None else None
    path, summary = reader.mcap_path, reader.mcap_summary()
    locs = locate(path, summary, run.topic) if path is not None and summary is not None else None
    plan = run.ow.plan_copy_as_is(path, summary) if locs is not None and opts.compression == "auto" else None
    segs: Iterable[Segment]
    how = _measuring(run.step)
    if plan is not None and locs is not None:
        channels = channel_records(summary, {loc.channel_id for loc in locs})
        job = Job(str(path), channels, str(cfg.target), run.goal.corners, run.step.estimator,
                  cfg.max_track_frames, reader.validate_crcs, key, **how)
        run.writer.call(run.ow.copy_as_is, plan, reader.warn)
        segs = segments_of_locs(locs)
    else:
        job = Job("", {}, str(cfg.target), run.goal.corners, run.step.estimator, cfg.max_track_frames,
                  des_key=key, **how)
        segs = segments_of_raws(reader.iter_raw(), run.topic, run.writer.copy)
    sent: deque[tuple[tuple[Segment, ...], bool]] = deque()
    n_segs = len(segment_starts(len(locs))) if plan is not None and locs is not None else None

    def tasks() -> Iterator[Task]:
        it = iter(segs)
        for seg in it:
            if seg.index == 0:
                # the log's first frame alone, here, while the workers track the first segments
                # (its first frame again, to the same corners: _without_first)
                sent.append(((first_frame(seg),), False))
                yield Task(run_segments, partial(run_segments, target=run.goal.target), (job, sent[-1][0]),
                           after_pool=True)
            # once the causal Â has settled it is the Â of every later frame: a segment is
            # measured with it where it is tracked, without its camera views (the same numbers)
            settled = run.step.camera.settled() if job.measure == "later" else None
            seg_job = job if settled is None else replace(job, measure="camera", camera=settled, views=False)
            group: tuple[Segment, ...] = (seg,)
            if seg_job.measure != "later" and n_segs is not None:
                group += tuple(islice(it, _group_size(seg.index, n_segs, run.jobs) - 1))
            sent.append((group, settled is not None))
            yield Task(run_segments, partial(run_segments, target=run.goal.target), (seg_job, group),
                       weight=len(group))

    # While this process refits the causal Â (a few tenths of a second over a hundred views or
    # more) it hands out no work: the workers keep tracking the segments queued ahead meanwhile,
    # and this process seldom has to take a segment itself (three processes on two cores).
    # A located segment and its tracked corners are a few kB, so a long queue costs no memory
    # to speak of; a bag's segments carry their pixels, and keep the short one.
    per_worker = PER_WORKER_LOCATED if job.path else PER_WORKER
    window, in_pool = run.jobs * per_worker + 2, run.jobs * per_worker

    def tracked() -> Iterator[tuple[list[FrameInput], Any]]:
        first: FrameInput | None = None
        for results in ordered_map(tasks(), run.pool, run.warm, window, in_pool):
            group, measured = sent.popleft()
            for seg, (frames, _, checked) in zip(group, results):
                if seg.index == 0 and first is None:
                    first = frames[0]
                elif seg.index == 0:
                    frames = _without_first(frames, first)
                _say_index_damage(reader, path, frames)
                yield [f for f in frames if f.status != "skipped"], (seg, checked, measured)

    stages = tracked() if job.measure != "later" else _measured_later(run, job, tracked(), window, in_pool, n_segs)
    for frames, (seg, checked, _) in stages:
        if plan is not None and seg.locs:  # the input copied up to the end of the segment's last chunk
            last = seg.locs[-1]
            run.writer.call(run.ow.note_checked, checked)
            run.writer.call(run.ow.splice_until, last.chunk_offset + last.chunk_length)
        yield from frames


def first_frame(seg: Segment) -> Segment:
    """The first segment's first frame as a segment of its own: tracked alone, it gets the
    corners (and camera view) it gets as the first of its segment, which starts from it."""
    return replace(seg, locs=seg.locs[:1], raws=seg.raws[:1])


def _without_first(frames: list[FrameInput], first: FrameInput | None) -> list[FrameInput]:
    """The first segment's frames but its first, which was stepped already (first_frame): the
    same frame, to the same corners, or the replay would not be what one pass gives."""
    if first is None or not frames or frames[0].log_time_ns != first.log_time_ns or \
            not same_value(frames[0].corners, first.corners):
        raise RuntimeError("the first frame tracked alone and as the first of its segment differ")
    return frames[1:]


def _say_index_damage(reader: Any, path: Any, frames: list[FrameInput]) -> None:
    """A frame left out because the file's message index did not match its chunk there (damage
    no CRC covers; the chunk itself reads, and its own damage is said where it is copied): said
    as a warning of the log, so that the run counts as one on a damaged log."""
    from uvs_cli.logs.mcap_index import INDEX_MISMATCH
    from uvs_cli.logs.mcap_stream import SKIPPED_RECORDS

    n = sum(1 for f in frames if f.status == "skipped" and f.reason == INDEX_MISMATCH)
    if n:
        reader.warn(f"{path}: {SKIPPED_RECORDS}: {n} frame(s) left out, {INDEX_MISMATCH}")


def _group_size(index: int, n_segs: int, jobs: int) -> int:
    """How many segments, from the ``index``-th of ``n_segs``, a worker takes as one task when
    it measures them too: GROUP_SEGMENTS (measured together, for less work a frame:
    frames.run_segments; the same numbers however they are grouped), but one by one over the
    last TAIL_SEGMENTS a worker, so that no core idles at the end while another finishes a
    large task."""
    return max(1, min(GROUP_SEGMENTS, n_segs - index - TAIL_SEGMENTS * jobs))


def _measuring(step: ServoStep) -> dict[str, Any]:
    """How the workers measure a segment's frames (frames.Job's ``measure``, ``camera``,
    ``views``): under a causal camera estimate only once it has reached them (their views go
    to it first); with the whole log's Â at once; else by the estimator."""
    if step.camera.needs_views:
        return {"measure": "later", "views": True}
    fixed = step.camera.measures_with()
    return {"measure": "camera", "camera": fixed} if fixed is not None else {}


def _measured_later(run: _Run, job: Job, segments: Iterator[tuple[list[FrameInput], Any]], window: int,
                    in_pool: int, n_segs: int | None = None) -> Iterator[tuple[list[FrameInput], Any]]:
    """Segments tracked in the workers, then measured there too with the Â the causal estimate
    gives each frame: each frame's boards are added to the estimate here, in frame order
    (ServoStep.advance_many), and the frames that share an Â go back to a worker together
    (frames.measure_segment): those of up to GROUP_SEGMENTS consecutive segments in one task
    (_group_size: one by one near the end of the log), measured in one call, as segments
    measured where they are tracked are. The log's last segment is measured by every worker, a
    share of its frames each (_shares): nothing else is left to do then, and one worker would
    measure it while the others idle. The same numbers as measuring each frame in the step."""
    # per task: each of its segments' (frames, where, tag); where: (Â version, 0: the
    # estimator; the indices of the frames measured with it)
    # and how many tasks' values make its measurements (_shares)
    held: deque[tuple[list[tuple[list[FrameInput], list[tuple[int, list[int]]], Any]], int]] = deque()
    Batch = list[tuple[list[FrameInput], list[tuple[int, list[int]]], Any, list[Any]]]

    def added(frames: list[FrameInput]) -> tuple[list[tuple[int, list[int]]], list[Any]]:
        """The segment's views added to the estimate; its frames grouped by the Â of each."""
        groups: list[tuple[Any, list[Any], list[Any] | None]] = []
        where: list[tuple[int, list[int]]] = []
        ready = [i for i, f in enumerate(frames) if f.gray is None and f.corners is not None]
        for i, camera in zip(ready, run.step.advance_many([frames[i] for i in ready])):
            version = camera.version if camera is not None else 0
            if not where or where[-1][0] != version:
                groups.append((camera, [], [] if frames[i].homs is not None else None))
                where.append((version, []))
            groups[-1][1].append(frames[i].corners)
            if groups[-1][2] is not None:
                groups[-1][2].append(frames[i].homs)
            where[-1][1].append(i)
        return where, groups

    def task(batch: Batch, here: bool, last: bool = False) -> Iterator[Task]:
        """The measure_segment of the batch's segments, the frames of one Â across them joined:
        one task, or with ``last`` one a worker (_shares)."""
        joined = joined_of(batch)
        parts = _shares(joined, run.jobs) if last and not here and run.pool is not None else [joined]
        held.append(([(frames, where, tag) for frames, where, tag, _ in batch], len(parts)))
        for k, part in enumerate(parts):
            yield Task(measure_segment, partial(measure_segment, target=run.goal.target), (job, part),
                       here=here, weight=len(batch) if k == 0 else 0)

    def joined_of(batch: Batch) -> list[tuple[Any, list[Any], list[Any] | None]]:
        """The batch's groups of frames, those of one Â across its segments joined."""
        joined: list[tuple[Any, list[Any], list[Any] | None]] = []
        last: int | None = None
        for _, where, _, groups in batch:
            for (version, _), (camera, corners, homs) in zip(where, groups):
                if last == version and (joined[-1][2] is None) == (homs is None):
                    joined[-1][1].extend(corners)
                    if homs is not None:
                        joined[-1][2].extend(homs)  # type: ignore[union-attr]
                else:
                    joined.append((camera, list(corners), None if homs is None else list(homs)))
                last = version
        return joined

    def tasks() -> Iterator[Task]:
        batch: Batch = []
        for frames, tag in segments:
            if tag[2]:      # measured where it was tracked, with the settled Â
                if batch:
                    yield from task(batch, False)
                    batch = []
                held.append(([(frames, [], tag)], 1))
                yield Task(_nothing, _nothing, (), here=True)
                continue
            where, groups = added(frames)
            batch.append((frames, where, tag, groups))
            # the first segment is measured here (its first frame alone first): in the pool it
            # would wait behind the segments being tracked, and its frames with it (while this
            # process idles)
            first = tag[0].index == 0
            size = 1 if first or n_segs is None else _group_size(tag[0].index - len(batch) + 1, n_segs, run.jobs)
            if len(batch) >= size:
                yield from task(batch, first, last=n_segs is not None and tag[0].index == n_segs - 1)
                batch = []
        if batch:
            yield from task(batch, False, last=True)

    values = ordered_map(tasks(), run.pool, run.warm, window, in_pool)
    for measured in values:
        entry, parts = held.popleft()
        for _ in range(parts - 1):      # the other shares of the same frames, in order
            measured = measured + next(values)
        # the joined groups' results in their order are the segments' frames in theirs
        flat = iter([vr for vrs in measured for vr in vrs])
        for frames, where, tag in entry:
            if not where:
                yield frames, tag
                continue
            frames = list(frames)
            for version, idx in where:
                for i in idx:
                    frames[i] = replace(frames[i], vision=next(flat), camera_version=version, view=None, homs=None)
            yield frames, tag


def _shares(joined: list[tuple[Any, list[Any], list[Any] | None]], jobs: int
            ) -> list[list[tuple[Any, list[Any], list[Any] | None]]]:
    """``joined`` (groups of frames of one Â: camera, corners, homographies or None) cut into at
    most ``jobs`` runs of consecutive frames, SPLIT_MIN_FRAMES each at least: their
    measure_segment values, one after the other, are those of ``joined`` (a frame's measurement
    does not depend on the frames measured with it)."""
    items = [(g, k) for g, (_, corners, _) in enumerate(joined) for k in range(len(corners))]
    n = max(1, min(jobs, len(items) // SPLIT_MIN_FRAMES))
    cuts = [round(i * len(items) / n) for i in range(n + 1)]
    parts = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        part: list[tuple[Any, list[Any], list[Any] | None]] = []
        prev = -1
        for g, k in items[a:b]:
            camera, corners, homs = joined[g]
            if g != prev:       # the same groups, cut where the runs end
                part.append((camera, [], None if homs is None else []))
                prev = g
            part[-1][1].append(corners[k])
            if homs is not None:
                part[-1][2].append(homs[k])  # type: ignore[union-attr]
        parts.append(part)
    return parts


def _nothing() -> list[Any]:
    return []


def _whole_log(reader: Any, topic: str, goal: Goal, pool: Any, warm: Any, jobs: int,
               max_track_frames: int) -> Any:
    """``calibration: whole-log``: one Â over the desired image and the log's frames, detected
    in the workers (every ``subsample_stride``-th frame of the topic, a function of the frame
    count only, so the same frames for any number of workers); a target tracked from a given
    frame (faces) is tracked through the log for it instead (``_tracked_views``)."""
    n = _frame_count(reader, topic)
    if n is None:
        n = sum(1 for raw in reader.iter_raw() if raw.topic == topic)
    stride = subsample_stride(n)
    target = goal.target
    if not kind_of(target).detected:
        return whole_log_camera(_tracked_views(reader, topic, goal, stride, max_track_frames),
                                goal.corners, target)

    def tasks() -> Iterator[Task]:
        k = 0
        for raw in reader.iter_raw():
            if raw.topic != topic:
                continue
            if k % stride == 0:
                yield Task(detect_in_worker, partial(decode_detect, target), (raw, None))
            k += 1

    inputs = ordered_map(tasks(), pool, warm, window=2 * jobs + 2)
    return whole_log_camera(inputs, goal.corners, target)


def _tracked_views(reader: Any, topic: str, goal: Goal, stride: int,
                   max_track_frames: int) -> Iterator[FrameInput]:
    """Every ``stride``-th frame's corners of a target tracked from a given frame (faces): a
    tracking pass of its own over the whole log (tracking cannot skip frames), in this process."""
    from uvs_cli.vision.detect import to_gray
    from uvs_cli.vision.points_prepass import timed_grays

    kind = kind_of(goal.target)
    tracker = kind.make_tracker(max_track_frames)
    for k, (_, gray) in enumerate(timed_grays(reader.iter_all(topic, gray=True), to_gray)):
        corners = tracker.update(gray, kind.detect(gray))
        if k % stride == 0:
            yield FrameInput(0, corners=corners)


def _frame_count(reader: Any, topic: str) -> int | None:
    try:
        for info in reader.topics():
            if info.topic == topic:
                n = getattr(info, "count", None)
                return int(n) if n else None
    except Exception:  # noqa: BLE001 - the count only feeds the progress bar
        return None
    return None
