"""Following the dots of a ``kind: dots`` target (vision.target.DotsTarget) as a points
target's corners (vision.points.PointCorners), with vision.dots.DotTracker.

Each dot is followed to the dot nearest where it was last seen. Dots all look alike, so the
camera must not move a dot by more than about half the spacing to its neighbours between two
frames (docs/points-targets.md): a larger jump makes a dot be taken for a neighbour. Telling
which one would need the target's 3-D structure (vision.points' Structure), which a plane's
homography does not give for the dots off that plane.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uvs_cli.status import PointState
from uvs_cli.vision.detect import BoardCorners, as_gray
from uvs_cli.vision.dots import DotTracker
from uvs_cli.vision.points import PointCorners

__all__ = ["DotsCornerTracker"]


class DotsCornerTracker:
    """The dots through a sequence; the first frame given is the one the target gives them in."""

    def __init__(self, target: Any) -> None:
        self.target = target
        self.reset()

    def reset(self) -> None:
        self._dots = DotTracker(self.target.points, self.target.polarity)

    def update(self, gray: np.ndarray, detected: Any = None) -> PointCorners:
        g = as_gray(np.asarray(gray))
        xy, why = self._dots.update(g)
        ok = np.isfinite(xy).all(axis=1)
        ids = np.flatnonzero(ok)
        board = BoardCorners(ids, xy[ok], np.ones(len(ids), bool))
        state = tuple(str(PointState.TRACKED if k else PointState.LOST) for k in ok)
        return PointCorners((board,), (int(g.shape[1]), int(g.shape[0])), (), tuple(why), state)
