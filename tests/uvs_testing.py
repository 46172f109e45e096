"""Helpers shared by the end-to-end tests (importable from every test: tests/ is on sys.path
through tests/conftest.py in pytest's prepend import mode)."""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
# shared/ lies beside the clone in CI (.ci/run requires it there); elsewhere UVS_SPEC_CHECK may
# point at it, and without it the checks that need it are skipped, saying why
SPEC_CHECK = Path(os.environ.get("UVS_SPEC_CHECK") or ROOT.parent / "shared" / "tools" / "spec_check.py")


def run_spec_check(*paths: Path | str) -> subprocess.CompletedProcess:
    """`spec_check.py OUT [INPUT]` (SPEC §7 shape check). Skips the test where the script is not
    there (a clone without shared/ beside it), but fails under UVS_REQUIRE_SPEC_CHECK (CI)."""
    if not SPEC_CHECK.is_file():
        msg = ("SPEC output-shape check: its checker is not available in this checkout (it is not part "
               "of the repository; looked for it at " + str(SPEC_CHECK) + "); to run it, "
               "set UVS_SPEC_CHECK=/path/to/spec_check.py")
        if os.environ.get("UVS_REQUIRE_SPEC_CHECK", "").strip().lower() not in ("", "0", "false", "no"):
            pytest.fail(msg + " (UVS_REQUIRE_SPEC_CHECK is set, so its absence fails)")
        pytest.skip(msg)
    return subprocess.run([sys.executable, str(SPEC_CHECK), *map(str, paths)], capture_output=True, text=True)


def short_sim_config(directory: Path, duration: float = 1.0, **changes) -> Path:
    """fixtures/configs/approach.yaml (the shipped approach scene) as ``directory``/short_sim.yaml,
    simulated for ``duration`` s instead of 10 (11 frames at 10 Hz by default): what a test of
    simulate's outputs (format, mode, refusals) needs, at a tenth of the rendering. ``changes``
    replace top-level keys."""
    import yaml

    src = ROOT / "fixtures" / "configs" / "approach.yaml"
    doc = yaml.safe_load(src.read_text())
    doc["target"] = str((src.parent / doc["target"]).resolve())
    doc["simulation"]["duration"] = duration
    doc.update(changes)
    path = Path(directory) / "short_sim.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def uvs_cmd() -> list[str]:
    """The console script of the interpreter running the tests (python -m uvs_cli as a fallback)."""
    exe = shutil.which("uvs", path=str(Path(sys.executable).parent)) or shutil.which("uvs")
    return [exe] if exe else [sys.executable, "-m", "uvs_cli"]


