#!/usr/bin/env python3
"""Benchmark of the logs layer (issue #3): read + decode throughput against bare iteration with
the mcap reader plus the bare image decode, and write throughput against the bare mcap writer.

    python bench/bench_logs.py [--frames 300] [--repeat 11] [--size 640x480]

Each case is timed ``repeat`` times, interleaved, and the medians are compared in the same run.
"bare" = mcap ``make_reader().iter_messages()`` + rosbags ``deserialize_cdr`` with a prebuilt
store + the minimal numpy/cv2 pixel step (reshape+copy, cvtColor, imdecode).
Writes bench/results/logs.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rosbags.typesys import Stores, get_typestore

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uvs_cli.logs.messages import ServoState  # noqa: E402
from uvs_cli.logs.reader import open_log  # noqa: E402
from uvs_cli.logs.writer import OutputWriter, make_annotations  # noqa: E402

TS = get_typestore(Stores.ROS2_HUMBLE)
AIM_READ_RATIO = 1.2  # issue #3: the reader under 1.2x bare iteration + decode


def make_log(path: Path, encoding: str, n: int, w: int, h: int) -> int:
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), (0, 0), 3)
    Header, Time = TS.types["std_msgs/msg/Header"], TS.types["builtin_interfaces/msg/Time"]
    compressed = encoding in ("jpeg", "png")
    name = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    total = 0
    with open(path, "wb") as f:
        wr = Writer(f, compression=CompressionType.ZSTD)
        wr.start("ros2", "bench")
        sid = wr.register_schema(name, "ros2msg", TS.generate_msgdef(name, ros_version=2)[0].encode())
        ch = wr.register_channel("/cam", "cdr", sid)
        for k in range(n):
            img = np.roll(base, k, axis=1)
            t = 10**18 + k * 33_333_333
            hdr = Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id="cam")
            if compressed:
                buf = cv2.imencode(".jpg" if encoding == "jpeg" else ".png", img)[1]
                msg = TS.types[name](header=hdr, format=encoding, data=buf.reshape(-1))
            else:
                px = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if encoding == "mono8" else img[..., ::-1].copy()
                msg = TS.types[name](header=hdr, height=h, width=w, encoding=encoding, is_bigendian=0,
                                     step=px.strides[0], data=px.reshape(-1))
            data = bytes(TS.serialize_cdr(msg, name))
            total += len(data)
            wr.add_message(ch, log_time=t, data=data, publish_time=t)
        wr.finish()
    return total


def work(img: np.ndarray) -> None:
    """A stand-in for the per-frame consumer (detection): a few ms of OpenCV on the pixels."""
    cv2.GaussianBlur(img, (0, 0), 4)


def bare_read(path: Path, encoding: str, consume=None) -> int:
    n = 0
    with open(path, "rb") as f:
        for sch, _, m in make_reader(f).iter_messages():
            msg = TS.deserialize_cdr(m.data, sch.name)
            if encoding == "mono8":
                img = msg.data.reshape(msg.height, msg.step)[:, : msg.width].copy()
            elif encoding == "rgb8":
                img = cv2.cvtColor(msg.data.reshape(msg.height, msg.width, 3), cv2.COLOR_RGB2BGR)
            else:
                img = cv2.imdecode(msg.data, cv2.IMREAD_UNCHANGED)
            n += img is not None
            if consume:
                consume(img)
    return n


def bare_iter(path: Path) -> int:
    with open(path, "rb") as f:
        return sum(len(m.data) > 0 for _, _, m in make_reader(f).iter_messages())


def ours_read(path: Path, validate_crcs: bool = True, consume=None) -> int:
    n = 0
    for fr in open_log(path, validate_crcs).iter_frames("/cam"):
        n += fr.status == "ok"
        if consume:
            consume(fr.image)
    return n


def ours_read_raw(path: Path) -> int:
    """The reader's part alone: messages + header parse, pixels left to workers (decode=False)."""
    return sum(fr.status == "ok" for fr in open_log(path).iter_frames("/cam", decode=False))


def state(k: int, t: int) -> ServoState:
    return ServoState(t, "cam", True, "ok", np.ones(3), 1.0, np.zeros(3), np.eye(3), np.ones(4),
                      np.arange(8.0), np.tile([1.0, 0, 0], 4), np.full(15, k), np.zeros(13), np.zeros(5))


def ours_write(src: Path, out: Path, compression: str) -> int:
    reader = open_log(src)
    with OutputWriter(out, "ros2", compression) as w:
        for k, (raw, fr) in enumerate(reader.iter_all("/cam", decode=False)):
            w.copy(raw)
            if fr is not None:
                w.write_cmd(fr.stamp_ns, fr.log_time_ns, fr.frame_id, np.ones(3), np.ones(3))
                w.write_state(fr.stamp_ns, fr.log_time_ns, fr.frame_id, state(k, fr.stamp_ns), {"estimator": "best"})
                w.write_annotations(fr.stamp_ns, fr.log_time_ns, make_annotations(fr.stamp_ns, np.zeros((4, 2))))
    out.unlink()
    return k + 1


def ours_copy(src: Path, out: Path, compression: str) -> int:
    n = 0
    with OutputWriter(out, "ros2", compression) as w:
        for raw in open_log(src).iter_raw():
            w.copy(raw)
            n += 1
    out.unlink()
    return n


