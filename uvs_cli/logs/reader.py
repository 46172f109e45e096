"""One reader for every log kind: .mcap (profiles ros2, ros1 or none), ROS 1 .bag, ROS 2 bags.

MCAP is read with the mcap library's record stream (not rosbags' AnyReader, which refuses
non-ros2 profiles), chunk by chunk, so a truncated or unfinished file yields every message up
to its last intact record and a chunk with a CRC error is skipped, each with a warning.
ROS 1 bags and sqlite3 ROS 2 bags are read with rosbags; ROS 2 bags with mcap storage are
read as MCAP files. Messages come out in log-time order: chunk by chunk in file order, each
chunk sorted, and for an intact file whose chunks overlap in time, merged by the chunk index
(a cut file has no index: its chunks come in file order).
"""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import yaml

from ..errors import LogError
from ..files import IMAGE_SUFFIXES
from ..status import DesiredKind
from .images import BAD, OK, image_kind, parse_image_message, pixels
from .mcap_chunks import RawMessage, at_or_after, chunks_overlap, inflate_chunk, names_everything, raw_of, reason_of
from .schemas import schema_record, short_name

MCAP_MAGIC = b"\x89MCAP0\r\n"
# in the warning of a log whose reading stopped at damage, after the count of messages recovered
# (LogReader.cut_short looks for it)
_CUT_SHORT = "messages up to the"
READ_AHEAD = 1  # chunks decompressed + CRC-checked ahead in a thread (2 measured no faster)
BAG_MAGIC = b"#ROSBAG V2.0\n"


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


@dataclass
class TopicInfo:
    topic: str
    type: str                 # schema name as stored
    schema_encoding: str
    message_encoding: str
    count: int = 0
    kind: str | None = None   # "raw" | "compressed" | None (not an image)

    @property
    def is_image(self) -> bool:
        return self.kind is not None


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


# -- sources -----------------------------------------------------------------------------------

