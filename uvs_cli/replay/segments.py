"""The replay's frames in segments: tracked in the worker pool (replay.frames), measured there
too, and handed to the step in log order, while the input is copied into OUT chunk by chunk.

A :class:`SegmentSource` can start before the step exists: under the causal camera estimate
the workers only track (the frames are measured later, with the Â the estimate gives each,
``measured_later``), which needs the desired image's size and key but not its corners. The
replay then starts the workers on the first segments as soon as the desired image is decoded,
and detects and checks it (and builds the step) while they track.
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace
from functools import partial
from itertools import chain, islice
from typing import Any, Callable, Iterable, Iterator

from uvs_cli.replay.execution import PRIMED, Task, ordered_map
from uvs_cli.replay.frames import Job, Segment, measure_segment, run_segments, segments_of_locs, segments_of_raws
from uvs_cli.replay.step import FrameInput, ServoStep
from uvs_cli.replay.tracking import ImageKey, same_value, segment_starts

__all__ = ["SegmentSource", "measuring", "CAUSAL", "first_frame", "group_size", "shares",
           "PER_WORKER", "PER_WORKER_LOCATED", "GROUP_SEGMENTS", "TAIL_SEGMENTS", "SPLIT_MIN_FRAMES"]

PER_WORKER = 2          # segments queued for a worker at most, when they carry their pixels (a bag)
PER_WORKER_LOCATED = 8  # ... when they are located in the input: a few numbers a frame
GROUP_SEGMENTS = 3      # located segments in one task when a worker measures them too ...
TAIL_SEGMENTS = 2       # ... except over this many segments a worker at the end of the log
SPLIT_MIN_FRAMES = 5    # the log's last measuring task is shared by the workers, this many frames each at least

# how the workers measure under the causal camera estimate: not where they track (``later``,
# once the estimate has reached the frames), and they compute each frame's camera view
CAUSAL: dict[str, Any] = {"measure": "later", "views": True}

Tag = tuple[Segment, dict[int, str], bool]      # the segment, its chunks checked, measured with the settled Â


def measuring(step: ServoStep) -> dict[str, Any]:
    """How the workers measure a segment's frames (frames.Job's ``measure``, ``camera``,
    ``views``): under a causal camera estimate only once it has reached them (their views go
    to it first: CAUSAL); with the whole log's Â at once; else by the estimator."""
    if step.camera.needs_views:
        return dict(CAUSAL)
    fixed = step.camera.measures_with()
    return {"measure": "camera", "camera": fixed} if fixed is not None else {}


