#!/usr/bin/env python3
"""Replay speed: `uvs replay` against the plain OpenCV script (bench/anchor_script.py).

    python bench/bench_replay.py [--rounds 5] [--long-rounds 5] [--baseline-src DIR]
    python bench/bench_replay.py --accuracy     # the accuracy table only, updated in place

Logs (rendered once into bench/out/): 90 frames at 800×600 of two rigs — the shipped two-face rig
(fixtures/targets/two_face_charuco.yaml: two 6×6 boards, DICT_5X5_100) and a second one
(bench/targets/two_board_7x5.yaml: two 7×5 boards, DICT_4X4_50) — each as rgb8 sensor_msgs/Image
(uncompressed MCAP) and as JPEG sensor_msgs/CompressedImage (quality 90); and 900 frames (30 s at
30 Hz, the same approach, slower) of each rig as JPEG.

Contenders, each a whole process (`python bench/anchor_script.py LOG CONFIG`, `python -m uvs_cli
replay LOG -c CONFIG`): the script, the default replay, `--estimator paper` (which under the causal
camera estimate measures with Â once it is determined, as the default does) and `--estimator paper
--calibration per-frame` (the script's own math on every frame: the 2.5× aim), alternated
within each round so that the machine's load hits them alike; wall time from before the process starts to its exit. `uvs replay` is started through a small
launcher that records the wall clock at its first and its last frame (ServoStep.step), nothing
else: so the time from process start to the first frame, and the process tree's CPU between the
first and the last frame (sampled from /proc every 50 ms, workers included) over 2 cores.
Ratios: the script's wall time over the replay's in the same round, median over rounds. The
package's bytecode (and --baseline-src's) is compiled first, as `pip install` leaves it: where
PYTHONDONTWRITEBYTECODE is set, every replay would otherwise compile some 30 modules again
(0.1–0.2 s a process), which no installed uvs does.

The table by stage and by process comes from one more replay of each JPEG log (90 and 900 frames) with
every stage's function wrapped (CPU time of its thread, outermost call only), in the main
process, its writer thread and the workers; with --baseline-src DIR also for the code in DIR
(a checkout of an earlier revision), as "before". Then the accuracy table and the resting
scene's verdict on tracking (bench/replay_accuracy.py). Exit status 1 when an aim is missed, the
speed aims or tracking's on the resting scene (with --accuracy: tracking's alone).
"""

from __future__ import annotations

import argparse
import compileall
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

if sys.argv[1:2] in (["--child-uvs"], ["--child-stages"]):
    import uvs_cli.cli  # noqa: F401  # as the `uvs` command starts: its settings before numpy's import

import numpy as np

import replay_accuracy as ra  # noqa: E402
from replay_logs import N_FRAMES, N_LONG, OUT, RESULTS, RIGS, ROOT, logs  # noqa: E402

AIMS = {"long default": 2.0, "long paper": 2.5, "short default": 1.5}
PAPER_EVERY_FRAME = "uvs replay --estimator paper --calibration per-frame"
AIM_FIRST_FRAME_S = 0.3
AIM_BUSY = 0.85
SAMPLE_S = 0.05
RUNS = OUT / "replay_runs.jsonl"  # every timed run as it ends: --resume goes on from there


# ------------------------------------------------------------------ child modes

def child_uvs(args: list[str]) -> None:
    """`uvs replay ARGS` with the wall clock of its first and last frame written to UVS_BENCH_TIMES."""
    from uvs_cli.replay import step as step_mod

    stamps: list[float] = []
    orig = step_mod.ServoStep.step

    def step(self, inp):
        r = orig(self, inp)
        now = time.time()
        if not stamps:
            stamps.append(now)
        stamps[1:] = [now]
        return r

    step_mod.ServoStep.step = step
    from uvs_cli.cli import run

    sys.argv = ["uvs", *args]
    try:
        run()
    except SystemExit as exc:
        code = exc.code
    else:
        code = 0
    Path(os.environ["UVS_BENCH_TIMES"]).write_text(json.dumps({"first": stamps[0], "last": stamps[-1]}))
    sys.stdout.flush()
    os._exit(int(code or 0))


