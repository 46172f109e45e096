"""Where a log's messages come from, one source per kind, each yielding RawMessage records in
log-time order: MCAP files (the mcap library's record stream, chunk by chunk, damage-tolerant),
ROS 1 bags and ROS 2 bags (rosbags; a ROS 2 bag with mcap storage is read as its MCAP files).
A truncated or unfinished MCAP yields every message up to its last intact record and a chunk
with a CRC error is skipped, each with a warning; a damaged bag is read up to the damage.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import yaml

from ..errors import LogError
from ..files import IMAGE_SUFFIXES
from .images import image_kind
from .mcap_chunks import RawMessage, names_everything, reason_of
from .mcap_stream import CUT_SHORT, PASSED_OVER, iter_mcap, iter_mcap_merged, overlapping
from .schemas import schema_record, short_name

__all__ = ["MCAP_MAGIC", "BAG_MAGIC", "CUT_SHORT", "TopicInfo", "McapSource", "Bag1Source",
           "Bag2RosbagsSource", "bag2_source", "check_magic", "close_source"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
BAG_MAGIC = b"#ROSBAG V2.0\n"
# in the warning of a log whose reading stopped at damage, after the count of messages recovered
# (LogReader.cut_short looks for it)


@dataclass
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



class McapSource:
    """Sequential, damage-tolerant reading of one or more MCAP files."""

    def __init__(self, paths: list[Path], warn: Callable[[str], None], validate_crcs: bool = True) -> None:
        self.paths = paths
        self._warn = warn
        self.validate_crcs = validate_crcs
        self._summaries: dict = {}
        self.profile = ""
        for p in paths:
            check_magic(p, MCAP_MAGIC, "MCAP")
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
            merged = overlapping(self.summary(p))
            if merged is not None:
                yield from iter_mcap_merged(p, merged, topics, self._warn, self.validate_crcs)
            else:
                yield from iter_mcap(p, topics, self._warn, self.validate_crcs, self.summary(p))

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


def check_magic(path: Path, magic: bytes, what: str) -> None:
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


class Bag1Source:
    """A ROS 1 bag read by rosbags, or, where its index is missing or damaged (a recording that
    never closed its bag), record by record (logs.bag1_scan: what `rosbag reindex` recovers)."""

    def __init__(self, path: Path, warn: Callable[[str], None]) -> None:
        from rosbags.rosbag1 import Reader, ReaderError

        check_magic(path, BAG_MAGIC, "ROS 1 bag")
        self.path = path
        self._warn = warn
        self.profile = "ros1"
        self._scan = False
        self._reader = None     # each pass opens its own (messages)
        try:
            with Reader(path):      # the index reads: rosbags reads the bag
                pass
        except ReaderError as exc:
            from .bag1_scan import has_bag_header

            if not has_bag_header(path):
                raise LogError(f"{path}: ROS 1 bag does not open ({reason_of(exc)}), and its first "
                               f"record is no bag header") from None
            self._scan = True
            warn(f"{path}: ROS 1 bag index is missing or damaged (a recording that did not close "
                 f"its bag?): read record by record instead, as `rosbag reindex` would")
        except Exception as exc:  # noqa: BLE001
            raise LogError(f"{path}: ROS 1 bag does not open ({reason_of(exc)})") from None

    def messages(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        if self._scan:
            yield from self._scanned(topics)
            return
        from rosbags.rosbag1 import Reader

        # a reader each pass: one that met damage is left closed, and the next pass (the
        # desired image, the frames) would read nothing
        last: tuple[int, int] | None = None     # the last log time read, and how many at it
        count = 0
        try:
            with Reader(self.path) as reader:
                conns = [c for c in reader.connections if topics is None or c.topic in topics]
                meta = {c.id: _bag1_metadata(c.digest, getattr(c.ext, "callerid", None),
                                             getattr(c.ext, "latching", None)) for c in conns}
                for c, t, data in reader.messages(connections=conns):
                    yield _bag1_raw(c.topic, c.msgtype, c.msgdef.data, meta[c.id], bytes(data), t)
                    count += 1
                    last = (t, last[1] + 1) if last is not None and last[0] == t else (t, 1)
        except Exception as exc:  # noqa: BLE001 - rosbags' ReaderError, and bare AssertionError, KeyError, ...
            # rosbags stops at damage and cannot go on: the rest is read record by record, past it
            self._warn(f"{self.path}: ROS 1 bag is damaged ({reason_of(exc) or type(exc).__name__}) "
                       f"after {count} messages: the rest read record by record, past the damage")
            yield from self._scanned(topics, after=last)

    def _scanned(self, topics: set[str] | None, after: tuple[int, int] | None = None) -> Iterator[RawMessage]:
        """The messages read record by record (logs.bag1_scan); ``after``: (log time, n) of what
        rosbags gave already, in time order: only later ones, and those past the first n at that
        time."""
        from .bag1_scan import Scan

        scan = Scan(self.path)
        seen_at = 0
        for c, t, data in scan:
            if topics is not None and c.topic not in topics:
                continue
            if after is not None and t <= after[0]:
                if t < after[0]:
                    continue
                seen_at += 1
                if seen_at <= after[1]:
                    continue
            yield _bag1_raw(c.topic, c.msgtype, c.msgdef, _bag1_metadata(c.md5sum, c.callerid, c.latching),
                            data, t)
        if scan.skipped_records:
            self._warn(f"{self.path}: ROS 1 bag: {scan.skipped_records} record(s) with a damaged header "
                       f"inside a chunk {PASSED_OVER} (a message each at most); the rest of the chunk was read")
        if scan.skipped:
            self._warn(f"{self.path}: ROS 1 bag: {scan.skipped} chunk(s) damaged inside {PASSED_OVER}, "
                       f"and their messages lost")
        if not scan.complete and scan.data_whole:
            self._warn(f"{self.path}: ROS 1 bag's index (after its messages) is cut short or damaged: "
                       f"every message was read ({scan.count}), record by record")
        elif not scan.complete:
            self._warn(f"{self.path}: ROS 1 bag does not end whole (cut short, never closed by its "
                       f"recorder, or its index damaged): recovered {scan.count} {CUT_SHORT} last "
                       f"whole record")


def _bag1_metadata(md5sum: str, callerid: str | None, latching: object) -> dict[str, str]:
    """A ROS 1 connection's channel metadata as an MCAP of it carries it: md5sum, and callerid
    and latching where set."""
    meta = {"md5sum": md5sum}
    if callerid:
        meta["callerid"] = callerid
    if latching:
        meta["latching"] = str(latching)
    return meta


def _bag1_raw(topic: str, msgtype: str, msgdef: str, meta: dict[str, str], data: bytes, t: int) -> RawMessage:
    """One message of a ROS 1 bag (rosbags' or the record scan's) as a RawMessage."""
    return RawMessage(topic, short_name(msgtype), "ros1msg", msgdef.encode(), "ros1", meta, data, t, t, 0)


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
             f"recovered {count} {CUT_SHORT} damage")


class Bag2RosbagsSource:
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


def bag2_source(path: Path, warn: Callable[[str], None]):
    meta_path = path / "metadata.yaml"
    if not meta_path.is_file():
        images = sum(1 for f in path.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        mcaps = sorted(f.name for f in path.iterdir() if f.suffix == ".mcap")
        db3 = any(f.suffix == ".db3" for f in path.iterdir())
        hint = (f"; it holds {images} image file(s): make a log of them first (docs/your-own-log.md, "
                f"'A folder of images')") if images else ""
        if mcaps:       # a recording stopped before rosbag2 wrote metadata.yaml: its MCAP reads alone
            hint = (f"; a recording stopped before it was written? give its MCAP file as LOG "
                    f"({path / mcaps[0]}), or run `ros2 bag reindex {path}`")
        elif db3:
            hint = f"; a recording stopped before it was written? run `ros2 bag reindex {path}`"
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
            return Bag2RosbagsSource(path, warn)
        return McapSource(files, warn)
    if storage == "sqlite3":
        return Bag2RosbagsSource(path, warn)
    raise LogError(f"{path}: unsupported ROS 2 bag storage {storage!r} (sqlite3 or mcap)")


def close_source(source) -> None:
    reader = getattr(source, "_reader", None)
    if reader is not None:
        try:
            reader.close()
        except Exception:  # noqa: BLE001 - closing a read-only bag cannot lose anything
            pass