def make_golden() -> ModuleType:
    """tools/make_golden.py as a module: the fixtures' replay recipe that made the golden files."""
    if "make_golden" in sys.modules:
        return sys.modules["make_golden"]
    spec = importlib.util.spec_from_file_location("make_golden", ROOT / "tools" / "make_golden.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["make_golden"] = mod
    spec.loader.exec_module(mod)
    return mod


def group_alive(pgid: int) -> bool:
    """Is any process of the process group ``pgid`` (a run started with start_new_session)
    still there?"""
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


def signal_and_wait(proc: subprocess.Popen, sig: int, group: bool, timeout: float,
                    pid: int | None = None) -> int:
    """Send ``sig`` to a run started with start_new_session: to its main process, to every
    process of it (``group``: Ctrl-C at a terminal, docker stop), or to its process ``pid``
    alone (a worker). The run's exit code, once it exits within ``timeout`` s; otherwise the
    whole group is killed and TimeoutExpired raised. ProcessLookupError when the process had
    ended already: nothing was sent, and the run is left to end by itself."""
    try:
        if pid is not None:
            os.kill(pid, sig)
        elif group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
    except ProcessLookupError:
        # the process had ended already: nothing was sent, and the run is left to end as it
        # would (killing its group here turned a replay finishing normally into a SIGKILL)
        raise
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    try:
        return proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def _parents() -> dict[int, int]:
    """pid -> parent pid of every process, from /proc."""
    out = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    out[int(entry)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    return out


def _is_helper(pid: int) -> bool:
    """multiprocessing's fork server or resource tracker (started as `python -c from multiprocessing...`)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return b"from multiprocessing" in f.read()
    except OSError:
        return True


def pool_workers(main_pid: int) -> list[int]:
    """The pool workers of a uvs run: the children of its fork server (itself a child of the main
    process, as is the resource tracker, which has none), or, when the workers were forked from
    the main process, its children other than those two."""
    parents = _parents()
    mine = {p for p, pp in parents.items() if pp == main_pid}
    via_server = sorted(p for p, pp in parents.items() if pp in mine)
    return via_server or sorted(p for p in mine if not _is_helper(p))


# what a run says when the out-of-memory killer (here: the test) SIGKILLs one of its workers
WORKER_KILLED = ("uvs: a worker process was killed by SIGKILL (as the out-of-memory killer does: "
                 "fewer --jobs need less memory); nothing was written")

# the replay's progress lines without a terminal (every 10 s: a run that long, as under load)
_PROGRESS = re.compile(r"uvs: replay: \d+( of \d+ frames \(\d+ %\))?( frames)?, \d+ s")


def final_lines(err: bytes | str) -> list[str]:
    """A run's stderr lines less its progress lines: what it said when it ended."""
    text = err.decode() if isinstance(err, bytes) else err
    return [line for line in text.splitlines() if not _PROGRESS.fullmatch(line)]


# frames of the short copies of the approach fixture (short_log): every frame valid, the
# desired image and /sim/intrinsics kept, a few hundred kB of images in all
SHORT_FRAMES = 12


def short_log(directory: Path, fmt: str = "mcap", frames: int = SHORT_FRAMES,
              src: Path = ROOT / "fixtures" / "logs" / "approach.mcap") -> Path:
    """The first ``frames`` frames of a fixture MCAP (default: the shipped approach), every
    message up to the last of them, in ``directory`` as ``fmt``: ``mcap`` (same schemas, channel
    ids, profile and zstd chunks), ``rosbag1`` (``<stem>.bag``) or ``rosbag2`` (``<stem>_ros2/``,
    sqlite3, as fixtures/logs/approach_ros2 is). What a test of the tool's handling of a log (its
    outputs, formats, refusals) needs, without replaying 101 frames each time. Made once per
    directory, length and format; the caller copies it before changing it."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from uvs_cli.logs.convert import mcap_to_rosbag1, mcap_to_rosbag2

    directory = Path(directory) / f"first{frames}"  # the fixture's own names, one folder per length
    directory.mkdir(parents=True, exist_ok=True)
    mcap = directory / f"{src.stem}.mcap"
    if not mcap.exists():
        tmp = directory / f".{mcap.name}.tmp"
        with open(src, "rb") as f, open(tmp, "wb") as g:
            r = make_reader(f)
            summary = r.get_summary()
            w = Writer(g, compression=CompressionType.ZSTD)
            w.start(r.get_header().profile, "tests/uvs_testing.py")
            schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in sorted(summary.schemas.items())}
            ids = {cid: w.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata)
                   for cid, c in sorted(summary.channels.items())}
            images = [c.id for c in summary.channels.values() if c.topic == "/camera/image_raw/compressed"]
            seen, last = 0, None
            for _, ch, m in r.iter_messages(log_time_order=True):
                if last is not None and m.log_time > last:
                    break
                w.add_message(ids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
                if ch.id in images:
                    seen += 1
                    if seen == frames:
                        last = m.log_time
            w.finish()
        tmp.replace(mcap)
    if fmt == "mcap":
        return mcap
    out = directory / (f"{src.stem}.bag" if fmt == "rosbag1" else f"{src.stem}_ros2")
    if not out.exists():
        (mcap_to_rosbag1 if fmt == "rosbag1" else mcap_to_rosbag2)(mcap, out)
    return out


def rechunk(src: Path, dst: Path, chunk_size: int = 100_000) -> None:
    """``src`` written again with chunks of ``chunk_size`` bytes, as a recorder writes them:
    so that a cut (a crash) keeps the chunks before it."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        w = Writer(g, chunk_size=chunk_size)
        w.start(r.get_header().profile, "tests")
        ids: dict = {}
        for sch, ch, m in r.iter_messages(log_time_order=False):
            if ch.id not in ids:
                sid = w.register_schema(sch.name, sch.encoding, sch.data) if sch else 0
                ids[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid, ch.metadata)
            w.add_message(ids[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()


def rotation_error_deg(rbar, R_true, A) -> float:
    """Degrees between the SO(3) projection of A⁻¹ R̄ A (the true A, used only to score) and the
    true rotation R."""
    import numpy as np

    U, _, Vt = np.linalg.svd(np.linalg.inv(A) @ rbar @ A)
    R = U @ Vt
    return float(np.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1))))
