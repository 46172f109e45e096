"""The pre-pass of a ``kind: points`` target: its desired positions, and where the replay's
tracker starts.

The points are given in one frame (``frame: first | last | <seconds>``). The desired positions
are found by tracking them from that frame to the desired one, forwards or backwards, so that
neither end need be the log's first frame: points clicked in the last frame serve
``desired: last`` as given (pulled onto their corners), and ``desired: first`` when they stay in
view going back. When points that could not be followed to the desired frame leave it unable to
measure, a ValueError names them and the frame they were lost at; a point lost on the way that
the others can do without is only missing from the replay.

The replay's tracker then starts from the desired frame's points (``PointTracker.begin_at``:
the desired frame becomes the frame the points are given in): the frames before the desired
one get the points tracked back from it here, the desired frame gets them exactly (the error
vanishes there), and the frames after it are tracked forwards from it as the replay goes.
"""

from __future__ import annotations

import copy
from dataclasses import replace
from typing import Any, Iterable, Iterator

import numpy as np

from uvs_cli.status import DesiredKind, Status
from uvs_cli.vision.detect import as_gray
from uvs_cli.vision.dots_track import DotsCornerTracker, DotsSeed, unseeded
from uvs_cli.vision.frame_sizes import of_one_size
from uvs_cli.vision.points import PointCorners, PointTracker, Seed, image_key
from uvs_cli.vision.target import PointsTarget
from uvs_cli.vision.vanishing import measure_points

__all__ = ["at_or_after", "prepare_dots", "prepare_points", "timed_grays"]

Frames = list[tuple[float, np.ndarray]]


def timed_grays(pairs: Iterable, to_gray=as_gray) -> Iterator[tuple[float, np.ndarray]]:
    """(seconds from the log start, grey image) of every decodable frame of the chosen topic.

    ``pairs``: what LogReader.iter_all(topic) yields, (raw message, Frame | None): the log start
    is the first message of any topic (as ``desired: <seconds>`` counts it). Undecodable frames
    are skipped, as the sequential loop skips them."""
    start = None
    for raw, fr in pairs:
        if start is None:
            start = int(raw.log_time)
        if fr is None or getattr(fr, "image", None) is None:
            continue
        yield (int(raw.log_time) - start) * 1e-9, to_gray(fr.image)


def at_or_after(t: float, seconds: float) -> bool:
    """Frame time t (s from log start) is at or after ``seconds``, compared in whole
    nanoseconds as the pipeline's ``desired: <seconds>`` does."""
    return round(t * 1e9) >= round(float(seconds) * 1e9)


def _read(frames: Iterable[tuple[float, np.ndarray]], picks: list[tuple[str, float | None]]
          ) -> tuple[Frames, list[int | None]]:
    """The frames up to the last one ``picks`` need ("first" | "last" | "time" with seconds),
    and each pick's index among them (None: the log is shorter)."""
    buffered: Frames = []
    idx: list[int | None] = [None] * len(picks)
    needs_all = any(kind == DesiredKind.LAST for kind, _ in picks)
    for t, g in frames:
        buffered.append((t, g))
        k = len(buffered) - 1
        for j, (kind, s) in enumerate(picks):
            if idx[j] is None and (kind == DesiredKind.FIRST
                                   or (kind == DesiredKind.TIME and s is not None and at_or_after(t, s))):
                idx[j] = k
        if not needs_all and all(i is not None for i in idx):
            break
    if buffered:
        idx = [len(buffered) - 1 if kind == DesiredKind.LAST else i for (kind, _), i in zip(picks, idx)]
    return buffered, idx


def _label(kind: str, t: float) -> str:
    which = {"first": "the first frame, ", "last": "the last frame, "}.get(str(kind), "")
    return f"{which}{t:.3f} s"


Lost = tuple[int, str]     # the frame a point has stayed lost from, and why it was lost there


def _follow(target: PointsTarget, frames: Frames, k_from: int, k_to: int, tracker: Any = None
            ) -> tuple[PointCorners, list[Lost | None]]:
    """The points tracked from frame ``k_from`` (where they are given) to ``k_to``, forwards or
    backwards, and per point the frame from which it has stayed lost (None: tracked at k_to).
    ``tracker``: a fresh one for the target's points (default: a PointTracker)."""
    tracker = PointTracker(replace(target, start=None)) if tracker is None else tracker
    step = 1 if k_to >= k_from else -1
    since: list[Lost | None] = [None] * target.n_points
    corners = None
    for k in range(k_from, k_to + step, step):
        corners = tracker.update(frames[k][1])
        since = [None if not why else (s if s is not None else (k, why)) for why, s in zip(corners.lost, since)]
    assert corners is not None
    return corners, since