class _McapSource:
    """Sequential, damage-tolerant reading of one or more MCAP files."""

    def __init__(self, paths: list[Path], warn: Callable[[str], None], validate_crcs: bool = True) -> None:
        self.paths = paths
        self._warn = warn
        self.validate_crcs = validate_crcs
        self._summaries: dict = {}
        self.profile = ""
        for p in paths:
            _check_magic(p, MCAP_MAGIC, "MCAP")
        with open(paths[0], "rb") as f:
            self.profile = _mcap_profile(f, paths[0])

    def summary(self, path: Path):
        """The summary section of ``path``, read once for the topic list, the read order and the
        index; None for a file cut short or unfinished (no footer or summary)."""
        if path not in self._summaries:
            from mcap.reader import SeekingReader

            try:
                with open(path, "rb") as f:
                    self._summaries[path] = SeekingReader(f).get_summary()
            except Exception:  # noqa: BLE001 - no footer/summary: a recording cut short
                self._summaries[path] = None
        return self._summaries[path]

    def messages(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        for p in self.paths:
            merged = _overlapping(self.summary(p))
            if merged is not None:
                yield from _iter_mcap_merged(p, merged, topics, self._warn, self.validate_crcs)
            else:
                yield from _iter_mcap(p, topics, self._warn, self.validate_crcs)

    def summary_topics(self) -> list[TopicInfo] | None:
        """Topics and counts from the summary sections when every file has an intact one with
        statistics (no pass over the data); None otherwise."""
        found: dict[str, TopicInfo] = {}
        for p in self.paths:
            summary = self.summary(p)
            if summary is None or summary.statistics is None:
                return None
            if not names_everything(summary):
                return None  # a summary without the channel records (repeat_channels off)
            counts = summary.statistics.channel_message_counts
            for cid, ch in summary.channels.items():
                sch = summary.schemas.get(ch.schema_id)
                name = sch.name if sch else ""
                t = found.get(ch.topic)
                if t is None:
                    t = found[ch.topic] = TopicInfo(ch.topic, name, sch.encoding if sch else "",
                                                    ch.message_encoding, 0, image_kind(name))
                t.count += counts.get(cid, 0)
        return [t for t in found.values() if t.count > 0]


def _check_magic(path: Path, magic: bytes, what: str) -> None:
    with open(path, "rb") as f:
        head = f.read(len(magic))
    if head != magic:
        raise LogError(f"{path}: not an {what} file (bad magic)")


def _mcap_profile(f, path: Path) -> str:
    from mcap.records import Header
    from mcap.stream_reader import StreamReader

    try:
        rec = next(StreamReader(f).records)
    except Exception as exc:  # noqa: BLE001
        raise LogError(f"{path}: MCAP header does not read ({reason_of(exc)})") from None
    if not isinstance(rec, Header):
        raise LogError(f"{path}: MCAP does not start with a header record")
    return rec.profile


def _split_chunk(chunk) -> list:
    """Records of an inflated chunk (mcap's own parser; no second CRC)."""
    from mcap.stream_reader import breakup_chunk

    return breakup_chunk(chunk, validate_crc=False)


def _iter_mcap(path: Path, topics: set[str] | None, warn: Callable[[str], None],
               validate_crcs: bool = True) -> Iterator[RawMessage]:
    """Messages of one MCAP chunk by chunk in file order (each chunk in log-time order),
    surviving truncation and bad chunks (with warnings).

    Chunks are opened READ_AHEAD ahead in threads; records that order matters for (schemas,
    channels, messages outside chunks) first drain the chunks read before them.
    """
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    count = 0
    pending: deque = deque()

    def emit(rec):
        ch = channels.get(rec.channel_id)
        if ch is None or (topics is not None and ch.topic not in topics):
            return None
        return raw_of(ch, schemas.get(ch.schema_id), rec)

    def note(rec):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec

    def drain(keep: int):
        nonlocal count
        while len(pending) > keep:
            chunk, fut = pending.popleft()
            try:
                inner = _split_chunk(fut.result())
            except Exception as exc:  # noqa: BLE001 - CRC or decompression error
                warn(f"{path}: skipped a damaged chunk at log time {chunk.message_start_time} "
                     f"({reason_of(exc)})")
                continue
            for r in inner:
                if not isinstance(r, Message):
                    note(r)
            for r in _by_log_time([r for r in inner if isinstance(r, Message)]):
                raw = emit(r)
                if raw is not None:
                    count += 1
                    yield raw

    pool = ThreadPoolExecutor(READ_AHEAD, thread_name_prefix="mcap-read-ahead")
    try:
        with open(path, "rb") as f:
            records = StreamReader(f, emit_chunks=True, record_size_limit=1 << 34).records
            while True:
                try:
                    rec = next(records)
                except StopIteration:
                    break
                except (McapError, EOFError, struct.error, ValueError, OSError, MemoryError, KeyError) as exc:
                    yield from drain(0)
                    warn(f"{path}: truncated or damaged MCAP ({reason_of(exc)}): recovered {count} "
                         f"{_CUT_SHORT} last intact record")
                    break
                if isinstance(rec, Chunk):
                    pending.append((rec, pool.submit(inflate_chunk, rec, validate_crcs)))
                    yield from drain(READ_AHEAD)
                elif isinstance(rec, (Message, Schema, Channel)):
                    yield from drain(0)
                    if isinstance(rec, Message):
                        raw = emit(rec)
                        if raw is not None:
                            count += 1
                            yield raw
                    else:
                        note(rec)
                elif isinstance(rec, Footer):
                    break
            yield from drain(0)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _by_log_time(msgs: list) -> list:
    """A chunk's messages in log-time order (stable; recorders usually wrote them so already)."""
    if all(a.log_time <= b.log_time for a, b in zip(msgs, msgs[1:])):
        return msgs
    return sorted(msgs, key=lambda m: m.log_time)


def _overlapping(summary):
    """``summary`` when its MCAP's chunks overlap in log time, else None (then file
    order, chunk by chunk, is log-time order). Also None when the summary does not name every
    channel and schema (a writer with repeat_channels / repeat_schemas off): the merged read
    resolves messages through the summary alone, so the chunks are read in file order instead,
    each sorted — nothing is lost, but overlapping chunks then come one after the other."""
    if summary is None or not summary.chunk_indexes or not names_everything(summary):
        return None
    return summary if chunks_overlap(summary.chunk_indexes) else None


def _iter_mcap_merged(path: Path, summary, topics: set[str] | None, warn: Callable[[str], None],
                      validate_crcs: bool = True) -> Iterator[RawMessage]:
    """Log-time order across overlapping chunks: chunks are opened by start time and a message
    is let out once no unopened chunk can start before it (the chunk index says when)."""
    import heapq

    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message

    chunks = sorted(summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset))
    heap: list = []
    k = 0
    with open(path, "rb") as f:
        while k < len(chunks) or heap:
            while k < len(chunks) and (not heap or chunks[k].message_start_time <= heap[0][0]):
                ci = chunks[k]
                try:
                    f.seek(ci.chunk_start_offset + 1 + 8)
                    records = _split_chunk(inflate_chunk(Chunk.read(ReadDataStream(f)), validate_crcs))
                except Exception as exc:  # noqa: BLE001
                    warn(f"{path}: skipped a damaged chunk at log time {ci.message_start_time} "
                         f"({reason_of(exc)})")
                    records = []
                for i, r in enumerate(records):
                    if isinstance(r, Message):
                        ch = summary.channels.get(r.channel_id)
                        if ch is not None and (topics is None or ch.topic in topics):
                            heapq.heappush(heap, (r.log_time, k, i, ch, r))
                k += 1
            if heap:
                _, _, _, ch, r = heapq.heappop(heap)
                yield raw_of(ch, summary.schemas.get(ch.schema_id), r)


