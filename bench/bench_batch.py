#!/usr/bin/env python3
"""Many logs: `uvs batch` (local pool, Dask LocalCluster, Dask scheduler + worker processes)
against a shell loop of `uvs replay`.

    python bench/bench_batch.py [--copies 40] [--jobs 2]

The corpus: ``--copies`` copies of fixtures/logs/approach.mcap (101 frames, 640×480 JPEG,
2.6 MB), replayed with fixtures/configs/replay_approach.yaml. Contenders, one after the other,
each a fresh `uvs` process (interpreter start-up and imports count: a user pays them):
- ``shell loop``: ``for f in logs/*.mcap; do uvs replay "$f" -c CONFIG -o out/... --compression
  zstd; done``, with replay's default --jobs (one detection worker per core); zstd, as batch
  writes (every chunk written anew);
- ``batch -j N``: uvs batch on this machine's fork-server pool, N logs at once;
- ``batch --scheduler local -j N``: a Dask LocalCluster of N single-threaded workers, started
  by uvs batch (its start-up counts);
- ``batch --scheduler tcp://`` (``--external``): a `dask scheduler` and N `dask worker`
  processes started before the clock (a standing cluster).
Reported: wall time, logs/minute, and the overhead per task: the wall time each of the N slots
spent per log outside the replay itself, (wall × slots − Σ task seconds) / logs, with the task
seconds from batch.json (from replay's own --summary-json for the loop, slots = 1). Every
output of every contender is checked equal (uvs diff rules) to the loop's.
Writes bench/results/batch.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "batch.md"
LOG = ROOT / "fixtures" / "logs" / "approach.mcap"
CONFIG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"


def _uvs() -> list[str]:
    exe = Path(sys.executable).parent / "uvs"
    return [str(exe)] if exe.exists() else ["uvs"]


def _dask() -> str:
    exe = Path(sys.executable).parent / "dask"
    return str(exe) if exe.exists() else "dask"


def corpus(folder: Path, copies: int) -> Path:
    logs = folder / "logs"
    logs.mkdir(parents=True)
    for k in range(copies):
        shutil.copy(LOG, logs / f"approach_{k:03d}.mcap")
    return logs


def shell_loop(logs: Path, out: Path) -> dict:
    out.mkdir()
    script = ('for f in "$1"/*.mcap; do b=$(basename "$f" .mcap); '
              '"$2" replay "$f" -c "$3" -o "$4/$b.uvs.mcap" --compression zstd --summary-json "$4/$b.json" >/dev/null || exit 1; done')
    t0 = time.perf_counter()
    _run_group(["bash", "-c", script, "loop", str(logs), _uvs()[0], str(CONFIG), str(out)])
    wall = time.perf_counter() - t0
    secs = [json.loads(p.read_text())["seconds"] for p in sorted(out.glob("*.json"))]
    return {"wall": wall, "task_s": secs, "slots": 1}


def _run_group(cmd: list[str]) -> subprocess.CompletedProcess:
    """Run ``cmd`` in its own process group, all of which is killed if the bench is stopped."""
    import signal

    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate()
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit {proc.returncode}\n{out}\n{err}")
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def batch(logs: Path, out: Path, jobs: int, scheduler: str | None) -> dict:
    cmd = _uvs() + ["batch", str(logs / "*.mcap"), "-c", str(CONFIG), "-o", str(out)]
    cmd += ["--scheduler", scheduler] if scheduler else []
    cmd += ["-j", str(jobs)] if scheduler in (None, "local") else []
    t0 = time.perf_counter()
    _run_group(cmd)
    wall = time.perf_counter() - t0
    summary = json.loads((out / "batch.json").read_text())
    return {"wall": wall, "task_s": [x["seconds"] for x in summary["results"]], "slots": jobs,
            "engine": summary["engine"]}


class External:
    """`dask scheduler` + N `dask worker` processes (one thread each), up before the clock."""

    def __init__(self, folder: Path, n: int) -> None:
        self.folder, self.n, self.procs = folder, n, []

    def __enter__(self) -> str:
        sf = self.folder / "scheduler.json"
        quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        self.procs.append(subprocess.Popen([_dask(), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                            "--no-dashboard", "--scheduler-file", str(sf)], **quiet))
        while not sf.exists() or not sf.read_text().strip():
            time.sleep(0.1)
        address = json.loads(sf.read_text())["address"]
        for k in range(self.n):
            self.procs.append(subprocess.Popen([_dask(), "worker", address, "--nworkers", "1", "--nthreads", "1",
                                                "--host", "127.0.0.1", "--no-dashboard",
                                                "--local-directory", str(self.folder / f"w{k}")], **quiet))
        from distributed import Client

        with Client(address) as c:
            c.wait_for_workers(self.n, timeout=120)
        return address

    def __exit__(self, *exc) -> None:
        for p in reversed(self.procs):
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


def check_equal(a: Path, b: Path) -> None:
    from uvs_cli.diff import diff_outputs

    for p in sorted(a.glob("*.uvs.mcap")):
        res = diff_outputs(p, b / p.name)
        if not res.equal:
            raise SystemExit(f"{p} differs from {b / p.name}: {res.message}")


def row(name: str, r: dict, n: int) -> str:
    wall = r["wall"]
    overhead = (wall * r["slots"] - sum(r["task_s"])) / n
    return (f"| {name} | {wall:.1f} | {60 * n / wall:.1f} | {statistics.median(r['task_s']):.2f} | "
            f"{overhead:.2f} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--copies", type=int, default=40)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--external", action=argparse.BooleanOptionalAction, default=True,
                    help="also a standing dask scheduler + workers")
    ap.add_argument("--write", action=argparse.BooleanOptionalAction, default=True)
    args = ap.parse_args()
    n, j = args.copies, args.jobs
    with tempfile.TemporaryDirectory(prefix="uvs-bench-batch-") as tmp:
        tmp = Path(tmp)
        logs = corpus(tmp, n)
        runs: list[tuple[str, dict, Path]] = []

        def add(name: str, fn, out: Path) -> None:
            print(f"{name} ...", flush=True)
            r = fn(out)
            runs.append((name, r, out))
            print(f"  {r['wall']:.1f} s, {60 * n / r['wall']:.1f} logs/min", flush=True)

        add("shell loop of uvs replay", lambda o: shell_loop(logs, o), tmp / "loop")
        add(f"uvs batch -j {j} (local pool)", lambda o: batch(logs, o, j, None), tmp / "pool")
        add(f"uvs batch --scheduler local -j {j} (LocalCluster)", lambda o: batch(logs, o, j, "local"), tmp / "lc")
        if args.external:
            with External(tmp, j) as address:
                add(f"uvs batch --scheduler tcp:// ({j} dask worker processes, already up)",
                    lambda o: batch(logs, o, j, address), tmp / "ext")
        for _, _, out in runs[1:]:
            check_equal(runs[0][2], out)
    load = os.getloadavg()
    lines = [
        "# Many logs (bench/bench_batch.py)", "",
        f"Corpus: {n} copies of fixtures/logs/approach.mcap (101 frames, 640×480 JPEG), "
        f"fixtures/configs/replay_approach.yaml. Machine: {os.cpu_count()} cores, shared with other "
        f"jobs while measured (load average {load[0]:.1f} at the end); one run of each contender, "
        "one after the other, each a fresh `uvs` process (start-up and imports included).", "",
        f"Overhead per task = (wall × slots − Σ task seconds) / logs: what each of the {j} slots "
        "(1 for the loop) spent per log outside the replay itself (start-up, scheduling, moving "
        "results); task seconds from batch.json (the loop: replay's own `seconds`).", "",
        "| contender | wall s | logs/minute | median task s | overhead per task s |",
        "|---|---|---|---|---|",
    ]
    lines += [row(name, r, n) for name, r, _ in runs]
    base = runs[0][1]["wall"]
    lines += ["", "Speed-up over the shell loop: " + ", ".join(
        f"{name.split(' (')[0]}: {base / r['wall']:.2f}×" for name, r, _ in runs[1:]) + ".",
        "Every output of every contender equals the loop's (uvs diff rules)."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.write:
        RESULTS.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