def _unfollowed(target: PointsTarget, frames: Frames, k_given: int, since: list[Lost | None],
                given: str, desired: str) -> str:
    """One line naming the point lost first on the way, the frame it was lost at, and why."""
    lost = {i: s for i, s in enumerate(since) if s is not None}
    # O_1..O_4 first (every frame needs them), then in the order they were lost on the way
    o4 = set(target.o_points)
    order = sorted(lost, key=lambda i: (i not in o4, abs(lost[i][0] - k_given), i))
    i = order[0]
    k, why = lost[i]
    more = [target.names[j] for j in order[1:]]
    also = f"; also lost: {', '.join(repr(m) for m in more[:3])}" if more else ""
    also += f" and {len(more) - 3} more" if len(more) > 3 else ""
    if k == k_given:    # not a matter of the desired frame: the pixel given is not the point's
        return (f"point {target.names[i]!r} is lost in the very frame it is given in ({given}): "
                f"{why} at the pixel given{also}: check its pixel in the target's points (inside "
                f"the image, on the corner or dot itself)")
    return (f"point {target.names[i]!r} cannot be followed from the frame it is given in ({given}) "
            f"to the desired frame ({desired}): lost at {frames[k][0]:.3f} s ({why}){also}: take the "
            f"desired image where they are in view (desired: <seconds>), or give the points in a frame "
            f"nearer it (frame:)")


def _start_from(target: PointsTarget, frames: Frames, k_des: int, xy: np.ndarray) -> Seed:
    """Where the replay's tracker starts: the desired frame's points, and those of every frame
    before it tracked back from them (the desired frame becomes the frame they are given in)."""
    tracker = PointTracker(replace(target, start=None))
    tracker.begin_at(frames[k_des][1], xy)
    seed = Seed(tracker.state.clone(), image_key(frames[k_des][1]))
    for k in range(k_des - 1, -1, -1):
        seed.before[image_key(frames[k][1])] = tracker.update(frames[k][1])
    return seed


def _desired(target: PointsTarget, frames: Iterable[tuple[float, np.ndarray]], desired_kind: str,
             desired_seconds: float | None, tracker: Any = None) -> tuple[Frames, int, PointCorners]:
    """(frames read, index of the desired one, its points followed from the given frame), or
    ValueError (see prepare_points)."""
    given = target.frame
    given_pick = (str(given), None) if isinstance(given, str) else (DesiredKind.TIME, float(given))
    frames_, (k_given, k_des) = _read(frames, [given_pick, (desired_kind, desired_seconds)])
    if not frames_:
        raise ValueError("no frame to take the desired points from (no image could be decoded)")
    if k_given is None:
        raise ValueError(f"no frame at {given} s (the log is shorter: its last frame is at {frames_[-1][0]:.3f} s)")
    if k_des is None:
        what = "frame" if desired_kind != DesiredKind.TIME else f"frame at {desired_seconds} s"
        raise ValueError(f"no {what} to take the desired points from (the log is shorter)")
    frames_, k_given, k_des = of_one_size(frames_, k_given, k_des, "points")
    des, since = _follow(target, frames_, k_given, k_des, tracker)
    # a point lost on the way only matters when the others cannot measure without it
    if any(s is not None for s in since) and measure_points(target, des, des).status != Status.OK:
        raise ValueError(_unfollowed(target, frames_, k_given, since,
                                     _label(given_pick[0], frames_[k_given][0]),
                                     _label(desired_kind, frames_[k_des][0])))
    return frames_, k_des, des


def prepare_dots(target: PointsTarget, frames: Iterable[tuple[float, np.ndarray]],
                 desired_kind: str = DesiredKind.FIRST, desired_seconds: float | None = None
                 ) -> tuple[PointsTarget, PointCorners]:
    """``prepare_points`` for a dots target (vision.target.DotsTarget): the dots followed by
    their centroids (vision.dots_track) from the frame they are given in to the desired one;
    the returned target's ``start`` is a DotsSeed (the dot tracker on the desired frame, and
    the dots of every frame before it followed back from it)."""
    tracker = DotsCornerTracker(unseeded(target))
    frames_, k_des, des = _desired(target, frames, desired_kind, desired_seconds, tracker)
    seed = DotsSeed(copy.deepcopy(tracker.dots), image_key(frames_[k_des][1]), des)
    back = DotsCornerTracker(unseeded(target))
    back.begin_at(tracker.dots)
    for k in range(k_des - 1, -1, -1):
        seed.before[image_key(frames_[k][1])] = back.update(frames_[k][1])
    return replace(target, start=seed), des


def prepare_points(target: PointsTarget, frames: Iterable[tuple[float, np.ndarray]],
                   desired_kind: str = DesiredKind.FIRST, desired_seconds: float | None = None
                   ) -> tuple[PointsTarget, PointCorners]:
    """(target to track with from the log's first frame, tracked points of the desired frame).

    ``frames``: (seconds from log start, grey) for every decodable frame in time order (see
    ``timed_grays``). ``desired_kind``: "first" | "last" | "time" (``desired_seconds``). The
    points are tracked from the target's ``frame`` to the desired one; the returned target
    carries, as its ``start``, a Seed (vision.points) from them, and a forward PointTracker
    with it gets the desired points exactly at the desired frame.
    Raises ValueError when the log has no such frame, or when points not tracked as far as the
    desired frame leave it unable to measure (O_1..O_4, four families of two lines)."""
    frames_, k_des, des = _desired(target, frames, desired_kind, desired_seconds)
    start = _start_from(target, frames_, k_des, des.positions(target.n_points))
    return replace(target, start=start), des
