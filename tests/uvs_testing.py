"""Helpers shared by the end-to-end tests (importable from every test: tests/ is on sys.path
through tests/conftest.py in pytest's prepend import mode)."""

from __future__ import annotations

import importlib.util
import os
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


def signal_and_wait(proc: subprocess.Popen, sig: int, group: bool, timeout: float,
                    pid: int | None = None) -> int:
    """Send ``sig`` to a run started with start_new_session: to its main process, to every
    process of it (``group``: Ctrl-C at a terminal, docker stop), or to its process ``pid``
    alone (a worker). The run's exit code, once it exits within ``timeout`` s; otherwise the
    whole group is killed and TimeoutExpired raised."""
    try:
        if pid is not None:
            os.kill(pid, sig)
        elif group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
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