class _Bag1Source:
    def __init__(self, path: Path, warn: Callable[[str], None]) -> None:
        from rosbags.rosbag1 import Reader, ReaderError

        _check_magic(path, BAG_MAGIC, "ROS 1 bag")
        self.path = path
        self._warn = warn
        self.profile = "ros1"
        try:
            self._reader = Reader(path)
            self._reader.open()
        except ReaderError as exc:
            raise LogError(f"{path}: ROS 1 bag index is damaged or missing ({reason_of(exc)}); "
                           "rosbags cannot recover it: run `rosbag reindex` first") from None
        except Exception as exc:  # noqa: BLE001
            raise LogError(f"{path}: ROS 1 bag does not open ({reason_of(exc)})") from None

    def messages(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
        meta = {}
        for c in conns:
            m = {"md5sum": c.digest}
            if getattr(c.ext, "callerid", None):
                m["callerid"] = c.ext.callerid
            if getattr(c.ext, "latching", None):
                m["latching"] = str(c.ext.latching)
            meta[c.id] = m
        for c, t, data in _up_to_damage(self._reader.messages(connections=conns), self.path, "ROS 1", self._warn):
            yield RawMessage(c.topic, short_name(c.msgtype), "ros1msg", c.msgdef.data.encode(),
                             "ros1", meta[c.id], bytes(data), t, t, 0)


def _up_to_damage(records: Iterator, path: Path, kind: str, warn: Callable[[str], None]) -> Iterator:
    """A rosbags message iterator, stopped with a warning where the bag is damaged. rosbags
    raises ReaderError there, but also a bare AssertionError, KeyError or UnicodeDecodeError
    (random byte flips found all four), and cannot go on past it: the run keeps what came
    before, as for a cut MCAP."""
    count = 0
    try:
        for rec in records:
            yield rec
            count += 1
    except Exception as exc:  # noqa: BLE001 - see above
        warn(f"{path}: {kind} bag is damaged ({reason_of(exc) or type(exc).__name__}): "
             f"recovered {count} {_CUT_SHORT} damage")


class _Bag2RosbagsSource:
    """A ROS 2 bag read by rosbags: sqlite3 storage, and mcap storage compressed by rosbag2
    itself (file or message mode), which rosbags decompresses."""

    def __init__(self, path: Path, warn: Callable[[str], None]) -> None:
        from rosbags.rosbag2 import Reader

        self.path = path
        self._warn = warn
        self.profile = "ros2"
        try:
            self._reader = Reader(path)
            self._reader.open()
        except Exception as exc:  # noqa: BLE001
            raise LogError(f"{path}: ROS 2 bag does not open ({reason_of(exc)})") from None

    def messages(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
        info = {}
        for c in conns:
            fmt = c.msgdef.format.name
            text = c.msgdef.data if fmt in ("MSG", "IDL") else ""
            if text:
                schema = (c.msgtype, "ros2msg" if fmt == "MSG" else "ros2idl", text.encode())
            else:  # old bags store no definitions: the stock one is what was recorded
                try:
                    schema = schema_record(c.msgtype, "ros2")
                except Exception:  # noqa: BLE001
                    schema = (c.msgtype, "ros2msg", b"")
            meta = {}
            qos = getattr(c.ext, "offered_qos_profiles", None)
            if qos:
                meta["offered_qos_profiles"] = _qos_yaml(qos)
            info[c.id] = (schema, meta)
        for c, t, data in _up_to_damage(self._reader.messages(connections=conns), self.path, "ROS 2", self._warn):
            (name, enc, sdata), meta = info[c.id]
            yield RawMessage(c.topic, name, enc, sdata, "cdr", meta, bytes(data), t, t, 0)


def _qos_yaml(qos) -> str:
    try:
        from rosbags.rosbag2.metadata import dump_qos_v8  # type: ignore[attr-defined]

        return dump_qos_v8(qos)
    except Exception:  # noqa: BLE001 - older/newer rosbags: a readable rendering is enough
        return str(qos)


def _bag2_source(path: Path, warn: Callable[[str], None]):
    meta_path = path / "metadata.yaml"
    if not meta_path.is_file():
        images = sum(1 for f in path.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        hint = (f"; it holds {images} image file(s): make a log of them first (docs/your-own-log.md, "
                f"'A folder of images')") if images else ""
        raise LogError(f"{path}: a directory but not a ROS 2 bag (no metadata.yaml){hint}")
    try:
        meta = yaml.safe_load(meta_path.read_text())["rosbag2_bagfile_information"]
        storage = meta["storage_identifier"]
        files = [path / p for p in meta["relative_file_paths"]]
    except Exception as exc:  # noqa: BLE001
        raise LogError(f"{meta_path}: not a ROS 2 bag metadata file ({reason_of(exc)})") from None
    if storage == "mcap":
        missing = [p for p in files if not p.is_file()]
        if missing:
            raise LogError(f"{path}: bag file {missing[0].name} is missing")
        if (meta.get("compression_format") or "") and (meta.get("compression_mode") or "").lower() in ("file", "message"):
            # rosbag2's own compression: .mcap.zstd files, or every message compressed alone.
            # The messages copied into OUT are then the decompressed ones, as ROS reads them.
            return _Bag2RosbagsSource(path, warn)
        return _McapSource(files, warn)
    if storage == "sqlite3":
        return _Bag2RosbagsSource(path, warn)
    raise LogError(f"{path}: unsupported ROS 2 bag storage {storage!r} (sqlite3 or mcap)")


# -- the reader --------------------------------------------------------------------------------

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
            self._source = _bag2_source(p, self._warn)
        else:
            try:
                with open(p, "rb") as f:
                    head = f.read(16)
            except OSError as exc:
                raise LogError(f"{p}: cannot read ({exc.strerror})") from None
            if head.startswith(MCAP_MAGIC):
                self._source = _McapSource([p], self._warn, validate_crcs)
            elif head.startswith(BAG_MAGIC):
                self._source = _Bag1Source(p, self._warn)
            elif p.suffix == ".db3" and (p.parent / "metadata.yaml").is_file():
                self._source = _bag2_source(p.parent, self._warn)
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
        return any(_CUT_SHORT in w for w in self.warnings)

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

    def choose_topic(self, topic: str | None = None) -> str:
        """The config's topic, else the only image topic; LogError listing topics otherwise
        (and what reading found wrong with the file, if anything)."""
        images = self.image_topics()
        if topic is not None:
            if topic not in {t.topic for t in self.topics()}:
                raise self.missing(f"no topic {topic!r}; image topics: {', '.join(images) or 'none'}")
            if topic not in images:
                raise LogError(f"{self.path}: topic {topic!r} is not an image topic; image topics: "
                               f"{', '.join(images) or 'none'}")
            self._chosen = topic
            return topic
        if len(images) == 1:
            self._chosen = images[0]
            return images[0]
        if not images:
            listed = ", ".join(f"{t.topic} ({t.type})" for t in self.topics()) or "no topics at all"
            raise self.missing(f"no image topic; topics: {listed}")
        raise LogError(f"{self.path}: several image topics, choose one with `topic:`: {', '.join(images)}")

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
        _close_source(self._source)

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


def _close_source(source) -> None:
    reader = getattr(source, "_reader", None)
    if reader is not None:
        try:
            reader.close()
        except Exception:  # noqa: BLE001 - closing a read-only bag cannot lose anything
            pass


def open_log(path: Path | str, validate_crcs: bool = True) -> LogReader:
    """Open a .mcap, ROS 1 .bag or ROS 2 bag directory; LogError (one line) when it can't be.

    ``validate_crcs``: check each MCAP chunk's CRC (a bad chunk is skipped with a warning);
    off saves one CRC-32 pass over the decompressed data (zlib-ng: ~25 GB/s).
    """
    return LogReader(Path(path), validate_crcs)
