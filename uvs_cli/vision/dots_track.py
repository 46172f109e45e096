"""Following the dots of a ``kind: dots`` target (vision.target.DotsTarget) as a points
target's corners (vision.points.PointCorners), with vision.dots.DotTracker.

Each dot is followed to the dot nearest where it was last seen. Dots all look alike, so the
camera must not move a dot by more than about half the spacing to its neighbours between two
frames (docs/points-targets.md): a larger jump makes a dot be taken for a neighbour. Telling
which one would need the target's 3-D structure (vision.points' Structure), which a plane's
homography does not give for the dots off that plane.

The dots may be given in any frame (``frame: first | last | <seconds>``): the pre-pass
(vision.points_prepass.prepare_dots) follows them from there to the desired frame, forwards or
backwards, and hands the replay's tracker a ``DotsSeed``: the tracker's state on the desired
frame, and the dots of every frame before it, followed back from it. As for points
(vision.points.Seed), a frame with one of those images gets those dots, the desired frame gets
its dots exactly, and the frames after it are followed forwards from it.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from uvs_cli.status import LostReason, PointState
from uvs_cli.vision.detect import BoardCorners, as_gray
from uvs_cli.vision.dots import DotTracker
from uvs_cli.vision.points import ImageKey, PointCorners, image_key

__all__ = ["DotsCornerTracker", "DotsSeed"]


@dataclass
class DotsSeed:
    """Where a DotsCornerTracker starts when the pre-pass followed the dots to the desired
    frame: the dot tracker as it was on the desired frame (``given``, image key ``given_key``)
    with that frame's dots (``given_corners``), and the dots of the frames before it
    (``before``, by image key)."""

    given: DotTracker
    given_key: ImageKey
    given_corners: PointCorners
    before: dict[ImageKey, PointCorners] = field(default_factory=dict)


def _corners(xy: np.ndarray, why: list[str], size: tuple[int, int]) -> PointCorners:
    ok = np.isfinite(xy).all(axis=1)
    ids = np.flatnonzero(ok)
    board = BoardCorners(ids, xy[ok], np.ones(len(ids), bool))
    state = tuple(str(PointState.TRACKED if k else PointState.LOST) for k in ok)
    return PointCorners((board,), size, (), tuple(why), state)


class DotsCornerTracker:
    """The dots through a sequence: the first frame given is the one the target gives them in,
    unless the target carries a ``DotsSeed`` as its ``start`` (then the frames are the log's,
    from its first)."""

    def __init__(self, target: Any) -> None:
        self.target = target
        self._seed: DotsSeed | None = getattr(target, "start", None)
        self.reset()

    def reset(self) -> None:
        self._dots = DotTracker(self.target.points, self.target.polarity)
        self._begun = self._seed is None

    def begin_at(self, dots: DotTracker) -> None:
        """Go on from ``dots`` (a dot tracker's state on the frame before the next one)."""
        self._dots = copy.deepcopy(dots)
        self._begun = True

    @property
    def dots(self) -> DotTracker:
        return self._dots

    def update(self, gray: np.ndarray, detected: Any = None) -> PointCorners:
        g = as_gray(np.asarray(gray))
        size = (int(g.shape[1]), int(g.shape[0]))
        if self._seed is not None:
            key = image_key(g)
            if key == self._seed.given_key:
                # the desired frame: its dots exactly, and the frames after it followed from them
                self.begin_at(self._seed.given)
                return self._seed.given_corners
            known = self._seed.before.get(key)
            if known is not None:
                return known
            if not self._begun:
                # before the desired frame, a frame the pre-pass did not see: nothing known
                n = self.target.n_points
                return _corners(np.full((n, 2), np.nan), [str(LostReason.NOT_SEEN)] * n, size)
        xy, why = self._dots.update(g)
        return _corners(xy, why, size)


def unseeded(target: Any) -> Any:
    """The target without a seed: its dots followed from the frame they are given in."""
    return replace(target, start=None)
