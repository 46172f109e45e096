"""One reader for every log kind: .mcap (profiles ros2, ros1 or none), ROS 1 .bag, ROS 2 bags.

MCAP is read with the mcap library's record stream (not rosbags' AnyReader, which refuses
non-ros2 profiles), chunk by chunk, so a truncated or unfinished file yields every message up
to its last intact record and a chunk with a CRC error is skipped, each with a warning.
ROS 1 bags and sqlite3 ROS 2 bags are read with rosbags; ROS 2 bags with mcap storage are
read as MCAP files. Messages come out in log-time order: chunk by chunk in file order, each
chunk sorted, and for an intact file whose chunks overlap in time, merged by the chunk index
(a cut file has no index: its chunks come in file order). The sources of each kind are in
``logs.sources``; this module reads any of them as one log.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ..errors import LogError
from ..status import DesiredKind
from .images import BAD, OK, image_kind, parse_image_message, pixels
from .mcap_chunks import RawMessage, at_or_after, reason_of
from .mcap_stream import says_messages_lost
from .sources import (BAG_MAGIC, CUT_SHORT, MCAP_MAGIC, Bag1Source, McapSource, TopicInfo, bag2_source,
                      close_source)

__all__ = ["Frame", "TopicInfo", "LogReader", "open_log", "decode_image", "frame_of", "family_of"]


@dataclass(frozen=True, slots=True)
class Frame:
    """An image message: pixels (gray (h,w) or BGR (h,w,3) uint8) or status "bad_image" + reason.

    ``stamp_ns`` is the header stamp (the log time where there is none). With
    ``iter_frames(decode=False)`` ``image`` is None and status "ok": call ``decode_image(raw)``.
    """

    stamp_ns: int
    log_time_ns: int
    image: np.ndarray | None
    frame_id: str
    status: str
    reason: str
    raw: RawMessage


def family_of(message_encoding: str) -> str:
    """Output family of an input channel: cdr -> ros2, ros1 -> ros1, anything else -> json."""
    return {"cdr": "ros2", "ros1": "ros1"}.get(message_encoding, "json")


def decode_image(raw: RawMessage, gray: bool = False) -> tuple[np.ndarray | None, str, str]:
    """(image, status, reason) of an image message; never raises for bad data. ``gray``: for
    a grey image (a JPEG decoded to grey directly; what every grey use of a log's frames asks,
    so that they all see the same pixels).

    Top-level and stateless apart from caches, so it can run in worker processes.
    """
    try:
        msg = parse_image_message(raw.schema_name, raw.schema_encoding, raw.schema_data,
                                  raw.message_encoding, raw.data, raw.log_time)
        return pixels(msg, gray), OK, ""
    except Exception as exc:  # noqa: BLE001 - any undecodable frame is a bad_image, not a crash
        return None, BAD, reason_of(exc)


def frame_of(raw: RawMessage, decode: bool = True, gray: bool = False) -> Frame:
    """A Frame of one image RawMessage (header parsed; pixels only when ``decode``; ``gray``:
    as decode_image's)."""
    try:
        msg = parse_image_message(raw.schema_name, raw.schema_encoding, raw.schema_data,
                                  raw.message_encoding, raw.data, raw.log_time)
    except Exception as exc:  # noqa: BLE001
        return Frame(raw.log_time, raw.log_time, None, "", BAD, reason_of(exc), raw)
    if not decode:
        return Frame(msg.stamp_ns, raw.log_time, None, msg.frame_id, OK, "", raw)
    try:
        return Frame(msg.stamp_ns, raw.log_time, pixels(msg, gray), msg.frame_id, OK, "", raw)
    except Exception as exc:  # noqa: BLE001
        return Frame(msg.stamp_ns, raw.log_time, None, msg.frame_id, BAD, reason_of(exc), raw)


class LogReader:
    """A log of any supported kind. See module docstring; obtain with :func:`open_log`."""

    def __init__(self, path: Path, validate_crcs: bool = True) -> None:
        self.path = Path(path)
        self.warnings: list[str] = []
        self._topics: list[TopicInfo] | None = None
        self._chosen: str | None = None
        p = self.path
        if not p.exists():
            raise LogError(f"{p}: no such file or directory")
        if p.is_dir():
            self._source = bag2_source(p, self._warn)
        else:
            try:
                with open(p, "rb") as f:
                    head = f.read(16)
            except OSError as exc:
                raise LogError(f"{p}: cannot read ({exc.strerror})") from None
            if head.startswith(MCAP_MAGIC):
                self._source = McapSource([p], self._warn, validate_crcs)
            elif head.startswith(BAG_MAGIC):
                self._source = Bag1Source(p, self._warn)
            elif p.suffix == ".db3" and (p.parent / "metadata.yaml").is_file():
                self._source = bag2_source(p.parent, self._warn)
            elif not head:
                raise LogError(f"{p}: empty file (0 bytes), not a log")
            else:
                raise LogError(f"{p}: not a log (neither MCAP, ROS 1 bag nor ROS 2 bag directory)")
        self.profile: str = self._source.profile

    def _warn(self, text: str) -> None:
        if text not in self.warnings:
            self.warnings.append(text)

    def warn(self, text: str) -> None:
        """Add a warning about this log (once), as the reader's own findings are added."""
        self._warn(text)

    @property
    def cut_short(self) -> bool:
        """Whether reading stopped early at damage (a recording cut short by a crash, a damaged
        bag): its last messages, and so its last frame, are lost. Known once read to the end."""
        return any(CUT_SHORT in w for w in self.warnings)

    @property
    def damaged(self) -> bool:
        """Whether damage cost messages of this log (cut short, a chunk or records skipped or
        passed over): what is read is a part of what was recorded. Damage that cost nothing (a
        chunk read by its index entry, a summary cut after the messages) is not. Known once read
        to the end."""
        return any(says_messages_lost(w) for w in self.warnings)

    @property
    def mcap_path(self) -> Path | None:
        """The one MCAP file this log is read from (a .mcap, or a ROS 2 bag of one MCAP file),
        or None: another storage, or several files. What indexed reading (logs.mcap_index) and
        the copy of chunks as they are (logs.passthrough) can work on."""
        paths = getattr(self._source, "paths", None) or []
        return Path(paths[0]) if len(paths) == 1 else None

    def mcap_summary(self) -> Any:
        """The summary section of :attr:`mcap_path` (read once), or None when there is no such
        file or it has no summary (a recording cut short)."""
        path = self.mcap_path
        return self._source.summary(path) if path is not None else None

    @property
    def validate_crcs(self) -> bool:
        """Whether chunk CRCs are checked while reading."""
        return bool(getattr(self._source, "validate_crcs", True))

    # topics
    def topics(self) -> list[TopicInfo]:
        """Every topic with its type and message count (one pass over the log, cached)."""
        if self._topics is None and hasattr(self._source, "summary_topics"):
            listed = self._source.summary_topics()
            if listed is not None:
                self._topics = sorted(listed, key=lambda t: t.topic)
        if self._topics is None:
            found: dict[str, TopicInfo] = {}
            counts: Counter = Counter()
            for raw in self._source.messages(None):
                counts[raw.topic] += 1
                if raw.topic not in found:
                    found[raw.topic] = TopicInfo(raw.topic, raw.schema_name, raw.schema_encoding,
                                                 raw.message_encoding, kind=image_kind(raw.schema_name))
            for t in found.values():
                t.count = counts[t.topic]
            self._topics = sorted(found.values(), key=lambda t: t.topic)
        return self._topics

    def image_topics(self) -> list[str]:
        return [t.topic for t in self.topics() if t.is_image and not t.topic.startswith("/uvs/")]

    def _damage(self) -> str:
        """What reading found wrong with the file, for a message that a topic is missing: a
        topic the recording had may be missing because the file was cut short or damaged."""
        prefix = f"{self.path}: "
        found = [w[len(prefix):] if w.startswith(prefix) else w for w in self.warnings]
        return "; ".join(found)

    def missing(self, what: str) -> LogError:
        """A missing topic's or message's error, the file's damage first when reading found any:
        it is then the likely cause, and the first thing to read."""
        damage = self._damage()
        if damage:
            return LogError(f"{self.path}: {damage}; so {what}")
        return LogError(f"{self.path}: {what}")

    def choose_topic(self, topic: str | None = None, named_by: str | None = None) -> str:
        """The config's topic, else the only image topic, or the only one with more than one
        message; LogError listing topics otherwise (and what reading found wrong with the file,
        if anything). ``named_by``: where ``topic`` was given (the config's key, --topic), said
        when the log has no such image topic, so that the user knows what to change."""
        images = self.image_topics()
        if topic is not None:
            by = f" (named by {named_by})" if named_by else ""
            if topic not in {t.topic for t in self.topics()}:
                raise self.missing(f"no topic {topic!r}{by}; image topics: {', '.join(images) or 'none'}")
            if topic not in images:
                raise LogError(f"{self.path}: topic {topic!r}{by} is not an image topic; image topics: "
                               f"{', '.join(images) or 'none'}")
            self._chosen = topic
            return topic
        # a one-message image topic (a reference picture such as /sim/desired_image) is not a
        # camera stream: the only topic with more is the camera
        streams = [t.topic for t in self.topics() if t.topic in images and t.count > 1]
        if len(images) == 1 or len(streams) == 1:
            self._chosen = images[0] if len(images) == 1 else streams[0]
            return self._chosen
        if not images:
            listed = ", ".join(f"{t.topic} ({t.type})" for t in self.topics()) or "no topics at all"
            raise self.missing(f"no image topic; topics: {listed}")
        raise LogError(f"{self.path}: several image topics, choose one with `topic:` in the config or --topic: "
                       f"{', '.join(images)}")

    @property
    def family(self) -> str:
        """Output family of the chosen image topic (else the only/first image topic)."""
        topic = self._chosen or next(iter(self.image_topics()), None)
        info = {t.topic: t for t in self.topics()}
        if topic is not None:
            return family_of(info[topic].message_encoding)
        return {"ros1": "ros1", "ros2": "ros2"}.get(self.profile, "json")

    def close(self) -> None:
        """Release the bag reader (MCAP files are opened per pass and closed by it)."""
        close_source(self._source)

    def __enter__(self) -> "LogReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # messages
    def iter_raw(self) -> Iterator[RawMessage]:
        """Every message of the log, in file order, for the byte-exact copy."""
        return self._source.messages(None)

    def iter_frames(self, topic: str | None = None, decode: bool = True, gray: bool = False) -> Iterator[Frame]:
        """Frames of an image topic (``choose_topic(topic)``); bad frames come with a status.
        ``gray``: the grey pixels the replay measures (decode_image's)."""
        topic = self.choose_topic(topic) if topic is None or topic != self._chosen else topic
        for raw in self._source.messages({topic}):
            yield frame_of(raw, decode, gray)

    def find_raw(self, topic: str, kind: str, seconds: float | None = None) -> RawMessage | None:
        """The first (``kind`` "first") or last ("last") message on ``topic`` in read order, or
        the first at or after ``seconds`` of log time from the log start ("time"); None when there
        is none. An intact MCAP answers from its index, reading one chunk or two; any other log
        is read up to the answer. Nothing is decoded."""
        paths = getattr(self._source, "paths", None)
        if paths is not None and len(paths) == 1:
            from .mcap_index import find_indexed  # only for `desired: last` or a time: imported when asked

            found = find_indexed(paths[0], self._source.summary(paths[0]), topic, kind, seconds,
                                 self._source.validate_crcs)
            if found is not None:
                return found[0]
        return self._scan_for(topic, kind, seconds)

    def _scan_for(self, topic: str, kind: str, seconds: float | None) -> RawMessage | None:
        start: int | None = None
        last = None
        for raw in self.iter_raw():
            if start is None:
                start = int(raw.log_time)
            if raw.topic != topic:
                continue
            if kind == DesiredKind.FIRST:
                return raw
            if kind == DesiredKind.TIME and at_or_after(raw.log_time - start, seconds):
                return raw
            last = raw
        return last if kind == DesiredKind.LAST else None

    def iter_all(self, topic: str, decode: bool = True, gray: bool = False
                 ) -> Iterator[tuple[RawMessage, Frame | None]]:
        """Every message once, with its Frame when it is on ``topic``: one pass for copy + replay
        (``gray``: as decode_image's)."""
        for raw in self._source.messages(None):
            yield raw, (frame_of(raw, decode, gray) if raw.topic == topic else None)


def open_log(path: Path | str, validate_crcs: bool = True) -> LogReader:
    """Open a .mcap, ROS 1 .bag or ROS 2 bag directory; LogError (one line) when it can't be.

    ``validate_crcs``: check each MCAP chunk's CRC (a bad chunk is skipped with a warning);
    off saves one CRC-32 pass over the decompressed data (zlib-ng: ~25 GB/s).
    """
    return LogReader(Path(path), validate_crcs)