def bare_write(src: Path, out: Path, compression: str) -> int:
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}[compression]
    n = 0
    with open(src, "rb") as f, open(out, "wb") as g:
        w = Writer(g, compression=comp)
        w.start("ros2", "bench")
        chans = {}
        for sch, ch, m in make_reader(f).iter_messages():
            if ch.id not in chans:
                chans[ch.id] = w.register_channel(ch.topic, ch.message_encoding,
                                                  w.register_schema(sch.name, sch.encoding, sch.data), ch.metadata)
            w.add_message(chans[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
            n += 1
        w.finish()
    out.unlink()
    return n


def derived_costs(tmp: Path, repeat: int, n: int = 300) -> dict[str, float]:
    """Median µs per derived message (after the one-time schema/serializer set-up), per family."""
    st = state(0, 1)
    ann = make_annotations(1, np.zeros((4, 2)), [np.array([1.0, 0, -3])] * 4, (640, 480))
    out = {}
    for family in ("ros2", "ros1", "json"):
        with OutputWriter(tmp / f"d_{family}.mcap", family) as w:
            calls = {"cmd": lambda: w.write_cmd(1, 1, "c", np.ones(3), np.ones(3)),
                     "state": lambda: w.write_state(1, 1, "c", st, {"estimator": "best"}),
                     "annotations": lambda: w.write_annotations(1, 1, ann)}
            for name, fn in calls.items():
                fn()
                runs = []
                for _ in range(repeat):
                    t0 = time.perf_counter()
                    for _ in range(n):
                        fn()
                    runs.append((time.perf_counter() - t0) / n * 1e6)
                out[f"{family} {name}"] = statistics.median(runs)
    return out


def timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def main() -> int:
    """Exit status 1 when the reader misses the issue's aim."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=11)
    ap.add_argument("--size", default="640x480")
    args = ap.parse_args()
    w, h = map(int, args.size.split("x"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for enc in ("mono8", "rgb8", "jpeg"):
            log = tmp / f"{enc}.mcap"
            nbytes = make_log(log, enc, args.frames, w, h)
            cases = {"bare iteration": (bare_iter, log), "bare iteration + decode": (bare_read, log, enc),
                     "uvs reader (iter_frames)": (ours_read, log),
                     "uvs reader, chunk CRC check off": (ours_read, log, False),
                     "uvs reader, decode=False (pipeline mode)": (ours_read_raw, log),
                     "bare iteration + decode + consumer": (bare_read, log, enc, work),
                     "uvs reader + consumer": (ours_read, log, True, work)}
            times = {k: [] for k in cases}
            for _ in range(args.repeat):
                for k, (fn, *a) in cases.items():
                    times[k].append(timed(fn, *a))
            med = {k: statistics.median(v) for k, v in times.items()}
            for k in cases:
                ref = ("bare iteration + decode + consumer" if "consumer" in k
                       else "bare iteration" if "decode=False" in k else "bare iteration + decode")
                rows.append(("read", enc, k, med[k], nbytes / med[k] / 1e6, args.frames / med[k],
                             med[k] / med[ref]))
            if enc == "mono8":
                for comp in ("zstd", "lz4"):
                    wc = {"bare mcap writer (copy)": (bare_write, log, tmp / "b.mcap", comp),
                          "uvs reader + OutputWriter (copy only)": (ours_copy, log, tmp / "c.mcap", comp),
                          "uvs OutputWriter (copy + cmd/state/annotations)": (ours_write, log, tmp / "o.mcap", comp)}
                    wt = {k: [] for k in wc}
                    for _ in range(args.repeat):
                        for k, (fn, *a) in wc.items():
                            wt[k].append(timed(fn, *a))
                    wm = {k: statistics.median(v) for k, v in wt.items()}
                    for k in wc:
                        rows.append((f"write {comp}", enc, k, wm[k], nbytes / wm[k] / 1e6, args.frames / wm[k],
                                     wm[k] / wm["bare mcap writer (copy)"]))
        costs = derived_costs(tmp, args.repeat)
    lines = [
        "# logs layer benchmark",
        "",
        f"{args.frames} frames of {w}x{h} per log (ros2 cdr, zstd chunks), median of {args.repeat} interleaved runs,",
        "`python bench/bench_logs.py` on this machine (shared, 2 cores). MB/s counts serialized image message bytes.",
        "Read ratio: against bare iteration + decode (decode=False row: against bare iteration; \"+ consumer\" rows: against bare + decode + the same consumer, a",
        "GaussianBlur sigma 4 per frame standing in for detection); write ratio: against the bare mcap writer copying",
        "the same input (the uvs writer also serializes one /uvs/cmd, /uvs/state and /uvs/annotations per frame).",
        "",
        "| op | encoding | case | median s | MB/s | frames/s | ratio |",
        "|---|---|---|---:|---:|---:|---:|",
    ]
    for op, enc, case, s, mbs, fps, ratio in rows:
        lines.append(f"| {op} | {enc} | {case} | {s:.3f} | {mbs:.0f} | {fps:.0f} | {ratio:.2f} |")
    lines += ["", "Derived messages: median µs per message written (serialize + add to the chunk).", "",
              "| family message | µs |", "|---|---:|"]
    lines += [f"| {k} | {v:.0f} |" for k, v in costs.items()]
    verdict = {enc: ratio for op, enc, case, _, _, _, ratio in rows
               if op == "read" and case == "uvs reader (iter_frames)"}
    met = all(r < AIM_READ_RATIO for r in verdict.values())
    lines += ["", f"Aim (issue #3): the uvs reader under {AIM_READ_RATIO}× bare iteration + decode: "
              + ", ".join(f"{enc} {r:.2f}×" for enc, r in verdict.items())
              + (" — met." if met else " — MISSED.")]
    text = "\n".join(lines) + "\n"
    out = ROOT / "bench" / "results" / "logs.md"
    out.write_text(text)
    print(text)
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
