#!/usr/bin/env python3
"""Time from start to the first frame: `uvs replay` against the floor (bench/first_frame_floor.py).

    python bench/bench_first_frame.py [--rounds 5]

On bench_replay's 90-frame logs (rendered by it once, in bench/out), alternated
round by round: the floor script (a process that only imports, reads and detects the desired and
the first frame) and `uvs replay -j 2` (its first frame's step, as bench_replay times it). The
replay is run with its package's bytecode compiled first, as `pip install` leaves it. Prints the
table and writes it to bench/results/first_frame.md; exits 1 when the replay's first frame is
later than AIM_S and the floor is not, 2 when the floor itself is later than AIM_S (the aim is
then below what any process on this machine can do).
"""

from __future__ import annotations

import argparse
import compileall
import json
import os
import statistics
import subprocess
import sys
import time

import bench_replay as br

AIM_S = br.AIM_FIRST_FRAME_S
RESULTS = br.ROOT / "bench" / "results" / "first_frame.md"


def floor(lg: dict) -> dict:
    t0 = time.time()
    r = subprocess.run([sys.executable, str(br.ROOT / "bench" / "first_frame_floor.py"), str(lg["path"]),
                        str(lg["config"]), repr(t0)], capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    compileall.compile_dir(str(br.ROOT / "uvs_cli"), quiet=1)
    logs = [lg for lg in br.logs() if lg["kind"] == "short"]     # bench_replay's logs, rendered once
    res: dict[str, dict[str, list[float]]] = {}
    for k in range(args.rounds):
        for lg in logs:
            name = f"{lg['rig']}, {lg['frames']} frames {lg['encoding']}"
            fl = floor(lg)
            up = br.run_uvs(lg, [])
            row = res.setdefault(name, {"imports": [], "floor": [], "uvs": []})
            row["imports"].append(fl["imports"])
            row["floor"].append(fl["first frame detected"])
            row["uvs"].append(up["first_frame_s"])
            print(f"round {k + 1}: {name:50s} floor {fl['first frame detected']:.3f} s "
                  f"(imports {fl['imports']:.3f})  uvs replay {up['first_frame_s']:.3f} s", flush=True)
    load = os.getloadavg()
    L = ["# Time to the first frame (bench/bench_first_frame.py)", "",
         f"Median over {args.rounds} alternated rounds; wall clock from just before the process starts. "
         "Floor: bench/first_frame_floor.py, a process that only imports numpy, OpenCV, mcap, rosbags and "
         "yaml, reads the config and target, and decodes and detects the desired (last) and the first frame. "
         "uvs replay: its first frame's step, `-j 2`, bytecode compiled. Machine: 2 cores shared with other "
         f"jobs (load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}).", "",
         "| log | floor: imports s | floor: first frame detected s | uvs replay: first frame s |", "|---|---|---|---|"]
    worst_floor, worst_uvs = 0.0, 0.0
    for name, row in res.items():
        f, i, u = (statistics.median(row[k]) for k in ("floor", "imports", "uvs"))
        worst_floor, worst_uvs = max(worst_floor, f), max(worst_uvs, u)
        L.append(f"| {name} | {i:.3f} | {f:.3f} | {u:.3f} |")
    if worst_floor > AIM_S:
        verdict, code = (f"the aim (first frame ≤ {AIM_S} s) is below the floor on this machine: the floor's "
                         f"first frame at up to {worst_floor:.3f} s, uvs replay's at up to {worst_uvs:.3f} s"), 2
    elif worst_uvs > AIM_S:
        verdict, code = f"MISSED: uvs replay's first frame at up to {worst_uvs:.3f} s (aim ≤ {AIM_S} s)", 1
    else:
        verdict, code = f"met: uvs replay's first frame at up to {worst_uvs:.3f} s (aim ≤ {AIM_S} s)", 0
    L += ["", f"Verdict: {verdict}.", ""]
    RESULTS.write_text("\n".join(L))
    print("\n".join(L))
    return code


if __name__ == "__main__":
    sys.exit(main())
