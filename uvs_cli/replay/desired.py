"""The desired image of a replay (SPEC §5 ``desired``): an image file, a topic's first message,
or a frame of the log, with its corners; or, for a points target, the desired points that
tracking through the log gives."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from uvs_cli.errors import UvsError, opencv_reason
from uvs_cli.logs.reader import frame_of
from uvs_cli.replay.step import Goal, desired_problem, estimator_label
from uvs_cli.vision.detect import to_gray
from uvs_cli.vision.target_kind import kind_of

__all__ = ["find_desired", "check_estimator", "DesiredImage", "desired_image"]


@dataclass(frozen=True)
class DesiredImage:
    """A desired image read and decoded, not yet detected (desired_image)."""
    gray: np.ndarray
    what: str           # where it came from, as messages name it


def desired_image(reader: Any, topic: str, spec: Any, log: Path) -> DesiredImage:
    """The desired image of a detected target (``spec``: the config's ``desired``), read and
    decoded: UvsError when there is none, or it cannot be decoded."""
    if spec.kind == "image":
        from uvs_cli.logs.images import read_image_file_or_say

        path = Path(spec.path)
        return DesiredImage(to_gray(read_image_file_or_say(path, "desired image")), str(path))
    import cv2

    raw, what = _desired_raw(reader, topic, spec)
    fr = frame_of(raw, decode=True, gray=True)
    reason = fr.reason
    if fr.image is not None:
        try:
            return DesiredImage(to_gray(fr.image), what)
        except cv2.error as ex:
            reason = opencv_reason(ex)
    raise UvsError(f"{log}: desired image ({what}) cannot be decoded: {reason}")


def _desired_gray(image: DesiredImage, target: Any, log: Path) -> tuple[np.ndarray, Any, str]:
    """(grey image, FrameCorners, description) of the desired image, detected in the main
    process while the workers start or track (detection does not depend on the number of
    OpenCV threads: the golden tests would see it)."""
    import cv2

    try:
        return image.gray, kind_of(target).detect(image.gray), image.what
    except cv2.error as ex:
        reason = opencv_reason(ex)
        raise UvsError(f"{log}: desired image ({image.what}) cannot be decoded: {reason}") from None


def _desired_raw(reader: Any, topic: str, spec: Any) -> tuple[Any, str]:
    """The desired image's message (a topic's first, or a frame of ``topic``) and its name."""
    kind = spec.kind
    if kind == "topic":
        raw = reader.find_raw(spec.topic, "first")
        what = f"first message of {spec.topic}"
        if raw is None:
            images = reader.image_topics()
            if spec.topic not in {t.topic for t in reader.topics()}:   # a typo, most likely
                raise reader.missing(f"desired: no topic {spec.topic!r} (named by `desired:` in the "
                                     f"config); image topics: {', '.join(images) or 'none'}")
            raise reader.missing(f"desired: topic {spec.topic} has no messages in this log")
    else:
        raw = reader.find_raw(topic, kind, spec.seconds)
        what = {"first": "first frame", "last": "last frame"}.get(kind, f"frame at {spec.seconds} s")
        what = f"{what} of {topic}"
        if raw is None:
            raise reader.missing(f"desired: no {what} (the log is shorter)")
    return raw, what


SIZE_FROM_FRAMES = 30  # frames of a log read at most for its image size, past undecodable ones


def _check_size(reader: Any, topic: str, des_gray: np.ndarray, des_what: str, log: Path) -> None:
    """UvsError when a desired image from outside the log's frames (a file, another topic) has
    another size than every frame that decodes of the log's first SIZE_FROM_FRAMES: every frame
    would be refused as bad_image after the whole log was read, decoded and written. The message
    names the first such frame's size. A log whose frames change size on the way (one odd first
    frame among them) is left to the per-frame check, which refuses only the frames of another
    size."""
    dh, dw = des_gray.shape[:2]
    first: tuple[int, int] | None = None
    for h, w in _decoded_sizes(reader, topic):
        if (h, w) == (dh, dw):
            return
        first = first or (h, w)
    if first is not None:
        h, w = first
        raise UvsError(f"{des_what}: the desired image is {dw}×{dh} px, the frames of {topic} in {log} "
                       f"{w}×{h} px: give the desired image as this camera took it, at its size")


def _decoded_sizes(reader: Any, topic: str) -> Iterator[tuple[int, int]]:
    """(h, w) of each frame of ``topic`` that decodes, of its first SIZE_FROM_FRAMES, in log
    order: the first read through the index, the rest only when asked for."""
    raw = reader.find_raw(topic, "first")
    first = frame_of(raw, True, True) if raw is not None else None
    if first is None:
        return
    if first.image is not None:
        yield first.image.shape[:2]
    for k, raw in enumerate(r for r in reader.iter_raw() if r.topic == topic):
        if k == 0:
            continue        # the first frame, read above
        if k >= SIZE_FROM_FRAMES:
            return
        fr = frame_of(raw, True, True)
        if fr.image is not None:
            yield fr.image.shape[:2]


def _desired_tracked(reader: Any, topic: str, spec: Any, target: Any, cfg: Any,
                     log: Path) -> tuple[Any, Any, str]:
    """(target seeded for tracking from the first frame, desired corners, description) for a
    target tracked from the frame it was given in (not ``detected``: points, faces): its corners
    exist only where tracking carries them, so the desired ones come from the vision pre-pass
    over this very log (the replay's tracker then sees exactly those frames again)."""
    from uvs_cli.vision.points_prepass import timed_grays

    kind = kind_of(target)
    if spec.kind not in ("first", "last", "time"):
        raise UvsError(f"{cfg.path}: desired: {spec.kind} needs a ChArUco target; the {kind.name} target "
                       f"{Path(target.path).name} is tracked through the log, so desired must be "
                       f"first, last or <seconds>")
    name = Path(target.path).name
    try:
        seeded, des = kind.desired(timed_grays(reader.iter_all(topic, gray=True), to_gray), spec.kind, spec.seconds)
    except ValueError as ex:
        if getattr(target, "frame", None) == "last" and reader.cut_short:
            # the points were given in the recording's last frame: a file cut short ends elsewhere
            raise UvsError(f"{log}: {name}: its points are given in the last frame (frame: last), but this "
                           f"file is cut short, so its last frame is another, where they are not: give them "
                           f"in a frame this file holds (frame: <seconds>)") from None
        raise UvsError(f"{log}: {name}: {ex}") from None
    if getattr(target, "frame", None) == "last" and reader.cut_short:
        reader.warn(f"{log}: {name}: its points are given in the last frame (frame: last), "
                    f"but this file is cut short: they were followed from its own last frame, which is another")
    what = {"first": "first frame", "last": "last frame"}.get(spec.kind, f"frame at {spec.seconds} s")
    return seeded, des, f"{what} of {topic} (tracked {'points' if kind.named_points else kind.name})"


def _estimator_from(cfg: Any, from_cli: bool) -> str:
    """Where the estimator's name came from: the command line's, else the config's."""
    return "--estimator" if from_cli else f"{cfg.path}: estimator"


def check_estimator(target: Any, estimator: str, cfg: Any, from_cli: bool) -> None:
    """UvsError for an estimator name the target's kind does not know, naming where it came
    from: before any work, since the name is what the user typed."""
    try:
        estimator_label(target, estimator)
    except ValueError as ex:
        raise UvsError(f"{_estimator_from(cfg, from_cli)}: {ex}") from None


def find_desired(reader: Any, topic: str, target: Any, cfg: Any, log: Path, estimator: str,
                 estimator_from_cli: bool, image: DesiredImage | None = None) -> Goal:
    """The desired image and its corners, checked: UvsError (exit 2) when it does not show the
    target well enough to measure, or when the estimator's name is unknown. ``image``: the
    desired image of a detected target, read and decoded already (desired_image)."""
    des_gray = None
    if not kind_of(target).detected:
        target, des_corners, des_what = _desired_tracked(reader, topic, cfg.desired, target, cfg, log)
    else:
        image = image if image is not None else desired_image(reader, topic, cfg.desired, log)
        des_gray, des_corners, des_what = _desired_gray(image, target, log)
    try:
        problem = desired_problem(target, des_gray, des_corners, estimator)
    except ValueError as ex:  # an unknown estimator name (check_estimator names it first)
        raise UvsError(f"{_estimator_from(cfg, estimator_from_cli)}: {ex}") from None
    if des_gray is not None and getattr(cfg.desired, "kind", None) in ("image", "topic"):
        _check_size(reader, topic, des_gray, des_what, log)
    if problem:
        # a tracked target's points and families are the user's own: name the file they are in
        given = "" if kind_of(target).detected else f" with {Path(target.path).name}"
        raise UvsError(f"{log}: desired image ({des_what}){given}: {problem}")
    if getattr(cfg.desired, "kind", None) == "last" and reader.cut_short:
        # the goal of a recording is where it ended: a file cut short has lost that frame
        reader.warn(f"{log}: desired: last is the last frame before the file's cut ({des_what}), "
                    f"not the recording's own last frame, which was lost with the rest")
    return Goal(target, des_gray, des_corners, des_what)
