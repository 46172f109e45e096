"""The output MCAP of SPEC §7: every input message byte for byte plus the derived channels.

Written to a temporary file in the output's folder and renamed when complete, so an exception
or Ctrl-C never leaves a file at the output path. Derived channels use the input's family
(ros2msg+cdr, ros1msg+ros1, jsonschema+json, always with a schema record); publish_time =
log_time for them.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
from contextlib import contextmanager
from importlib import resources
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
from mcap.writer import CompressionType, Writer

from ..errors import LogError, add_note, io_failed
from ..files import missing_folder, widen_mode
from .annotations_cdr import (encode_diagnostic_status, encode_image_annotations, encode_servo_state,
                              encode_twist_stamped)
from .image_annotations import image_annotations
from .messages import SERVO_STATE_TYPE, STATE_SIZES, ServoState, header_dict
from .reader import RawMessage
from .schemas import (ENCODINGS, FAMILIES, FOXGLOVE_ANNOTATIONS_TYPE, full_name, schema_record, store_for, to_msg,
                      to_plain)

DERIVED_PREFIX = "/uvs/"
INPUT_PREFIX = "/input"
CMD_TOPIC = "/uvs/cmd"
STATE_TOPIC = "/uvs/state"
ANNOTATIONS_TOPIC = "/uvs/annotations"
QUALITY_TOPIC = "/uvs/quality"
QUALITY_TYPE = "diagnostic_msgs/msg/DiagnosticStatus"
CAMERA_INFO_TOPIC = "/uvs/camera_info"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
CALIBRATION_SCHEMA = "foxglove.CameraCalibration"


def copied_topic(topic: str) -> str:
    """Topic an input message is copied onto: its own, except that input /uvs/* go to /input/uvs/*,
    so that two channels never share a derived topic (SPEC §7 allows one state per frame)."""
    return INPUT_PREFIX + topic if topic.startswith(DERIVED_PREFIX) else topic


def renaming_note(renamed: dict[str, str]) -> str | None:
    """The line a run prints when it moved input topics (``OutputWriter.renamed``), None when
    it moved none: a user looking for the input's /uvs/cmd finds it under its new name."""
    if not renamed:
        return None
    old = sorted(renamed)
    return (f"the input's own {_words(old)} {'is' if len(old) == 1 else 'are'} copied onto "
            f"{_words([renamed[t] for t in old])}, so that OUT's {DERIVED_PREFIX}* are this run's alone")


def _words(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


ANNOTATIONS_SCHEMA = "foxglove.ImageAnnotations"
ANNOTATIONS_JSONSCHEMA: bytes = (
    resources.files("uvs_cli.logs").joinpath("msgs/ImageAnnotations.json").read_bytes()
)
CALIBRATION_JSONSCHEMA: bytes = (
    resources.files("uvs_cli.logs").joinpath("msgs/CameraCalibration.json").read_bytes()
)
# "auto": zstd for what this writer compresses itself; an input copied as it is keeps its own
_COMPRESSION = {"auto": CompressionType.ZSTD, "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_PROFILES = {"ros2": "ros2", "ros1": "ros1", "json": ""}


def _uvs_version() -> str:
    try:
        from importlib.metadata import version

        return version("uvs-cli")
    except Exception:  # noqa: BLE001 - running from a source tree without metadata
        return "0+unknown"


def check_output_path(out: Path, log: Path) -> None:
    """LogError when OUT is the input itself or lies inside a ROS 2 bag directory given as input."""
    out_r, log_r = Path(out).resolve(), Path(log).resolve()
    if out_r == log_r:
        raise LogError(f"{out}: OUT may not be the input log (the input is never modified)")
    if log_r.is_dir() and log_r in out_r.parents:
        raise LogError(f"{out}: OUT may not be inside the input bag directory {log}")


def _fdatasync_quietly(fd: int) -> None:
    """fdatasync for OutputWriter.sync_some's thread: a failure here is not OUT's verdict (the
    final fsync before the rename is, in the writer's own thread, and raises)."""
    try:
        os.fdatasync(fd)
    except OSError:
        pass


class OutputWriter:
    """Context manager writing one output MCAP (SPEC §7).

    ``family`` is "ros2", "ros1" or "json" (the input image channel's family); ``compression``
    "zstd" (default), "lz4" or "none". ``log`` (optional) is the input, checked against ``path``
    by :func:`check_output_path`. ``profile`` defaults to the family's MCAP profile.

    ``json_annotations``: /uvs/annotations as ``foxglove.ImageAnnotations`` json (SPEC §7) in
    every family. Default: only in the json family; in the ros1/ros2 families the same message
    is written as ``foxglove_msgs/msg/ImageAnnotations`` (Foxglove shows both) because a single
    jsonschema channel makes the whole file unreadable for rosbags (its MCAP storage raises on
    any schema encoding other than ros2msg/ros2idl).

    ``shown_as``: the file write errors name, when ``path`` is an intermediate the user never
    named (``uvs simulate --format rosbag1`` writes an MCAP first, then the bag).
    """

    def __init__(
        self,
        path: Path | str,
        family: str,
        compression: str = "zstd",
        *,
        log: Path | str | None = None,
        profile: str | None = None,
        chunk_size: int = 4 * 1024 * 1024,
        json_annotations: bool | None = None,
        shown_as: Path | str | None = None,
    ) -> None:
        if family not in FAMILIES:
            raise LogError(f"{path}: unknown output family {family!r} (ros2, ros1 or json)")
        if compression not in _COMPRESSION:
            raise LogError(f"{path}: unknown compression {compression!r} (auto, zstd, lz4 or none)")
        self.path = Path(path)
        self._shown = Path(shown_as) if shown_as is not None else self.path
        if log is not None:
            check_output_path(self.path, Path(log))
        self.family = family
        self.compression = compression
        self.json_annotations = family == "json" if json_annotations is None else json_annotations
        self._profile = _PROFILES[family] if profile is None else profile
        self._chunk_size = chunk_size
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[tuple, int] = {}
        self._derived: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._state_metadata: dict[str, str] | None = None
        self._tmp: Path | None = None
        self._file = None
        self._writer: Writer | None = None
        self._splicer = None  # logs.passthrough.Splicer while the input is copied as it is
        self.renamed: dict[str, str] = {}  # input topic -> the topic it was copied onto, where they differ
        self.count = 0
        self._synced = 0  # bytes of the temporary file handed to the disk (sync_some)
        self._syncer: threading.Thread | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    @contextmanager
    def _writing(self) -> Iterator[None]:
        """A full disk, a file-size limit or an I/O error is the user's to fix: one line naming
        OUT (exit 2), not an internal error; the caller's exit path removes the partial file."""
        try:
            yield
        except OSError as exc:
            raise io_failed(self._shown, "cannot write OUT", exc) from None

    def open(self) -> "OutputWriter":
        folder = self.path.parent if str(self.path.parent) else Path(".")
        why = missing_folder(self.path)
        if why:
            raise LogError(f"{self.path}: {why}")
        try:
            with self._writing():
                fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=folder)
                self._tmp = Path(tmp)
                self._file = os.fdopen(fd, "wb")
                widen_mode(fd)  # the mode open() would give OUT, not mkstemp's 0600
                self._writer = Writer(self._file, chunk_size=self._chunk_size,
                                      compression=_COMPRESSION[self.compression])
                self._writer.start(profile=self._profile, library=f"uvs {_uvs_version()}")
        except BaseException:
            self.abort()  # __exit__ does not run when __enter__ fails
            raise
        return self

    def close(self) -> Path:
        """Finish the MCAP (summary, footer) and rename it onto the output path."""
        assert self._writer is not None and self._file is not None and self._tmp is not None
        self._join_syncer()
        with self._writing():
            if self._splicer is not None:
                self._writer.flush()
                self.count += self._splicer.finish()
                self._splicer = None
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            os.replace(self._tmp, self.path)
        self._writer = self._file = self._tmp = None
        return self.path

    def sync_some(self, every: int = 8 * 1024 * 1024) -> None:
        """Start putting what was written so far on disk once ``every`` more bytes are written.
        OUT is fsynced before its rename (a crash never leaves a renamed but empty file);
        syncing as it grows, while the frames are computed, leaves that final fsync only the
        last few MB instead of the whole file (a copied 130 MB log: 0.2 s saved). The sync runs
        in a thread of its own, one at a time: the disk works while this thread goes on
        writing (a 130 MB copy spends some 0.25 s waiting on it)."""
        if self._file is None or (self._syncer is not None and self._syncer.is_alive()):
            return
        with self._writing():
            if self._file.tell() - self._synced < every:
                return
            self._file.flush()
            self._synced = self._file.tell()
            fd = self._file.fileno()
        self._syncer = threading.Thread(target=_fdatasync_quietly, args=(fd,), name="uvs-sync", daemon=True)
        self._syncer.start()

    def _join_syncer(self) -> None:
        if self._syncer is not None:
            self._syncer.join()
            self._syncer = None

    def abort(self) -> None:
        """Drop the partial file; nothing appears at the output path."""
        self._join_syncer()  # before the file (and its descriptor number) goes
        if self._splicer is not None:
            self._splicer.close()
            self._splicer = None
        if self._file is not None:
            try:
                self._file.close()
            finally:
                self._file = None
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
            self._tmp = None
        self._writer = None

    def __enter__(self) -> "OutputWriter":
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            try:
                self.close()
            except BaseException:
                self.abort()
                raise
        else:  # includes KeyboardInterrupt
            self.abort()
            if isinstance(exc, KeyboardInterrupt):
                # for the interrupted command's one line: what it did not write
                add_note(exc, f"{self._shown} not written")

    # -- registration ------------------------------------------------------------------------
    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        if not name and not encoding and not data:
            return 0  # schemaless channel
        key = (name, encoding, bytes(data))
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(name=name, encoding=encoding, data=bytes(data))
        return self._schemas[key]

    def _channel_id(self, topic: str, schema_id: int, message_encoding: str, metadata: dict) -> int:
        key = (topic, schema_id, message_encoding, tuple(sorted(metadata.items())))
        if key not in self._channels:
            self._channels[key] = self._writer.register_channel(
                topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                metadata=dict(metadata))
        return self._channels[key]

    def _derived_channel(self, topic: str, type_name: str, metadata: dict | None = None) -> int:
        if topic not in self._derived:
            if type_name == ANNOTATIONS_SCHEMA:
                sid = self._schema_id(ANNOTATIONS_SCHEMA, "jsonschema", ANNOTATIONS_JSONSCHEMA)
                enc = "json"
            elif type_name == CALIBRATION_SCHEMA:
                sid = self._schema_id(CALIBRATION_SCHEMA, "jsonschema", CALIBRATION_JSONSCHEMA)
                enc = "json"
            else:
                sid = self._schema_id(*schema_record(type_name, self.family))
                enc = ENCODINGS[self.family][1]
            self._derived[topic] = self._channel_id(topic, sid, enc, {str(k): str(v) for k, v in (metadata or {}).items()})
        return self._derived[topic]

    def _add(self, channel_id: int, log_time_ns: int, data: bytes, publish_time_ns: int | None = None) -> None:
        seq = self._seq.get(channel_id, 0)
        self._seq[channel_id] = seq + 1
        with self._writing():
            self._writer.add_message(channel_id=channel_id, log_time=int(log_time_ns), data=data,
                                     publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                                     sequence=seq & 0xFFFFFFFF)
        self.count += 1

    def encode(self, type_name: str, msg: dict | Any) -> bytes:
        """The bytes ``write_message`` would store for ``msg`` in this writer's family."""
        return self._encode(type_name, msg)

    def _encode(self, type_name: str, msg: dict | Any) -> bytes:
        ts = store_for(self.family, full_name(type_name))
        obj = to_msg(ts, type_name, msg)
        if self.family == "ros2":
            return bytes(ts.serialize_cdr(obj, obj.__msgtype__))
        if self.family == "ros1":
            return bytes(ts.serialize_ros1(obj, obj.__msgtype__))
        return json.dumps(to_plain(obj, b64=True), separators=(",", ":")).encode()

    # -- public API --------------------------------------------------------------------------
    def copy(self, raw: RawMessage) -> None:
        """Copy one input message byte for byte on its own topic, schema and channel metadata.

        An input that already holds derived channels (an earlier replay, a ``uvs simulate`` log) has
        them moved to ``/input/uvs/...`` (see ``copied_topic``): bytes, schema, metadata and times are
        kept, and this run's ``/uvs/*`` stay the only ones a reader, ``uvs diff`` or Foxglove sees."""
        sid = self._schema_id(raw.schema_name or "", raw.schema_encoding or "", raw.schema_data or b"")
        topic = copied_topic(raw.topic)
        if topic != raw.topic:
            self.renamed[raw.topic] = topic
        cid = self._channel_id(topic, sid, raw.message_encoding, dict(raw.channel_metadata or {}))
        with self._writing():
            self._writer.add_message(channel_id=cid, log_time=int(raw.log_time), data=bytes(raw.data),
                                     publish_time=int(raw.publish_time), sequence=int(raw.sequence) & 0xFFFFFFFF)
        self.count += 1

    def plan_copy_as_is(self, path: Path, summary: Any) -> Any:
        """How to copy the MCAP ``path`` (with its ``summary``) as it is, chunks and all
        (logs.passthrough.plan), or None when that input, or this writer, does not allow it."""
        from .passthrough import plan

        return plan(path, summary, self._writer)

    def copy_as_is(self, plan, warn):
        """Start copying the whole input of ``plan`` (logs.passthrough.plan) as it is, chunks
        and all: before anything else is written. Returns the Splicer: ``copy_until(offset)``
        as the replay goes (through ``splice_until``), and ``close`` copies the rest."""
        from .passthrough import Splicer, reserve_ids

        reserve_ids(self._writer, plan)
        self._splicer = Splicer(self._writer, self._file, plan, warn)
        return self._splicer

    def note_checked(self, checked: dict) -> None:
        """Chunks of the input whose CRC was checked already (see Splicer.note_checked)."""
        if self._splicer is not None:
            self._splicer.note_checked(checked)

    def splice_until(self, offset: int) -> None:
        """Copy the input's records that start before ``offset`` (after ``copy_as_is``)."""
        if self._splicer.pos >= min(offset, self._splicer.p.data_end):
            return
        with self._writing():
            self._writer.flush()  # the derived chunk so far goes first: offsets stay exact
            self._splicer.copy_until(offset)

    def write_cmd(self, stamp_ns: int, log_time_ns: int, frame_id: str,
                  v: Sequence[float], w: Sequence[float]) -> None:
        """/uvs/cmd geometry_msgs/TwistStamped: linear = v_c, angular = ω_c (frame F), image header."""
        v = np.asarray(v, dtype=np.float64).reshape(3)
        w = np.asarray(w, dtype=np.float64).reshape(3)
        msg = {
            "header": header_dict(stamp_ns, frame_id),
            "twist": {"linear": dict(zip("xyz", v.tolist())), "angular": dict(zip("xyz", w.tolist()))},
        }
        data = (encode_twist_stamped(msg) if self.family == "ros2"
                else self._encode("geometry_msgs/msg/TwistStamped", msg))
        self._add(self._derived_channel(CMD_TOPIC, "geometry_msgs/msg/TwistStamped"), log_time_ns, data)

    def set_state_metadata(self, metadata: dict) -> None:
        """Metadata of the /uvs/state channel (uvs_version is added); only before the first state."""
        meta = {"uvs_version": _uvs_version()}
        meta.update({str(k): str(v) for k, v in metadata.items()})
        self._state_metadata = meta

    def write_state(self, stamp_ns: int, log_time_ns: int, frame_id: str,
                    state: ServoState, metadata: dict | None = None) -> None:
        """/uvs/state uvs_msgs/ServoState. ``metadata`` (estimator, config_sha256, target_sha256, …)
        goes on the channel when it is first written; later values are ignored (MCAP channels are
        immutable). The header is (stamp_ns, frame_id) given here."""
        if STATE_TOPIC not in self._derived:
            if self._state_metadata is None or metadata:
                self.set_state_metadata(metadata or {})
            self._derived_channel(STATE_TOPIC, SERVO_STATE_TYPE, self._state_metadata)
        d = state.to_ros_dict()
        d["header"] = header_dict(stamp_ns, frame_id)
        data = encode_servo_state(d, STATE_SIZES) if self.family == "ros2" else self._encode(SERVO_STATE_TYPE, d)
        self._add(self._derived[STATE_TOPIC], log_time_ns, data)

    def write_quality(self, log_time_ns: int, status: dict | bytes) -> None:
        """/uvs/quality diagnostic_msgs/DiagnosticStatus (SPEC §7) in the writer's family:
        ``status`` is {level, name, message, hardware_id, values: [{key, value}]} (or what
        ``quality_message`` made of it). The type has no header: the message is tied to its
        image by log time."""
        data = self.quality_message(status)
        if not isinstance(data, bytes):
            data = self._encode(QUALITY_TYPE, data)
        self._add(self._derived_channel(QUALITY_TOPIC, QUALITY_TYPE), log_time_ns, data)

    def quality_message(self, status: dict | bytes) -> dict | bytes:
        """write_quality's bytes for ``status`` where they need nothing of the writer's state
        (ros2: the same bytes as rosbags', ~10x faster, annotations_cdr), so any thread may make
        them; else ``status`` as it is."""
        if isinstance(status, bytes) or self.family != "ros2":
            return status
        return encode_diagnostic_status(status)

    def write_camera_info(self, stamp_ns: int, log_time_ns: int, frame_id: str, K: Any,
                          size: tuple[int, int] | None) -> None:
        """/uvs/camera_info (SPEC §7): the camera matrix uvs estimated, K = Â row-major, no
        distortion (D empty), P = [Â | 0], of an image ``size`` (width, height):
        sensor_msgs/CameraInfo in the ROS families, foxglove.CameraCalibration in json."""
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        k = K.reshape(9).tolist()
        p = np.hstack([K, np.zeros((3, 1))]).reshape(12).tolist()
        r = np.eye(3).reshape(9).tolist()
        w, h = (int(size[0]), int(size[1])) if size is not None else (0, 0)
        if self.family == "json":
            msg = {"timestamp": {"sec": int(stamp_ns) // 10**9, "nsec": int(stamp_ns) % 10**9},
                   "frame_id": frame_id, "width": w, "height": h, "distortion_model": "",
                   "D": [], "K": k, "R": r, "P": p}
            self._add(self._derived_channel(CAMERA_INFO_TOPIC, CALIBRATION_SCHEMA), log_time_ns,
                      json.dumps(msg, separators=(",", ":")).encode())
            return
        msg = {"header": header_dict(stamp_ns, frame_id), "height": h, "width": w,
               "distortion_model": "", "d": np.zeros(0), "k": np.asarray(k), "r": np.asarray(r),
               "p": np.asarray(p), "binning_x": 0, "binning_y": 0,
               "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}
        self._add(self._derived_channel(CAMERA_INFO_TOPIC, CAMERA_INFO_TYPE), log_time_ns,
                  self._encode(CAMERA_INFO_TYPE, msg))

    def write_annotations(self, stamp_ns: int, log_time_ns: int, ann: dict | bytes) -> None:
        """/uvs/annotations foxglove.ImageAnnotations (json in every family). ``ann`` is the
        message dict (see :func:`make_annotations`), or what ``annotations_message`` made of it."""
        data = self.annotations_message(ann)
        if self.json_annotations:
            assert isinstance(data, bytes)
            self._add(self._derived_channel(ANNOTATIONS_TOPIC, ANNOTATIONS_SCHEMA), log_time_ns, data)
            return
        if not isinstance(data, bytes):
            data = self._encode(FOXGLOVE_ANNOTATIONS_TYPE, _ros_times(data))
        self._add(self._derived_channel(ANNOTATIONS_TOPIC, FOXGLOVE_ANNOTATIONS_TYPE), log_time_ns, data)

    def annotations_message(self, ann: dict | bytes) -> dict | bytes:
        """write_annotations' bytes for ``ann`` where they need nothing of the writer's state
        (json; ros2: the same bytes as rosbags', ~10x faster, annotations_cdr), so any thread
        may make them, and a few kB wait in a queue instead of ~30 kB of dicts; else ``ann``."""
        if isinstance(ann, bytes):
            return ann
        if self.json_annotations:
            return json.dumps(ann, separators=(",", ":"), default=_json_default).encode()
        return encode_image_annotations(ann) if self.family == "ros2" else ann

    def write_message(self, topic: str, type_name: str, msg: dict | Any, log_time_ns: int,
                      publish_time_ns: int | None = None, metadata: dict | None = None) -> None:
        """Any ROS type of the stock stores (sensor_msgs/Image, sensor_msgs/CompressedImage,
        geometry_msgs/PoseStamped, sensor_msgs/CameraInfo, …) as a ROS 2 shaped dict, in the
        writer's family. uint8[] fields take bytes or numpy arrays. For the simulator's logs."""
        if topic not in self._derived:
            self._derived_channel(topic, type_name, metadata)
        self._add(self._derived[topic], log_time_ns, self._encode(type_name, msg), publish_time_ns)


def _ros_times(d):
    """foxglove json times {sec, nsec} -> builtin_interfaces/Time {sec, nanosec}."""
    if isinstance(d, dict):
        if "nsec" in d and "sec" in d and len(d) == 2:
            return {"sec": d["sec"], "nanosec": d["nsec"]}
        return {k: _ros_times(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_ros_times(v) for v in d]
    return d


def _json_default(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serializable: {type(x).__name__}")


def make_annotations(stamp_ns: int, points: np.ndarray | None, lines: Sequence[np.ndarray] = (),
                     size: tuple[int, int] | None = None) -> dict:
    """foxglove.ImageAnnotations of the four points O_1..O_4 and fitted lines, drawn as the
    replay draws them (logs.image_annotations, the one builder of that message).

    ``lines`` are homogeneous 3-vectors l (lᵀp = 0); each is clipped to the image ``size``
    (w, h) and drawn as a segment of a LINE_LIST. Without ``size`` lines are skipped.
    """
    return image_annotations(stamp_ns, points=points, lines=lines, size=size, outline=False)
