"""`uvs compare` through the real console script: a tiny study end to end, and bad input."""

from __future__ import annotations

import csv
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


# a whole (tiny) study with its plots: CI's slow set
@pytest.mark.slow
def test_uvs_compare_tiny_study_writes_csv_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "results"
    run = subprocess.run(
        ["uvs", "compare", "-c", str(ROOT / "fixtures/compare/tiny.yaml"), "-o", str(out), "-j", "1"],
        capture_output=True, text=True, timeout=600,
    )
    assert run.returncode == 0, run.stderr
    rows = list(csv.DictReader((out / "runs.csv").open()))
    # 4 controllers x 2 calibration levels x 1 start x 2 seeds
    assert len(rows) == 16
    assert {r["controller"] for r in rows} == {"uvs", "pbvs", "2.5d", "ibvs"}
    for name in ("summary.md", "final_error.png", "trajectories.png"):
        assert (out / name).stat().st_size > 0


def test_uvs_compare_missing_config_is_one_line_exit_2(tmp_path: Path) -> None:
    missing = tmp_path / "nope.yaml"
    run = subprocess.run(["uvs", "compare", "-c", str(missing), "-o", str(tmp_path / "r")],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert "Traceback" not in run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "nope.yaml" in lines[0]
