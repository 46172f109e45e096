"""Helpers of the uvs batch tests: run the console script, read batch.csv, the reference replay."""

from __future__ import annotations

import csv
import subprocess
from pathlib import Path

from uvs_testing import ROOT, uvs_cmd

LOGS = ROOT / "fixtures" / "logs"
CONFIG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"


def _batch(*args, env=None, timeout=900) -> subprocess.CompletedProcess:
    return subprocess.run(uvs_cmd() + ["batch", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=timeout)


def _rows(out_dir: Path) -> dict[str, dict]:
    with open(out_dir / "batch.csv", newline="") as f:
        return {Path(r["log"]).name: r for r in csv.DictReader(f)}


def _replay(log: Path, out: Path, config: Path = CONFIG) -> Path:
    r = subprocess.run(uvs_cmd() + ["replay", str(log), "-c", str(config), "-o", str(out), "-j", "1",
                                     "--compression", "zstd"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return out


def _same(a: Path, b: Path) -> None:
    r = subprocess.run(uvs_cmd() + ["diff", str(a), str(b)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def _no_leftovers(out_dir: Path) -> None:
    left = [p.name for p in out_dir.iterdir() if p.name.startswith(".") or p.name.endswith(".tmp")]
    assert left == [], f"left in OUT_DIR: {left}"
