"""Starting a faces target at the frame it was given in (``frame: first | last | <seconds>``).

A FaceTracker must begin on the frame whose corners the target gives. When that is not the log's
first frame, ``prepare_faces`` tracks the faces backwards from it to the first frame and hands
the replay a ``FacesSeed``, as points and dots get theirs (vision.points.Seed): the faces of
every frame before the given one as followed back from it, and the tracker as it is on the given
frame. The replay's tracker (vision.faces_kind.FacesCornerTracker) gives a frame with one of
those images those faces, the given frame its faces exactly, and the frames after it the faces
followed forwards from it. So a face is where the track from its clicks puts it in every frame,
on either side of the given frame: a face that the way back loses at some frame is still there
in the frames nearer the given one (a forward pass from the first frame, started lost, would
have to find it again). The desired frame's faces are those of the same frames, exactly what the
replay's tracker gives there.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Iterable

import numpy as np

from uvs_cli.vision.faces import FacesFrame, FaceTracker
from uvs_cli.vision.faces_target import FacesTarget
from uvs_cli.vision.frame_sizes import of_one_size
from uvs_cli.vision.points import ImageKey, image_key

__all__ = ["FacesSeed", "prepare_faces", "start_seed"]


@dataclass
class FacesSeed:
    """Where the replay's faces tracker starts when the faces were given in a later frame than
    the first: the tracker as it is right after the given frame (``given``; image key
    ``given_key``, faces ``given_frame``), and the faces of the frames before it, followed back
    from it (``before``, by image key)."""

    given: FaceTracker
    given_key: ImageKey
    given_frame: FacesFrame
    before: dict[ImageKey, FacesFrame] = field(default_factory=dict)


def _at_or_after(t: float, seconds: float) -> bool:
    """Frame time t (s from the log start) at or after ``seconds``, in whole nanoseconds (as
    ``desired: <seconds>`` counts)."""
    return round(t * 1e9) >= round(float(seconds) * 1e9)


def _given_index(target: FacesTarget, frames: list[tuple[float, np.ndarray]]) -> int:
    if target.frame == "first":
        return 0
    if target.frame == "last":
        return len(frames) - 1
    k = next((i for i, (t, _) in enumerate(frames) if _at_or_after(t, target.frame)), None)
    if k is None:
        last = f": its last frame is at {frames[-1][0]:.3f} s" if frames else ""
        raise ValueError(f"no frame at {target.frame} s (the log is shorter{last})")
    return k


def start_seed(target: FacesTarget, frames: list[tuple[float, np.ndarray]]) -> tuple[FacesSeed | None, int]:
    """(the seed, the given frame's index) for ``frames`` ((seconds, grey) in time order); no
    seed when the faces are given in the first frame (the tracker simply starts there)."""
    if not frames:
        raise ValueError("no frames")
    g = _given_index(target, frames)
    if g == 0:
        return None, 0
    back = FaceTracker(target)
    given_frame = back.update(frames[g][1])
    seed = FacesSeed(back.clone(), image_key(frames[g][1]), given_frame)
    for _, gray in reversed(frames[:g]):
        key = image_key(gray)
        fr = back.update(gray)
        if key != seed.given_key:          # the given image again keeps its given faces
            seed.before.setdefault(key, fr)
    return seed, g


def _desired_index(frames: list[tuple[float, np.ndarray]], desired_kind: str, desired_seconds: float | None) -> int:
    """The index of the desired frame among ``frames``: ValueError when there is none."""
    if desired_kind == "first":
        return 0
    if desired_kind == "last":
        return len(frames) - 1
    d = next((i for i, (t, _) in enumerate(frames) if _at_or_after(t, desired_seconds)), -1)
    if d < 0:
        raise ValueError("no frame to take the desired faces from (the log is shorter)")
    return d


def _lost_since(path: list[tuple[float, FacesFrame]], n: int) -> list[float | None]:
    """Per face, the time of the first frame, along ``path`` (from the given frame to the
    desired one, in that order), from which the face has stayed lost (None: tracked at its end)."""
    since: list[float | None] = [None] * n
    for t, fr in path:
        since = [None if f.ok else (s if s is not None else t) for f, s in zip(fr.faces, since)]
    return since


def prepare_faces(target: FacesTarget, frames: Iterable[tuple[float, np.ndarray]],
                  desired_kind: str = "first", desired_seconds: float | None = None
                  ) -> tuple[FacesSeed | None, FacesFrame]:
    """(the replay tracker's seed, or None to start on the first frame; the faces of the
    desired frame).

    ``frames``: (seconds from log start, grey) of every frame in time order (vision.points
    .timed_grays makes them from a log). ``desired_kind``: "first" | "last" | "time"
    (``desired_seconds``). Raises ValueError when the log has no such frame."""
    buffered = list(frames)
    if not buffered:
        raise ValueError("no frames")
    # the given and the desired frame keep their places among those left: the first, the
    # last, or the first at or after a time
    buffered = of_one_size(buffered, _given_index(target, buffered),
                           _desired_index(buffered, desired_kind, desired_seconds), "faces")[0]
    seed, g = start_seed(target, buffered)
    d = _desired_index(buffered, desired_kind, desired_seconds)
    n = len(target.faces)
    if seed is not None and d <= g:
        # the faces the seed gives: followed back from the given frame
        path = [(buffered[g][0], seed.given_frame)]
        path += [(buffered[i][0], seed.before.get(image_key(buffered[i][1]), seed.given_frame))
                 for i in range(g - 1, d - 1, -1)]
        return seed, replace(path[-1][1], lost_since=tuple(_lost_since(path, n)), lost_back=d < g)
    fwd = seed.given.clone() if seed is not None else FaceTracker(target)
    path = [(buffered[g][0], seed.given_frame)] if seed is not None else []
    for t, gray in buffered[g + 1 if seed is not None else 0:d + 1]:
        path.append((t, fwd.update(gray)))
    return seed, replace(path[-1][1], lost_since=tuple(_lost_since(path, n)))
