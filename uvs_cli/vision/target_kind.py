"""What the replay needs from a target, whatever its ``kind:`` (SPEC §4): the ``TargetKind``
protocol, and ``kind_of`` giving it for a loaded target.

The replay never asks which kind a target is; it asks what the kind can do:

- ``metric_plane``: the target has planes of known metric size (ChArUco boards, faces), so the
  camera matrix can be estimated from it (replay.calibration, vision.camera); named points have
  none and are measured frame by frame;
- ``detected``: it is found in each image on its own (ChArUco), so the workers can detect and
  track it in segments and its desired image is one image; otherwise it is tracked from the
  frame it was given in, and its desired corners come from tracking through the log
  (``desired``);
- ``named_points``: its corners are named points with a per-point state (tracked /
  redetected / lost) shown in /uvs/annotations;
- ``detect``, ``make_tracker``, ``estimator_label``, ``explain``, ``desired``,
  ``desired_note``: one frame's corners, the tracker of a sequence, the estimator that runs
  for a config name, a refusal in words, the desired frame of a log, and what the way to it
  adds to a refusal of it.

The traits are class attributes of the target records themselves (vision.target,
vision.faces_target), so that the modules below this one read them without importing it;
the operations live here, above detection, tracking and measurement. The modules of the
points, dots and faces kinds are imported only for a target of theirs (as the points kind's
always were): a ChArUco replay's first frame does not wait on them.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Iterable, Protocol

import numpy as np

from uvs_cli.status import TargetKindName
from uvs_cli.vision.detect import FrameCorners, detect_corners
from uvs_cli.vision.estimators import resolve_estimator
from uvs_cli.vision.explain import explain
from uvs_cli.vision.measurement import VisionResult
from uvs_cli.vision.track import Tracker

__all__ = ["TargetKind", "CornerTracker", "kind_of"]

TimedGrays = Iterable[tuple[float, np.ndarray]]


class CornerTracker(Protocol):
    """Corners through an image sequence: ``update`` on every frame in time order."""

    def update(self, gray: np.ndarray, detected: FrameCorners) -> FrameCorners: ...

    def reset(self) -> None: ...


class TargetKind(Protocol):
    """A loaded target as the replay uses it (see the module docstring)."""

    target: Any
    name: str
    metric_plane: bool
    detected: bool
    named_points: bool

    def detect(self, gray: np.ndarray) -> FrameCorners: ...

    def make_tracker(self, max_track_frames: int) -> CornerTracker: ...

    def estimator_label(self, estimator: str) -> str: ...

    def explain(self, corners: Any, vr: VisionResult | None) -> str: ...

    def desired_note(self) -> str: ...

    def desired(self, frames: TimedGrays, desired_kind: str,
                seconds: float | None) -> tuple[Any, FrameCorners]: ...


class _Kind:
    """The traits read off the target record; ``detect`` and ``explain`` as for every kind."""

    def __init__(self, target: Any) -> None:
        self.target = target
        self.name = str(target.kind)
        self.metric_plane = bool(target.metric_plane)
        self.detected = bool(target.detected)
        self.named_points = bool(target.named_points)

    def detect(self, gray: np.ndarray) -> FrameCorners:
        return detect_corners(self.target, gray)

    def make_tracker(self, max_track_frames: int) -> CornerTracker:
        return Tracker(self.target, max_track_frames=max_track_frames)

    def estimator_label(self, estimator: str) -> str:
        raise NotImplementedError

    def explain(self, corners: Any, vr: VisionResult | None) -> str:
        return explain(self.target, corners, vr)

    def desired_note(self) -> str:
        """What the way to the desired frame adds to a refusal of it ("" when nothing)."""
        return ""

    def desired(self, frames: TimedGrays, desired_kind: str,
                seconds: float | None) -> tuple[Any, FrameCorners]:
        raise ValueError(f"a {self.name} target's desired image is one image, found by detection")


class CharucoKind(_Kind):
    """ChArUco rigs (vision.target.Target): detected in every image."""

    def estimator_label(self, estimator: str) -> str:
        return resolve_estimator(estimator)


class PointsKind(_Kind):
    """Named points (vision.target.PointsTarget): tracked from the frame they were given in."""

    def estimator_label(self, estimator: str) -> str:
        from uvs_cli.vision.vanishing import points_estimator
        return points_estimator(estimator)

    def desired(self, frames: TimedGrays, desired_kind: str,
                seconds: float | None) -> tuple[Any, FrameCorners]:
        from uvs_cli.vision.points_prepass import prepare_points
        return prepare_points(self.target, frames, desired_kind, seconds)


class DotsKind(PointsKind):
    """Dots (vision.target.DotsTarget): named points followed by their centroids (vision.dots)
    from the frame they were given in, measured as named points."""

    def make_tracker(self, max_track_frames: int) -> CornerTracker:
        from uvs_cli.vision.dots_track import DotsCornerTracker
        return DotsCornerTracker(self.target)

    def desired(self, frames: TimedGrays, desired_kind: str,
                seconds: float | None) -> tuple[Any, FrameCorners]:
        from uvs_cli.vision.points_prepass import prepare_dots
        return prepare_dots(self.target, frames, desired_kind, seconds)


class FacesKind(_Kind):
    """Textured faces (vision.faces_target.FacesTarget): tracked by their texture from the frame
    they were given in; faces have a metric size, so the camera is calibrated from them."""

    def make_tracker(self, max_track_frames: int) -> CornerTracker:
        from uvs_cli.vision.faces_kind import FacesCornerTracker
        return FacesCornerTracker(self.target)

    def estimator_label(self, estimator: str) -> str:
        from uvs_cli.vision.faces_kind import faces_estimator
        return faces_estimator(estimator)

    def explain(self, corners: Any, vr: VisionResult | None) -> str:
        from uvs_cli.vision.faces_kind import faces_lost, faces_reason
        said = explain(self.target, None, vr)        # the measurement's own reason, if any
        if said:        # which faces were lost, and why, comes first: it is often the cause
            return "; ".join(faces_lost(self.target, corners) + [said])
        return faces_reason(self.target, corners, vr) if vr is not None else ""

    def desired(self, frames: TimedGrays, desired_kind: str,
                seconds: float | None) -> tuple[Any, FrameCorners]:
        from uvs_cli.vision.faces_kind import face_corners
        from uvs_cli.vision.faces_prepass import prepare_faces
        start, des = prepare_faces(self.target, frames, desired_kind, seconds)
        return (replace(self.target, start=start, desired_lost_since=des.lost_since,
                        desired_lost_back=des.lost_back),
                face_corners(self.target, des))

    def desired_note(self) -> str:
        since = self.target.desired_lost_since
        way = "back to the desired frame" if self.target.desired_lost_back else "on"
        lost = [f"face {spec.name} lost from {t:.3f} s {way}" for spec, t in zip(self.target.faces, since)
                if t is not None]
        if not lost:
            return ""
        return ("; ".join(lost) + ": take the desired image where the faces are in view (desired: <seconds>), "
                "or give the faces in a frame nearer it (frame:)")


_KINDS: dict[str, type[_Kind]] = {TargetKindName.CHARUCO: CharucoKind, TargetKindName.POINTS: PointsKind,
                                  TargetKindName.DOTS: DotsKind, TargetKindName.FACES: FacesKind}


def kind_of(target: Any) -> TargetKind:
    """The TargetKind of a loaded target (vision.target.load_target's)."""
    try:
        cls = _KINDS[target.kind]
    except (KeyError, AttributeError):
        raise TypeError(f"not a target of a known kind: {type(target).__name__}") from None
    return cls(target)
