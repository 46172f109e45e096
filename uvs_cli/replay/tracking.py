"""Corners of consecutive frames in segments: the replay's track-then-verify, frame by frame.

A segment is consecutive frames (the first FIRST_SEGMENT of a log, then KEYFRAME_EVERY each:
vision.frontend.starts_segment) tracked from a detection in its own first frame
(vision.frontend); nothing is carried into it, so segments can run in any process and any order
(replay.frames) and give the same corners as one process taking the frames one by one
(replay.step). Both use :class:`SegmentFrontend`, so they cannot drift apart.
"""

from __future__ import annotations

import zlib
from typing import Any, Callable

import numpy as np

from uvs_cli.vision.frontend import (FIRST_SEGMENT, KEYFRAME_EVERY, Counts, TrackingFrontend, segment_starts,
                                     starts_segment)

__all__ = ["KEYFRAME_EVERY", "FIRST_SEGMENT", "starts_segment", "segment_starts", "SegmentFrontend", "image_key",
           "is_image", "other_size", "same_value"]

# (shape, CRC-32 of every SAMPLE_ROWS-th row, CRC-32 of the whole image)
ImageKey = tuple[tuple[int, ...], int, int]
SAMPLE_ROWS = 16


def image_key(gray: np.ndarray) -> ImageKey:
    """A grey image's shape and CRC-32s: a frame with the desired image's key is detected, not
    tracked, so it gets the desired corners exactly and e = 0 there. (A CRC collision would
    only cost one detection.)"""
    g = np.ascontiguousarray(gray)
    return (tuple(g.shape), _sample_crc(g), zlib.crc32(g.data.cast("B")))


def is_image(gray: np.ndarray, key: ImageKey) -> bool:
    """Whether ``gray`` has ``key`` (image_key): every frame of a log is asked, so the CRC of a
    sixteenth of its rows rules out all but the desired image itself first."""
    g = np.ascontiguousarray(gray)
    return (tuple(g.shape) == key[0] and _sample_crc(g) == key[1]
            and zlib.crc32(g.data.cast("B")) == key[2])


def other_size(size: tuple[int, int] | None, desired: tuple[int, int] | None) -> str:
    """Why a frame of ``size`` (w, h) cannot be measured against a desired image of ``desired``
    ("" when it can): pixels of two resolutions are two cameras, one A cannot map both."""
    if size is None or not desired or tuple(size) == tuple(desired):
        return ""
    return (f"the image is {size[0]}×{size[1]} px and the desired image {desired[0]}×{desired[1]}: "
            f"they must come from one camera at one resolution")


def _sample_crc(g: np.ndarray) -> int:
    return zlib.crc32(np.ascontiguousarray(g[::SAMPLE_ROWS]).data.cast("B"))


def same_value(a: Any, b: Any) -> bool:
    """Exact structural equality of corner records (dataclasses, tuples, numpy arrays)."""
    if a is b:
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape
                and a.dtype == b.dtype and np.array_equal(a, b))
    if hasattr(a, "__dataclass_fields__"):
        return type(a) is type(b) and all(same_value(getattr(a, f), getattr(b, f))
                                          for f in a.__dataclass_fields__)
    if isinstance(a, (tuple, list)):
        return (type(a) is type(b) and len(a) == len(b)
                and all(same_value(x, y) for x, y in zip(a, b)))
    return bool(type(a) is type(b) and a == b)


class SegmentFrontend:
    """The corners of one segment's frames, in time order (``update(gray, first)``).

    ``lead`` gives the grey frame just before the segment (None when there is none or it cannot
    be decoded); it is asked for only when the segment's first frame shows no target (a blurred
    frame on a segment boundary): the corners are then carried from it, as tracking would."""

    def __init__(self, target: Any, max_track_frames: int, des_key: ImageKey | None,
                 lead: Callable[[], np.ndarray | None] | None = None) -> None:
        self.target, self.max_track_frames, self.des_key = target, max_track_frames, des_key
        self._lead = lead
        self._fe = TrackingFrontend(target, max_track_frames)

    @property
    def counts(self) -> Counts:
        return self._fe.counts

    def update(self, gray: np.ndarray, first: bool) -> Any:
        """This frame's FrameCorners; ``first``: the segment's first frame (its first image,
        decodable or not)."""
        desired = self.des_key is not None and is_image(gray, self.des_key)
        corners = self._fe.update(gray, detect=desired)
        if first and not desired and corners.n_corners == 0:
            corners = self._lead_in(gray) or corners
        return corners

    def _lead_in(self, gray: np.ndarray) -> Any:
        """The first frame's corners carried from the frame before, or None."""
        lead = self._lead() if self._lead is not None else None
        if lead is None:
            return None
        fe2 = TrackingFrontend(self.target, self.max_track_frames)
        if fe2.update(lead).n_corners == 0:
            return None
        self._fe = fe2
        return fe2.update(gray)