STAGES = [  # (module, attribute, stage): every stage's functions, the outermost call counted
    ("uvs_cli.replay.desired", "find_desired", "desired image (detect + check)"),
    ("uvs_cli.replay.frames", "read_located", "read"),
    ("uvs_cli.replay.frames", "frame_of", "decode"),
    ("uvs_cli.replay.frames", "to_gray", "decode"),
    ("uvs_cli.replay.frames", "decode_detect", "detect/track"),
    ("uvs_cli.replay.tracking", "SegmentFrontend.update", "detect/track"),
    ("uvs_cli.replay.frames", "camera_view", "camera views"),
    ("uvs_cli.replay.frames", "board_homographies", "camera views"),
    ("uvs_cli.replay.calibration", "camera_view", "camera views"),
    ("uvs_cli.replay.frames", "measure_many", "measure"),
    ("uvs_cli.replay.frames", "measure_many_with_camera", "measure"),
    ("uvs_cli.replay.calibration", "measure_with_camera", "measure"),
    ("uvs_cli.replay.step", "measure", "measure"),
    ("uvs_cli.vision.camera", "CameraEstimate.add", "camera estimate (add views, refit)"),
    ("uvs_cli.vision.camera", "CameraEstimate.add_many", "camera estimate (add views, refit)"),
    ("uvs_cli.replay.step", "ServoStep._control", "control (R̄ filter, controller)"),
    ("uvs_cli.replay.step", "ServoStep._result", "control (R̄ filter, controller)"),
    ("uvs_cli.replay.run", "write_frame", "write"),
]
WRITER = ["write_cmd", "write_state", "write_quality", "write_annotations", "write_camera_info",
          "copy", "copy_as_is", "splice_until", "sync_some", "close", "note_checked"]


def child_stages(args: list[str], dump: Path) -> None:
    """`uvs replay ARGS` with every stage's function wrapped: CPU seconds by stage and by
    process/thread, dumped as JSON per process into ``dump`` (workers after each task)."""
    import importlib

    main_pid = os.getpid()
    local = threading.local()
    totals: dict[str, float] = {}
    refits = [0.0]
    registered: list = []

    def role() -> str:
        if os.getpid() != main_pid:
            if not registered:      # a worker: its totals saved as it exits
                import multiprocessing.util

                totals.clear()      # what it inherited is the main process's
                refits[0] = 0.0
                registered.append(multiprocessing.util.Finalize(None, save, exitpriority=10))
            return "workers"
        return "main" if threading.current_thread() is threading.main_thread() else "writer thread"

    def save() -> None:
        t = os.times()
        (dump / f"{os.getpid()}.json").write_text(json.dumps(
            {"pid": os.getpid(), "main": os.getpid() == main_pid, "totals": totals,
             "cpu": t.user + t.system, "refits": refits[0]}))

    def wrap(owner, name, stage):
        fn = getattr(owner, name)

        def g(*a, **k):
            if getattr(local, "depth", 0):
                return fn(*a, **k)
            local.depth = 1
            t0 = time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                key = f"{stage}|{role()}"
                totals[key] = totals.get(key, 0.0) + time.thread_time() - t0
                local.depth = 0
        setattr(owner, name, g)

    for mod, attr, stage in STAGES:
        try:
            m = importlib.import_module(mod)
        except ImportError:
            continue
        owner, name = (getattr(m, attr.split(".")[0], None), attr.split(".")[1]) if "." in attr else (m, attr)
        if owner is not None and hasattr(owner, name):
            wrap(owner, name, stage)
    from uvs_cli.logs.writer import OutputWriter
    for name in WRITER:
        if hasattr(OutputWriter, name):
            wrap(OutputWriter, name, "write")
    from uvs_cli.vision import camera as cam
    orig_refit = cam.CameraEstimate.refit

    def refit(self):
        t0 = time.thread_time()
        try:
            return orig_refit(self)
        finally:
            refits[0] += time.thread_time() - t0
    cam.CameraEstimate.refit = refit
    from uvs_cli.cli import run

    sys.argv = ["uvs", *args]
    try:
        run()
    except SystemExit:
        pass
    save()
    os._exit(0)


# ------------------------------------------------------------------ parent: timing, CPU, memory

_TICK = os.sysconf("SC_CLK_TCK")