class SegmentSource:
    """The frames of ``topic`` in segments, tracked (and measured) by the pool's workers: an
    intact MCAP's frames are located in the file, and each worker reads its own (the input's
    chunks then go into OUT as they are: ``compression`` "auto"); any other log's frames are
    read here and sent, each message handed to ``copy`` as it is read (execution.HeldCopies). ``des`` is the desired image's FrameCorners, or None until
    :meth:`frames` gives it (only with ``how`` CAUSAL: the workers then need no more than
    ``des_size`` and ``des_key``). :meth:`start` hands the first segments to the workers and
    tracks the log's first frame here; :meth:`frames` then yields every frame, measured."""

    def __init__(self, reader: Any, topic: str, target: Any, ow: Any, writer: Any, cfg: Any, estimator: str,
                 compression: str, pool: Any, warm: Any, jobs: int, des_key: ImageKey | None,
                 des_size: tuple[int, int] | None, how: dict[str, Any], des: Any = None, *,
                 copy: Callable[[Any], None]) -> None:
        from uvs_cli.logs.mcap_index import channel_records, locate

        if des is None and how.get("measure") != CAUSAL["measure"]:
            raise ValueError("the desired corners are needed where the workers measure")
        self.reader, self.target, self.ow, self.writer = reader, target, ow, writer
        self.pool, self.warm, self.jobs = pool, warm, jobs
        self.step: ServoStep | None = None
        path, summary = reader.mcap_path, reader.mcap_summary()
        self.path = path
        locs = locate(path, summary, topic) if path is not None and summary is not None else None
        self.plan = ow.plan_copy_as_is(path, summary) if locs is not None and compression == "auto" else None
        segs: Iterable[Segment]
        if self.plan is not None and locs is not None:
            channels = channel_records(summary, {loc.channel_id for loc in locs})
            self.job = Job(str(path), channels, str(cfg.target), des, estimator, cfg.max_track_frames,
                           reader.validate_crcs, des_key, des_size=des_size, **how)
            writer.call(ow.copy_as_is, self.plan, reader.warn)
            segs = segments_of_locs(locs)
            self.n_segs: int | None = len(segment_starts(len(locs)))
        else:
            self.job = Job("", {}, str(cfg.target), des, estimator, cfg.max_track_frames, des_key=des_key,
                           des_size=des_size, **how)
            segs = segments_of_raws(reader.iter_raw(), topic, copy)
            self.n_segs = None
        # While this process refits the causal Â (a few tenths of a second over a hundred views
        # or more) it hands out no work: the workers keep tracking the segments queued ahead
        # meanwhile, and this process seldom has to take a segment itself (three processes on
        # two cores). A located segment and its tracked corners are a few kB, so a long queue
        # costs no memory to speak of; a bag's segments carry their pixels, and keep the short one.
        per_worker = PER_WORKER_LOCATED if self.job.path else PER_WORKER
        self.window, self.in_pool = jobs * per_worker + 2, jobs * per_worker
        self._sent: deque[tuple[tuple[Segment, ...], bool]] = deque()
        # before the step exists (no desired corners yet) this process has its own work to do
        # first: the log's first frame goes to a worker too, and start() only fills the pool
        self._early = des is None
        self._tracked = self._track(segs)
        self._ahead: list[tuple[list[FrameInput], Tag]] = []

    def start(self) -> None:
        """The first segments (the log's first frame alone first) handed to the workers, as many
        as the pool may hold; returns without waiting for any."""
        for item in self._tracked:
            if item is PRIMED:
                return
            self._ahead.append(item)

    def frames(self, step: ServoStep, des: Any) -> Iterator[FrameInput]:
        """Every frame, measured, in log order, for ``step`` (towards the desired corners
        ``des``); the input copied into OUT up to the end of each segment's last chunk before
        the segment's frames are handed out."""
        self.step = step
        self.job = replace(self.job, des=des)
        stages: Iterable[tuple[list[FrameInput], Tag]] = (s for s in chain(self._ahead, self._tracked)
                                                          if s is not PRIMED)
        if self.job.measure == CAUSAL["measure"]:
            stages = measured_later(step, self.target, self.job, stages, self.pool, self.warm, self.jobs,
                                    self.window, self.in_pool, self.n_segs)
        for frames, (seg, checked, _) in stages:
            if self.plan is not None and seg.locs:  # the input copied up to the end of the segment's last chunk
                last = seg.locs[-1]
                self.writer.call(self.ow.note_checked, checked)
                self.writer.call(self.ow.splice_until, last.chunk_offset + last.chunk_length)
            yield from frames

    def _tasks(self, segs: Iterable[Segment]) -> Iterator[Task]:
        it = iter(segs)
        for seg in it:
            job = self.job
            if seg.index == 0:
                # the log's first frame alone, while the workers track the first segments (its
                # first frame again, to the same corners: _without_first): here, unless this
                # process has other work first (_early)
                self._sent.append(((first_frame(seg),), False))
                yield Task(run_segments, partial(run_segments, target=self.target), (job, self._sent[-1][0]),
                           after_pool=not self._early)
            # once the causal Â has settled it is the Â of every later frame: a segment is
            # measured with it where it is tracked, without its camera views (the same numbers)
            settled = self.step.camera.settled() if job.measure == CAUSAL["measure"] and self.step else None
            seg_job = job if settled is None else replace(job, measure="camera", camera=settled, views=False)
            group: tuple[Segment, ...] = (seg,)
            if seg_job.measure != CAUSAL["measure"] and self.n_segs is not None:
                group += tuple(islice(it, group_size(seg.index, self.n_segs, self.jobs) - 1))
            self._sent.append((group, settled is not None))
            yield Task(run_segments, partial(run_segments, target=self.target), (seg_job, group),
                       weight=len(group))

    def _track(self, segs: Iterable[Segment]) -> Iterator[Any]:
        """The segments' (frames, tag) in log order; PRIMED first when _early (start())."""
        first: FrameInput | None = None
        for results in ordered_map(self._tasks(segs), self.pool, self.warm, self.window, self.in_pool,
                                   primed=self._early):
            if results is PRIMED:
                yield PRIMED
                continue
            group, measured = self._sent.popleft()
            for seg, (frames, _, checked) in zip(group, results):
                if seg.index == 0 and first is None:
                    first = frames[0]
                elif seg.index == 0:
                    frames = _without_first(frames, first)
                _say_index_damage(self.reader, self.path, frames)
                yield [f for f in frames if f.status != "skipped"], (seg, checked, measured)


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


