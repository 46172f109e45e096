"""Starting a faces target at the frame it was given in (``frame: first | last | <seconds>``).

A FaceTracker must begin on the frame whose corners the target gives. When that is not the log's
first frame, ``prepare_faces`` tracks the faces backwards from it to the first frame, and hands
back a tracker holding that state (templates from the given frame or wherever a face was picked
up, each face's homography at the first frame): a forward pass from the first frame then sees
the faces as the target gives them, and the desired frame's faces are those this forward pass
reaches there, exactly what a replay's tracker will see.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Iterable

import numpy as np

from uvs_cli.vision.faces import FacesFrame, FaceTracker
from uvs_cli.vision.faces_target import FacesTarget


def _at_or_after(t: float, seconds: float) -> bool:
    """Frame time t (s from the log start) at or after ``seconds``, in whole nanoseconds (as
    ``desired: <seconds>`` counts)."""
    return round(t * 1e9) >= round(float(seconds) * 1e9)


def start_tracker(target: FacesTarget, frames: list[tuple[float, np.ndarray]]) -> FaceTracker:
    """A tracker whose next ``update`` is the first of ``frames`` ((seconds, grey) in time
    order), started on the target's frame and carried back to the first one."""
    if not frames:
        raise ValueError("no frames")
    if target.frame == "first":
        return FaceTracker(target)
    if target.frame == "last":
        k = len(frames) - 1
    else:
        k = next((i for i, (t, _) in enumerate(frames) if _at_or_after(t, target.frame)), None)
        if k is None:
            raise ValueError(f"no frame at {target.frame} s (the log is shorter)")
    back = FaceTracker(target)
    for _, g in reversed(frames[:k + 1]):
        back.update(g)
    # the forward pass starts on the first frame, which ``back`` saw last: its previous image
    # and its faces' KLT corners are that frame's already, so the first forward update is a
    # step of zero motion
    return back


def prepare_faces(target: FacesTarget, frames: Iterable[tuple[float, np.ndarray]],
                  desired_kind: str = "first", desired_seconds: float | None = None
                  ) -> tuple[FaceTracker, FacesFrame]:
    """(a tracker to run forwards from the log's first frame, the faces of the desired frame).

    ``frames``: (seconds from log start, grey) of every frame in time order (vision.points
    .timed_grays makes them from a log). ``desired_kind``: "first" | "last" | "time"
    (``desired_seconds``). Raises ValueError when the log has no such frame."""
    buffered = list(frames)
    start = start_tracker(target, buffered)
    fwd = start.clone()
    last = None
    # per face, from when it has stayed lost: a desired image refused for a lost face can then
    # say where in the log to look (its faces and reasons stay the tracker's own, so that the
    # replay knows the desired image again)
    since: list[float | None] = [None] * len(target.faces)
    for t, g in buffered:
        last = fwd.update(g)
        since = [None if f.ok else (s if s is not None else t) for f, s in zip(last.faces, since)]
        if desired_kind == "first" or (desired_kind == "time" and _at_or_after(t, desired_seconds)):
            break
    else:
        if desired_kind != "last" or last is None:
            raise ValueError("no frame to take the desired faces from (the log is shorter)")
    return start, replace(last, lost_since=tuple(since))