def _tree(pid: int) -> list[int]:
    """pid and all its descendants."""
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            children.setdefault(ppid, []).append(int(d))
        except (OSError, ValueError, IndexError):
            continue
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def _sample(pids: list[int], cpu: dict[int, float]) -> int:
    """Total VmRSS (kB) of ``pids``; records each one's CPU seconds so far into ``cpu``."""
    total = 0
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            cpu[p] = (int(fields[11]) + int(fields[12])) / _TICK  # utime + stime
            with open(f"/proc/{p}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        total += int(line.split()[1])
        except (OSError, ValueError, IndexError):
            pass
    return total


def run_process(cmd: list[str], env: dict | None = None) -> dict:
    """Run ``cmd``: wall seconds from before the start to the exit, the tree's peak RSS and its
    CPU seconds sampled over time [(wall, cpu so far)]."""
    peak, cpu, series = [0], {}, []
    stop = threading.Event()
    t0 = time.time()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)

    def sample() -> None:
        pids: list[int] = []
        k = 0
        while not stop.is_set():
            if k % 4 == 0:          # the tree changes rarely: walk /proc every 0.2 s only
                pids = _tree(proc.pid)
            peak[0] = max(peak[0], _sample(pids, cpu))
            series.append((time.time(), sum(cpu.values())))
            k += 1
            time.sleep(SAMPLE_S)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    out, err = proc.communicate()
    wall = time.time() - t0
    stop.set()
    th.join()
    if proc.returncode:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed ({proc.returncode}): {err.decode()[-500:]}")
    return {"t0": t0, "seconds": wall, "peak_mb": peak[0] / 1024, "series": series, "stdout": out.decode()}


def _cpu_at(series: list[tuple[float, float]], t: float) -> float:
    ts = [s[0] for s in series]
    return float(np.interp(t, ts, [s[1] for s in series]))


def run_anchor(lg: dict) -> dict:
    r = run_process([sys.executable, str(ROOT / "bench" / "anchor_script.py"), str(lg["path"]), str(lg["config"]),
                     "--topic", lg["topic"]])
    r["mean_cmd"] = r["stdout"].strip().splitlines()[-1]
    return r


def run_uvs(lg: dict, extra: list[str]) -> dict:
    with tempfile.TemporaryDirectory(dir=OUT) as tmp:
        times = Path(tmp) / "times.json"
        out = Path(tmp) / "out.uvs.mcap"
        env = dict(os.environ, UVS_BENCH_TIMES=str(times))
        r = run_process([sys.executable, __file__, "--child-uvs", "replay", str(lg["path"]), "-c", str(lg["config"]),
                         "-o", str(out), "-j", "2", *extra], env)
        ft = json.loads(times.read_text())
    first, last = ft["first"], ft["last"]
    r["first_frame_s"] = first - r["t0"]
    span = max(last - first, 1e-9)
    r["busy"] = (_cpu_at(r["series"], last) - _cpu_at(r["series"], first)) / (2 * span)
    return r