def group_size(index: int, n_segs: int, jobs: int) -> int:
    """How many segments, from the ``index``-th of ``n_segs``, a worker takes as one task when
    it measures them too: GROUP_SEGMENTS (measured together, for less work a frame:
    frames.run_segments; the same numbers however they are grouped), but one by one over the
    last TAIL_SEGMENTS a worker, so that no core idles at the end while another finishes a
    large task."""
    return max(1, min(GROUP_SEGMENTS, n_segs - index - TAIL_SEGMENTS * jobs))


def measured_later(step: ServoStep, target: Any, job: Job, segments: Iterable[tuple[list[FrameInput], Tag]],
                   pool: Any, warm: Any, jobs: int, window: int, in_pool: int,
                   n_segs: int | None = None) -> Iterator[tuple[list[FrameInput], Tag]]:
    """Segments tracked in the workers, then measured there too with the Â the causal estimate
    gives each frame: each frame's boards are added to the estimate here, in frame order
    (ServoStep.advance_many), and the frames that share an Â go back to a worker together
    (frames.measure_segment): those of up to GROUP_SEGMENTS consecutive segments in one task
    (group_size: one by one near the end of the log), measured in one call, as segments
    measured where they are tracked are. The log's last segment is measured by every worker, a
    share of its frames each (shares): nothing else is left to do then, and one worker would
    measure it while the others idle. The same numbers as measuring each frame in the step."""
    # per task: each of its segments' (frames, where, tag); where: (Â version, 0: the
    # estimator; the indices of the frames measured with it)
    # and how many tasks' values make its measurements (shares)
    held: deque[tuple[list[tuple[list[FrameInput], list[tuple[int, list[int]]], Any]], int]] = deque()
    Batch = list[tuple[list[FrameInput], list[tuple[int, list[int]]], Any, list[Any]]]

    def added(frames: list[FrameInput]) -> tuple[list[tuple[int, list[int]]], list[Any]]:
        """The segment's views added to the estimate; its frames grouped by the Â of each."""
        groups: list[tuple[Any, list[Any], list[Any] | None]] = []
        where: list[tuple[int, list[int]]] = []
        ready = [i for i, f in enumerate(frames) if f.gray is None and f.corners is not None]
        for i, camera in zip(ready, step.advance_many([frames[i] for i in ready])):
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
        one task, or with ``last`` one a worker (shares)."""
        joined = joined_of(batch)
        parts = shares(joined, jobs) if last and not here and pool is not None else [joined]
        held.append(([(frames, where, tag) for frames, where, tag, _ in batch], len(parts)))
        for k, part in enumerate(parts):
            yield Task(measure_segment, partial(measure_segment, target=target), (job, part),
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
            size = 1 if first or n_segs is None else group_size(tag[0].index - len(batch) + 1, n_segs, jobs)
            if len(batch) >= size:
                yield from task(batch, first, last=n_segs is not None and tag[0].index == n_segs - 1)
                batch = []
        if batch:
            yield from task(batch, False, last=True)

    values = ordered_map(tasks(), pool, warm, window, in_pool)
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


def shares(joined: list[tuple[Any, list[Any], list[Any] | None]], jobs: int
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
