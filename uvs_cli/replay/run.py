"""`uvs replay LOG -c CONFIG`: every frame of a log through the servo step, and OUT (SPEC §6–7).

The loop is ``for inp in frames: write(step.step(inp))``: a frame source (replay.segments,
tracked in segments, or frame by frame, by the workers of replay.frames through the pool of
replay.execution) yields one FrameInput per image in log order; the ServoStep (replay.step) turns it into commands; the
derived channels (replay.channels) follow each frame. Every input message is copied byte for
byte into OUT as it is read; a writer thread encodes and compresses. OUT is written through a
temporary file renamed at the very end (logs.OutputWriter), so an interrupted run — Ctrl-C
included, which also stops the workers — leaves no OUT.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Callable, Iterator

# numpy and OpenCV before uvs_cli.workers (replay.execution): workers counts the native threads
# that exist when it is imported, and forks only while no more have started
from uvs_cli.replay.frames import decode_detect, detect_in_worker, frame_pool, tracking_enabled
from uvs_cli.replay.step import FrameInput, Goal, ServoStep, estimator_label
from uvs_cli.replay.tracking import image_key
from uvs_cli.vision.target_kind import kind_of

from uvs_cli.errors import UvsError, add_note, interrupt_in
from uvs_cli.version import __version__
from uvs_cli.logs.outputs import check_family, default_out, output_format, output_log, refuse_existing
from uvs_cli.logs.reader import open_log
from uvs_cli.logs.writer import OutputWriter, check_output_path, renaming_note
from uvs_cli.replay.calibration import learns_camera, subsample_stride, whole_log_camera
from uvs_cli.replay.channels import write_frame
from uvs_cli.replay.desired import DesiredImage, check_estimator, desired_image, find_desired
from uvs_cli.replay.execution import HeldCopies, Task, WriterThread, no_pool, ordered_map, writer_thread
from uvs_cli.replay.segments import CAUSAL, SegmentSource, measuring
from uvs_cli.replay.summary import ReplaySummary, Trace, summarize
from uvs_cli.workers import capped_jobs, fork_is_safe

__all__ = ["ReplayOptions", "ReplaySummary", "replay", "default_out_path"]

Progress = Callable[[int, "int | None"], None]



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
    copies: HeldCopies      # the input's messages, copied into OUT in step with the frames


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
    try:
        return _replay(opts, on_progress, t_start, log, fmt, out, estimator, target)
    except BaseException as exc:
        # the one line says OUT was not written wherever the interrupt came (the writer says
        # it once OUT is open; before that nothing was written either), also when Python
        # wrapped it (one landing while a class was built)
        stop = interrupt_in(exc)
        if stop is not None and not any(str(n).endswith(" not written") for n in getattr(stop, "__notes__", ())):
            add_note(stop, f"{out} not written")
        raise


def _replay(opts: ReplayOptions, on_progress: Progress | None, t_start: float, log: Path, fmt: str,
            out: Path, estimator: str, target: Any) -> ReplaySummary:
    """replay, once its arguments are checked and OUT's path is free."""
    cfg = opts.config
    inline = opts.jobs == 0  # uvs batch: one log per process already, a pool would only add
    jobs = 1 if inline else capped_jobs(opts.jobs)[0]
    reader = open_log(log)
    named_by = "--topic" if opts.topic else (f"`topic:` in {cfg.path}" if cfg.topic else None)
    topic = reader.choose_topic(opts.topic or cfg.topic, named_by)
    check_family(out, fmt, reader.family)
    # Forked workers inherit what the main process has warmed up (the log's type store and
    # decoder, numpy's lazily imported modules, the desired image's features): the desired
    # image is read first, with one OpenCV thread so that the fork stays safe (OpenCV's own
    # pool would make it unsafe). Workers from the fork server start slowly, so they are
    # started first, to overlap with this. Under the causal camera estimate the workers track
    # before the desired image is detected (SegmentSource): they need only its size and key,
    # and they start on the log while this process detects and checks it and builds the step.
    early = not inline and kind_of(target).detected and fork_is_safe()
    ahead = _tracks_ahead(opts, target)
    find = partial(find_desired, reader, topic, target, cfg, log, estimator, bool(opts.estimator))
    # one OpenCV thread in the main process whenever there are workers (it tracks a points,
    # dots or faces target and writes): -j N then keeps N + 1 cores busy at most, not N plus
    # OpenCV's own pool of threads in the main process
    with _opencv_threads(1 if early or not inline else None):
        image = desired_image(reader, topic, cfg.desired, log) if ahead else None
        goal = find() if early and image is None else None
        pool_cm = no_pool() if inline else frame_pool(jobs, cfg.target, reader.family, early)
        with pool_cm as (pool, warm):
            found = (lambda: goal) if goal is not None else partial(find, image=image)
            trace, notes = _run(opts, reader, topic, out, fmt, pool, warm, jobs, target, found, image,
                                estimator, on_progress)
    if trace.camera_measured and not trace.estimator_measured and (opts.estimator or estimator != "best"):
        # the estimator chosen measured nothing: a comparison of estimators would compare nothing
        mode = opts.calibration or cfg.calibration
        how = "fitted over the whole log" if mode == "whole-log" else "learnt from the desired image and the frames before"
        notes.append(f"estimator {estimator} measured none of the frames: each was measured with "
                     f"the camera estimate Â (calibration: {mode}, {how}); to measure with "
                     f"{estimator}, use --calibration per-frame")
    if opts.strict_bounds and not trace.camera_known:
        mode = opts.calibration or cfg.calibration
        why = ("calibration: per-frame learns none" if mode == "per-frame"
               else f"a {kind_of(target).name} target has no metric plane to learn one from")
        notes.append(f"--strict-bounds checked nothing: no camera estimate was made ({why}), so the "
                     f"camera was not compared with the bounds")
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


