"""Which image topic and which frame of a log, when the user has not said (``uvs init``,
``uvs annotate``): every choice comes with the reason, to be printed.

The camera topic: image topics with more than one message (a one-message topic such as
``/sim/desired_image`` is a reference picture, not a camera stream), preferring the names a
camera driver publishes (``.../image_raw``, ``.../compressed``), then the most messages (in one
log, the highest rate). A tie between a raw topic and its own ``/compressed`` is settled for the
raw one (the same camera, lossless).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LogError
from ..status import DesiredKind
from .reader import LogReader, RawMessage, decode_image

CAMERA_NAMES = ("image_raw", "compressed", "image_rect", "image_color", "image_mono")


@dataclass(frozen=True)
class TopicChoice:
    topic: str
    reason: str


@dataclass(frozen=True)
class PickedFrame:
    seconds: float           # from the log start (the first message of any topic)
    image: np.ndarray        # decoded pixels (grey, BGR or BGRA)
    raw: RawMessage
    index: int               # 0-based among the topic's messages
    count: int               # messages on the topic read so far (all of them for "last")


def _named_like_a_camera(topic: str) -> bool:
    return topic.rstrip("/").rsplit("/", 1)[-1] in CAMERA_NAMES


def guess_image_topic(reader: LogReader, topic: str | None = None) -> TopicChoice:
    """The given topic (checked), else the camera stream of the log; LogError listing the image
    topics when no choice can be made."""
    if topic is not None:
        return TopicChoice(reader.choose_topic(topic), "given with --topic")
    infos = [t for t in reader.topics() if t.is_image and not t.topic.startswith("/uvs/")]
    if not infos:
        listed = ", ".join(f"{t.topic} ({t.type})" for t in reader.topics()) or "no topics at all"
        raise LogError(f"{reader.path}: no image topic; topics: {listed}")
    streams = [t for t in infos if t.count > 1]
    skipped = [t.topic for t in infos if t.count <= 1]
    if not streams:
        raise LogError(f"{reader.path}: every image topic holds a single message "
                       f"({', '.join(skipped)}): choose one with --topic")
    named = [t for t in streams if _named_like_a_camera(t.topic)]
    pool = named or streams
    best = max(t.count for t in pool)
    top = [t for t in pool if t.count == best]
    if len(top) > 1:
        raw = [t for t in top if t.kind == "raw"]
        if len(raw) == 1 and all(t is raw[0] or t.topic.startswith(raw[0].topic) for t in top):
            top = raw
        else:
            raise LogError(f"{reader.path}: image topics {', '.join(t.topic for t in top)} are "
                           "equally likely camera streams: choose one with --topic")
    chosen = top[0]
    reader.choose_topic(chosen.topic)
    why = [f"{chosen.count} messages"]
    if len(pool) > 1:
        why.append(f"the most of {', '.join(t.topic for t in pool)}")
    if named:
        why.append("named as a camera driver names its images")
    if skipped:
        why.append(f"ignored single-message {', '.join(skipped)}")
    return TopicChoice(chosen.topic, "; ".join(why))


def parse_frame(value: str | float) -> str | float:
    """``first``, ``last`` or seconds >= 0 from the log start."""
    if isinstance(value, str) and value.strip() in (DesiredKind.FIRST, DesiredKind.LAST):
        return value.strip()
    try:
        t = float(value)
    except (TypeError, ValueError):
        raise LogError(f"--frame: must be first, last or seconds from the log start, got {value!r}") from None
    if not np.isfinite(t) or t < 0:
        raise LogError(f"--frame: must be first, last or seconds >= 0 from the log start, got {value!r}")
    return t


def pick_frame(reader: LogReader, topic: str, frame: str | float, gray: bool = False) -> PickedFrame:
    """The first decodable image on ``topic`` (``first``), the last one (``last``), or the first
    at or after ``frame`` seconds of the log start. Only the chosen image is decoded (``gray``:
    as decode_image's)."""
    frame = parse_frame(frame)
    start: int | None = None
    last_time = 0
    chosen: tuple[RawMessage, int] | None = None
    bad: list[tuple[RawMessage, int]] = []
    n = 0
    for raw in reader.iter_raw():
        if start is None:
            start = int(raw.log_time)
        if raw.topic != topic:
            continue
        n += 1
        last_time = int(raw.log_time)
        if frame == DesiredKind.LAST:
            chosen = (raw, n - 1)
            continue
        if frame == DesiredKind.FIRST or round((raw.log_time - start)) >= round(float(frame) * 1e9):
            image, status, _ = decode_image(raw, gray)
            if image is not None:
                return PickedFrame((raw.log_time - start) * 1e-9, image, raw, n - 1, n)
            bad.append((raw, n - 1))
    if frame == DesiredKind.LAST and chosen is not None:
        image, _, reason = decode_image(chosen[0], gray)
        if image is None:
            raise LogError(f"{reader.path}: the last image on {topic} cannot be decoded ({reason})")
        raw, index = chosen
        return PickedFrame((raw.log_time - start) * 1e-9, image, raw, index, n)
    if bad:
        _, _, reason = decode_image(bad[0][0], gray)
        where = "" if frame == DesiredKind.FIRST else f" at or after {float(frame):g} s"
        raise LogError(f"{reader.path}: none of the {len(bad)} image(s) on {topic}{where} decodes "
                       f"(the first: {reason})")
    where = f"at {frame} s" if isinstance(frame, float) else ""
    span = (f"its {n} images end at {(last_time - start) * 1e-9:.3f} s" if n and start is not None
            else "it has no images there")
    raise LogError(f"{reader.path}: no frame {where or frame} on {topic} ({span})")


def spread_grays(reader: LogReader, topic: str, n: int) -> list[tuple[int, np.ndarray]]:
    """(index, grey image as decode_image gives it) of up to ``n`` frames of ``topic`` spread
    evenly over the log (every ``count // n``-th), close enough for frame-to-frame tracking."""
    count = next(t.count for t in reader.topics() if t.topic == topic)
    stride = max(1, count // max(int(n), 1))
    out: list[tuple[int, np.ndarray]] = []
    k = 0
    for raw in reader.iter_raw():
        if raw.topic != topic:
            continue
        if k % stride == 0 and len(out) < n:
            image, _, _ = decode_image(raw, gray=True)
            if image is not None:
                out.append((k, image))
        k += 1
    return out
