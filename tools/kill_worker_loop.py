#!/usr/bin/env python3
"""Kill a worker of a real `uvs replay --jobs 2` again and again, and count the runs that ended
as they must: in one line and exit 3 with nothing written, or (a kill after the last frame was
done) exit 0 with OUT complete. A run still going TIMEOUT s after the kill is a hang: the main
process's Python stacks are dumped (py-spy, when installed) beside the run's files.

    python tools/kill_worker_loop.py --runs 200 --mode first     # as the test: once it writes
    python tools/kill_worker_loop.py --runs 200 --mode random    # anywhere from pool start on
    python tools/kill_worker_loop.py --runs 200 --mode both --burn 2   # under load

``random`` draws the kill uniformly from pool start (both workers up) to the end of an unkilled
replay's last frame, as timed once at the start, under the same load. ``--burn N`` keeps N
busy-loop processes running meanwhile (ended with the loop, and after --burn-max-s at most).
Prints n/N per mode; exit 0 when every run ended as it must.
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from uvs_testing import WORKER_KILLED, final_lines, group_alive, pool_workers, uvs_cmd  # noqa: E402

LOG = ROOT / "fixtures" / "logs" / "approach.mcap"
CONFIG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"

BURN = "import sys, time\nend = time.monotonic() + float(sys.argv[1])\nwhile time.monotonic() < end: pass\n"


def _load() -> str:
    try:
        return Path("/proc/loadavg").read_text().split()[0]
    except OSError:
        return "?"


def _start(work: Path) -> tuple[subprocess.Popen, Path]:
    out = work / "o.mcap"
    proc = subprocess.Popen(uvs_cmd() + ["replay", str(LOG), "-c", str(CONFIG), "-o", str(out),
                                         "--jobs", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    return proc, out


def _both_workers(proc: subprocess.Popen, deadline: float) -> list[int]:
    while proc.poll() is None and time.monotonic() < deadline:
        if len(w := pool_workers(proc.pid)) >= 2:
            return w
        time.sleep(0.005)
    return []


def _writing(work: Path, proc: subprocess.Popen, deadline: float) -> bool:
    while proc.poll() is None and time.monotonic() < deadline:
        if [p for p in work.iterdir() if p.name.endswith(".tmp") and p.stat().st_size > 0]:
            return True
        time.sleep(0.01)
    return False


def calibrate() -> float:
    """Seconds from both workers up to the end of an unkilled replay."""
    with tempfile.TemporaryDirectory() as d:
        proc, _ = _start(Path(d))
        if not _both_workers(proc, time.monotonic() + 120):
            sys.exit("calibration: the replay never had two workers: " + proc.communicate()[1].decode())
        t0 = time.monotonic()
        proc.communicate(timeout=300)
        return time.monotonic() - t0


def one_run(mode: str, span: float, timeout: float, keep: Path) -> tuple[bool, str]:
    """(ended as it must, what happened)."""
    work = Path(tempfile.mkdtemp(dir=keep))
    proc, out = _start(work)
    deadline = time.monotonic() + 120
    try:
        workers = _both_workers(proc, deadline)
        if mode == "first":
            ok = workers and _writing(work, proc, deadline)
            delay = 0.0
        else:
            ok = bool(workers)
            delay = random.uniform(0.0, span)
            time.sleep(delay)
        if not ok:
            return False, f"never had two workers writing: rc={proc.poll()}"
        workers = pool_workers(proc.pid) or workers
        victim = workers[0] if mode == "first" else random.choice(workers)
        try:
            os.kill(victim, signal.SIGKILL)
        except ProcessLookupError:
            pass
        t_kill = time.monotonic()
        try:
            _, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            dump = work / "hang-stacks.txt"
            if shutil.which("py-spy"):
                r = subprocess.run(["py-spy", "dump", "--pid", str(proc.pid)], capture_output=True, text=True)
                tree = subprocess.run(["ps", "-o", "pid,ppid,stat,wchan:30,cmd", "-g", str(proc.pid)],
                                      capture_output=True, text=True).stdout
                dump.write_text(f"killed {victim} {delay:.3f} s after pool start\n{tree}\n{r.stdout}{r.stderr}")
            return False, f"HANG: not ended {timeout:.0f} s after the kill at {delay:.3f} s (stacks: {dump})"
        took = time.monotonic() - t_kill
        lines = final_lines(err)
        gone = time.monotonic() + 15
        while group_alive(proc.pid) and time.monotonic() < gone:
            time.sleep(0.05)
        if group_alive(proc.pid):
            return False, f"rc={proc.returncode} but processes of the run are left"
        tmp = [p.name for p in work.iterdir() if p.name.endswith(".tmp")]
        if proc.returncode == 3 and lines == [WORKER_KILLED] and not out.exists() and not tmp:
            return True, f"killed at {delay:.3f} s: exit 3 in {took:.2f} s"
        if mode == "random" and proc.returncode == 0 and out.exists() and not tmp:
            return True, f"killed at {delay:.3f} s, after the last frame: exit 0, OUT written"
        return False, f"killed at {delay:.3f} s: rc={proc.returncode} stderr={lines} out={out.exists()} tmp={tmp}"
    finally:
        if proc.poll() is None or group_alive(proc.pid):
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()
        if not list(work.glob("hang-*")):
            shutil.rmtree(work, ignore_errors=True)


def _loop(a: argparse.Namespace, modes: list[str], span: float, passed: dict, failed: dict,
          late: dict) -> None:
    for i in range(a.runs):
        for m in modes:
            ok, what = one_run(m, span, a.timeout, a.keep)
            passed[m] += ok
            failed[m] += not ok
            late[m] += "after the last frame" in what
            if not ok or (i + 1) % 20 == 0:
                print(f"[{m} {i + 1}/{a.runs}] {'ok' if ok else 'FAIL'}: {what} "
                      f"(load average {_load()})", flush=True)
            if not ok and a.stop_on_failure:
                break
        if a.stop_on_failure and sum(failed.values()):
            break


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=200, help="runs per mode")
    ap.add_argument("--mode", choices=["first", "random", "both"], default="both")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds after the kill that make a hang")
    ap.add_argument("--burn", type=int, default=0, help="busy-loop processes to run meanwhile")
    ap.add_argument("--burn-max-s", type=float, default=3600.0)
    ap.add_argument("--keep", type=Path, default=Path(tempfile.gettempdir()) / "uvs-kill-loop",
                    help="where each run works (a hung run's files and stacks are kept)")
    ap.add_argument("--stop-on-failure", action="store_true")
    a = ap.parse_args()
    a.keep.mkdir(parents=True, exist_ok=True)
    burners = [subprocess.Popen([sys.executable, "-c", BURN, str(a.burn_max_s)]) for _ in range(a.burn)]
    try:
        modes = ["first", "random"] if a.mode == "both" else [a.mode]
        span = calibrate() if "random" in modes else 0.0
        print(f"log {LOG.name}, burners {a.burn}" + (f", kill within {span:.2f} s of pool start" if span else ""),
              flush=True)
        passed = {m: 0 for m in modes}
        failed = {m: 0 for m in modes}
        late = {m: 0 for m in modes}
        t0 = time.monotonic()
        try:
            _loop(a, modes, span, passed, failed, late)
        except KeyboardInterrupt:  # Ctrl-C: the counts so far
            print("interrupted", flush=True)
        for m in modes:
            print(f"{m}: {passed[m]}/{passed[m] + failed[m]} ended as they must ({late[m]} killed "
                  f"after the last frame, exit 0)", flush=True)
        print(f"{time.monotonic() - t0:.0f} s", flush=True)
        return 0 if not sum(failed.values()) else 1
    finally:
        for b in burners:
            b.kill()
            b.wait()


if __name__ == "__main__":
    sys.exit(main())