def _tracks_ahead(opts: ReplayOptions, target: Any) -> bool:
    """Whether the workers may track before the desired image is detected: a ChArUco target
    tracked in segments under the causal camera estimate (segments.CAUSAL: the workers then
    measure nothing where they track)."""
    mode = opts.calibration or opts.config.calibration
    return tracking_enabled(opts.track) and kind_of(target).detected and learns_camera(target, mode)


def _run(opts: ReplayOptions, reader: Any, topic: str, out: Path, fmt: str, pool: Any, warm: Any,
         jobs: int, target: Any, find: Callable[[], Goal], image: DesiredImage | None, estimator: str,
         on_progress: Progress | None) -> tuple[Trace, list[str]]:
    """Every frame through the step, and OUT written (inside the worker pool). ``find`` gives
    the desired image's Goal (of ``target``); ``image``: the desired image decoded already,
    when the workers track ahead of that (_tracks_ahead)."""
    cfg = opts.config
    total = _frame_count(reader, topic)
    calibration = opts.calibration or cfg.calibration
    trace = Trace()
    with output_log(out, fmt, opts.force) as (mcap_out, notes), \
            OutputWriter(mcap_out, reader.family, compression=opts.compression, log=Path(opts.log),
                         shown_as=out) as ow, \
            writer_thread(ow) as writer:
        copies = HeldCopies(writer, topic)  # the input's messages copied in step with the frames
        # the frames in segments, of the target (a detected one: the goal's own)
        segments = partial(SegmentSource, reader, topic, target, ow, writer, cfg, estimator, opts.compression,
                           pool, warm, jobs, copy=copies.add)
        source = None
        if image is not None:
            size = (int(image.gray.shape[1]), int(image.gray.shape[0]))
            source = segments(image_key(image.gray), size, CAUSAL)
            source.start()
        goal = find()
        metadata = _metadata(cfg, goal, estimator, topic, calibration)
        kind = kind_of(goal.target)
        track = tracking_enabled(opts.track) and kind.detected
        camera = None
        if calibration == "whole-log" and kind.metric_plane:   # none without a metric plane: per frame
            camera = _whole_log(reader, topic, goal, pool, warm, jobs, int(cfg.max_track_frames))
        step = ServoStep.for_goal(cfg, goal, estimator, track=track, label=metadata["estimator"],
                                  calibration=calibration, camera=camera)
        run = _Run(opts, reader, topic, ow, writer, pool, warm, jobs, goal, step, copies)
        if track and source is None:
            key = image_key(goal.gray) if goal.gray is not None else None
            source = segments(key, None, measuring(step), goal.corners)
        frames = source.frames(step, goal.corners) if source is not None else _one_by_one(run)
        for done, inp in enumerate(frames, 1):
            result = step.step(inp)
            trace.add(result)
            copies.release_frame()
            write_frame(writer, result, inp.log_time_ns, metadata)
            if on_progress is not None:
                on_progress(done, total)
        copies.release_all()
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
            run.copies.add(raw)
            if raw.topic == run.topic:
                guess = run.goal.corners if run.step.speculate else None
                yield Task(detect_in_worker, partial(decode_detect, target), (raw, guess, estimator))

    yield from ordered_map(tasks(), run.pool, run.warm, window=2 * run.jobs + 2)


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