def stage_table(lg: dict, src: Path | None = None) -> dict:
    """CPU by stage and process of one instrumented replay of ``lg`` (of the code in ``src``)."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.TemporaryDirectory(dir=OUT) as tmp:
        dump = Path(tmp) / "stages"
        dump.mkdir()
        run_process([sys.executable, __file__, "--child-stages", str(dump), "replay", str(lg["path"]), "-c",
                     str(lg["config"]), "-o", str(Path(tmp) / "o.uvs.mcap"), "-j", "2"], env)
        procs = [json.loads(p.read_text()) for p in dump.glob("*.json")]
    table: dict[str, dict[str, float]] = {}
    for p in procs:
        for key, v in p["totals"].items():
            stage, who = key.split("|")
            table.setdefault(stage, {}).setdefault(who, 0.0)
            table[stage][who] += v
    main = next(p for p in procs if p["main"])
    workers = sum(p["cpu"] for p in procs if not p["main"])
    return {"table": table, "main_cpu": main["cpu"], "workers_cpu": workers, "refits": main["refits"],
            "frames": lg["frames"]}


def stage_lines(title: str, st: dict) -> list[str]:
    n = st["frames"]
    cols = ["main", "writer thread", "workers"]
    lines = [f"### {title}", "", "| stage | " + " | ".join(cols) + " | all |", "|---|---|---|---|---|"]
    sums = dict.fromkeys(cols, 0.0)
    for stage, by in st["table"].items():
        for c in cols:
            sums[c] += by.get(c, 0.0)
        cells = [f"{1000 * by[c] / n:.2f}" if c in by else "—" for c in cols]
        lines.append(f"| {stage} | " + " | ".join(cells) + f" | {1000 * sum(by.values()) / n:.2f} |")
    main_other = st["main_cpu"] - sums["main"] - sums["writer thread"]
    work_other = st["workers_cpu"] - sums["workers"]
    lines.append(f"| (of the camera estimate: refits) | {1000 * st['refits'] / n:.2f} | — | — | "
                 f"{1000 * st['refits'] / n:.2f} |")
    lines.append(f"| other (start-up, imports, pool, pickling, loop) | {1000 * main_other / n:.2f} | — | "
                 f"{1000 * work_other / n:.2f} | {1000 * (main_other + work_other) / n:.2f} |")
    lines.append(f"| **process total** | {1000 * st['main_cpu'] / n:.2f} (with its threads) | — | "
                 f"{1000 * st['workers_cpu'] / n:.2f} | {1000 * (st['main_cpu'] + st['workers_cpu']) / n:.2f} |")
    return lines + [""]


def mean_command(out: Path) -> str:
    from uvs_cli.logs.readback import read_derived

    cmds = [c for c, s in zip(read_derived(out)["/uvs/cmd"], read_derived(out)["/uvs/state"]) if s["valid"]]
    v = np.array([[c["twist"][k][a] for k in ("linear", "angular") for a in "xyz"] for c in cmds]) \
        if cmds else np.zeros((1, 6))
    return str(np.round(v.mean(axis=0), 6))


# ------------------------------------------------------------------ main

OWN = ("# Replay speed", "## Agreement with the script", "## CPU by stage", "## Verdict",
       "## Accuracy of what the replay writes")  # the sections this bench writes; others are kept


def kept_sections() -> list[str]:
    """The sections of RESULTS other benches wrote (bench_measure.py's), to keep in a full run."""
    text = RESULTS.read_text() if RESULTS.exists() else ""
    parts = ["## " + p for p in ("\n" + text).split("\n## ")[1:]]
    return [p.rstrip("\n") + "\n" for p in parts if not p.startswith(OWN)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--long-rounds", type=int, default=5)
    ap.add_argument("--baseline-src", type=Path, help="a checkout of the code before, for the 'before' stage table")
    ap.add_argument("--accuracy", action="store_true", help="only the accuracy table, updated in place")
    ap.add_argument("--resume", action="store_true",
                    help=f"keep the runs recorded in {RUNS.name} by an interrupted run, run the rest")
    ap.add_argument("--child-uvs", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    ap.add_argument("--child-stages", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_uvs:
        child_uvs(args.child_uvs)
    if args.child_stages:
        child_stages(args.child_stages[1:], Path(args.child_stages[0]))

    if args.accuracy:
        return ra.write_accuracy_only()
    for src in [ROOT] + ([args.baseline_src] if args.baseline_src else []):
        compileall.compile_dir(str(Path(src) / "uvs_cli"), quiet=1)
    all_logs = logs()
    contenders = [("anchor script", None), ("uvs replay (default)", []),
                  ("uvs replay --estimator paper", ["--estimator", "paper"]),
                  (PAPER_EVERY_FRAME, ["--estimator", "paper", "--calibration", "per-frame"])]
    runs: dict[tuple[str, str], list[dict]] = {}
    done: dict[tuple[str, str, int], dict] = {}
    if args.resume and RUNS.exists():
        for line in RUNS.read_text().splitlines():
            d = json.loads(line)
            done[(d["log"], d["contender"], d["round"])] = d
    elif RUNS.exists():
        RUNS.unlink()
    for kind, rounds in (("short", args.rounds), ("long", args.long_rounds)):
        for r in range(rounds):
            for lg in (x for x in all_logs if x["kind"] == kind):
                for name, extra in contenders:
                    key = (f"{lg['rig']}, {lg['frames']} frames {lg['encoding']}", name)
                    res = done.get((*key, r + 1))
                    if res is None:
                        res = run_anchor(lg) if extra is None else run_uvs(lg, extra)
                        res = {k: v for k, v in res.items() if k not in ("series", "stdout")}
                        with RUNS.open("a") as f:
                            f.write(json.dumps({"log": key[0], "contender": name, "round": r + 1, **res}) + "\n")
                    runs.setdefault(key, []).append(res)
                    more = "" if extra is None else f"  first frame {res['first_frame_s']:.2f} s  busy {res['busy']:.0%}"
                    print(f"round {r + 1}: {key[0]:44s} {name:52s} {res['seconds']:6.2f} s  "
                          f"peak {res['peak_mb']:5.0f} MB{more}", flush=True)
    load = os.getloadavg()
    lines = [
        "# Replay speed against the plain OpenCV script (bench/bench_replay.py)", "",
        f"Whole processes, wall time from start to exit; {args.rounds} alternated rounds at {N_FRAMES} frames, "
        f"{args.long_rounds} at {N_LONG}; `-j 2`; machine: {os.cpu_count()} cores shared with other jobs "
        f"(load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} at the end, 1/5/15 min). Ratio: the "
        "script's wall time over the replay's in the same round, median over rounds. First frame: from "
        "before the process starts to its first frame's step. Busy: the process tree's CPU between its "
        "first and last frame over 2 cores. Bytecode compiled first, as `pip install` leaves it.", "",
        "| log | contender | median s | frames/s | ratio to the script | first frame s | busy (2 cores) "
        "| peak RSS MB |", "|---|---|---|---|---|---|---|---|"]
    verdicts: list[tuple[str, bool]] = []
    logs_seen = sorted({k[0] for k in runs}, key=lambda s: (" 900 " in s, s))
    for log_name in logs_seen:
        anchor = runs[(log_name, "anchor script")]
        for name, extra in contenders:
            rs = runs[(log_name, name)]
            med = statistics.median(x["seconds"] for x in rs)
            n = N_LONG if f" {N_LONG} frames" in log_name else N_FRAMES
            ratio = statistics.median(a["seconds"] / x["seconds"] for a, x in zip(anchor, rs))
            peak = max(x["peak_mb"] for x in rs)
            ff = statistics.median(x["first_frame_s"] for x in rs) if extra is not None else float("nan")
            busy = statistics.median(x["busy"] for x in rs) if extra is not None else float("nan")
            cells = "—" if extra is None else f"{ff:.2f}", "—" if extra is None else f"{busy:.0%}"
            lines.append(f"| {log_name} | {name} | {med:.2f} | {n / med:.1f} | {ratio:.2f}× | {cells[0]} | "
                         f"{cells[1]} | {peak:.0f} |")
            long = n == N_LONG
            if extra is None:
                continue
            # the paper aim is the script's own math on every frame: under the causal camera
            # estimate `--estimator paper` alone measures with Â once it is determined, as the
            # default does (its row is shown, without an aim)
            if (long and name == PAPER_EVERY_FRAME) or name.endswith("(default)"):
                aim = AIMS[f"{'long' if long else 'short'} {'paper' if name == PAPER_EVERY_FRAME else 'default'}"]
                verdicts.append((f"{log_name}, {name}: {ratio:.2f}× the script (aim ≥ {aim}×)", ratio >= aim))
            if name.endswith("(default)"):
                verdicts.append((f"{log_name}, {name}: busy {busy:.0%} (aim ≥ {AIM_BUSY:.0%})", busy >= AIM_BUSY))
                if not long:
                    verdicts.append((f"{log_name}, {name}: first frame at {ff:.2f} s (aim ≤ {AIM_FIRST_FRAME_S} s)",
                                     ff <= AIM_FIRST_FRAME_S))
    peaks = {(k[0], k[1]): max(x["peak_mb"] for x in v) for k, v in runs.items()}
    for rig in RIGS:
        short = peaks.get((f"{rig}, {N_FRAMES} frames jpeg", "uvs replay (default)"))
        long_ = peaks.get((f"{rig}, {N_LONG} frames jpeg", "uvs replay (default)"))
        if short and long_:
            verdicts.append((f"{rig}: peak RSS {short:.0f} MB at {N_FRAMES} frames, {long_:.0f} MB at {N_LONG} "
                             f"(aim: within 15 %)", long_ <= 1.15 * short))
    lines += ["", "## Agreement with the script (mean command of the valid frames, last round)", "",
              "| log | the script | `uvs replay` (default) |", "|---|---|---|"]
    with tempfile.TemporaryDirectory(dir=OUT) as tmp:
        for lg in all_logs:
            if lg["kind"] != "short":
                continue
            out = Path(tmp) / "o.uvs.mcap"
            subprocess.run([sys.executable, "-m", "uvs_cli", "replay", str(lg["path"]), "-c", str(lg["config"]),
                            "-o", str(out), "--force", "-j", "2"], check=True, capture_output=True)
            a = run_anchor(lg)["mean_cmd"]
            lines.append(f"| {lg['rig']}, {lg['frames']} frames {lg['encoding']} | `{a.split('command ')[-1]}` | "
                         f"`{mean_command(out)}` |")
    lines += ["", "## CPU by stage and by process (ms a frame, one instrumented run of each JPEG log)", ""]
    for lg in (x for x in all_logs if x["encoding"] == "jpeg"):
        what = f"{lg['rig']}, {lg['frames']} frames"
        if args.baseline_src:
            lines += stage_lines(f"Before ({what})", stage_table(lg, args.baseline_src))
        lines += stage_lines(f"Now ({what})", stage_table(lg))
    acc = ra.accuracy()
    ok, text = ra.tracking_verdict(acc)
    verdicts.append((text, ok))
    lines += ["## Verdict", ""] + [f"- {'met' if ok else 'MISSED'}: {text}" for text, ok in verdicts] + [""]
    lines += ra.accuracy_lines(acc) + kept_sections()
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0 if all(ok for _, ok in verdicts) else 1


if __name__ == "__main__":
    sys.exit(main())
