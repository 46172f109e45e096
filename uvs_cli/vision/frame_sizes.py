"""The frames a tracked target's desired pre-pass follows it through: those of one size.

A frame of another size than the one the target is given in (its points, dots or faces) is
another camera's, which the replay refuses (bad_image) before its tracker sees it; the pre-pass
(vision.points_prepass, vision.faces_prepass) leaves it out too, instead of following the
target into it.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["of_one_size"]

Timed = tuple[float, np.ndarray]     # (seconds from the log's start, grey)


def of_one_size(frames: Sequence[Timed], k_given: int, k_des: int, what: str) -> tuple[list[Timed], int, int]:
    """The frames of the size of the ``k_given``-th (where ``what``, "points" or "faces", are
    given), and the given and the desired frame's indices among them. ValueError when the
    desired frame is of another size."""
    shape = frames[k_given][1].shape[:2]
    if frames[k_des][1].shape[:2] != shape:
        (h, w), (hd, wd) = shape, frames[k_des][1].shape[:2]
        raise ValueError(f"the desired frame ({frames[k_des][0]:.3f} s) is {wd}×{hd} px and the frame the {what} "
                         f"are given in {w}×{h} px: they must come from one camera at one resolution")
    keep = [k for k, (_, g) in enumerate(frames) if g.shape[:2] == shape]
    if len(keep) == len(frames):
        return list(frames), k_given, k_des
    return [frames[k] for k in keep], keep.index(k_given), keep.index(k_des)
