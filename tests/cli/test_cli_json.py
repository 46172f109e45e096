"""Every command that prints a result can print it as JSON on stdout (--json), nothing else on
stdout, and `--summary-json -` means stdout, not a file named '-'. `uvs info` tells the format,
file size, profile, message encodings, and start and end times."""

from __future__ import annotations

import json
import subprocess
from datetime import datetime, timezone
from pathlib import Path

import pytest

from uvs_testing import ROOT, SHORT_FRAMES, short_sim_config, uvs_cmd

LOGS = ROOT / "fixtures" / "logs"
CFG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
SIM_CFG = ROOT / "fixtures" / "configs" / "approach.yaml"
UNSAFE = ROOT / "fixtures" / "configs" / "unsafe_gains.yaml"
GOLDEN = ROOT / "fixtures" / "golden" / "approach.golden.mcap"


def _uvs(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(uvs_cmd() + list(args), capture_output=True, text=True, timeout=300, cwd=cwd)


@pytest.mark.parametrize("flags", [["--json"], ["--summary-json", "-"]])
def test_replay_summary_as_json_on_stdout(tmp_path, short_logs, flags):
    r = _uvs("replay", str(short_logs()), "-c", str(CFG), "-o", "out.mcap", "-j", "2", *flags,
             cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)  # the whole of stdout is the JSON document
    assert data["frames"] == SHORT_FRAMES and data["valid"] == SHORT_FRAMES and data["out"] == "out.mcap"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.mcap"]  # no file named '-'


def test_summary_json_file_and_table(tmp_path, short_logs):
    r = _uvs("replay", str(short_logs()), "-c", str(CFG), "-o", "out.mcap", "-j", "2",
             "--summary-json", "s.json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "uvs replay" in r.stdout  # the table still goes to stdout
    # every row has a value: an empty field (no camera outside the bounds) reads "-"
    rows = [ln.strip("│ ").split("│") for ln in r.stdout.splitlines() if ln.startswith("│")]
    assert rows and all(len(c) == 2 and c[1].strip() for c in rows), r.stdout
    assert any(c[0].strip() == "outside_bounds" and c[1].strip() == "-" for c in rows), r.stdout
    assert json.loads((tmp_path / "s.json").read_text())["frames"] == SHORT_FRAMES


def test_calibrate_bounds_json(tmp_path):
    r = _uvs("calibrate-bounds", "-c", str(SIM_CFG), "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["bounds"]["a11"] == [600.0, 1000.0] and data["margin"] == 1.1
    assert [c["gain"] for c in data["conditions"]] == ["k21", "k31", "k32"]
    for c in data["conditions"]:  # each damping gain is margin × its (31) lower bound
        assert c["ok"] and c["value"] == pytest.approx(1.1 * c["lower_bound"], rel=1e-12)
        assert data["gains"][c["gain"]] == c["value"]
    r = _uvs("calibrate-bounds", "--check", str(UNSAFE), "--json", cwd=tmp_path)
    assert r.returncode == 1
    data = json.loads(r.stdout)
    assert data["ok"] is False and not all(c["ok"] for c in data["conditions"])


# a simulation, a replay and a report: CI's slow set
@pytest.mark.slow
def test_simulate_report_and_info_json(tmp_path):
    r = _uvs("simulate", "-c", str(short_sim_config(tmp_path)), "-o", "sim.mcap", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    sim = json.loads(r.stdout)
    assert sim["frames"] > 0 and sim["out"] == "sim.mcap"
    pytest.importorskip("matplotlib")
    r = _uvs("report", str(GOLDEN), "-o", "r.png", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["out"] == "r.png" and (tmp_path / "r.png").is_file()


@pytest.mark.parametrize("log, fmt, profile, encodings", [
    ("approach.mcap", "mcap", "ros2", ["cdr"]),
    ("approach.bag", "rosbag1", "ros1", ["ros1"]),
    ("approach_ros2", "rosbag2", "ros2", ["cdr"]),
])
def test_info_tells_format_size_profile_encodings_and_times(tmp_path, log, fmt, profile, encodings):
    path = LOGS / log
    r = _uvs("info", str(path), "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else path.stat().st_size
    assert (data["format"], data["size_bytes"], data["profile"]) == (fmt, size, profile)
    assert data["message_encodings"] == encodings
    # the simulator's fixtures start at 1.7e18 ns = 2023-11-14T22:13:20 UTC and last 10 s
    assert data["start"] == "2023-11-14T22:13:20.000000000Z" and data["end"] == "2023-11-14T22:13:30.000000000Z"
    start = datetime.fromtimestamp(data["start_ns"] / 1e9, tz=timezone.utc)
    assert start.strftime("%Y-%m-%dT%H:%M:%S") == data["start"][:19]
    table = _uvs("info", str(path), cwd=tmp_path).stdout
    assert fmt in table and profile in table and "2023-11-14T22:13:20" in table


@pytest.mark.slow  # a compare study (5 s; test_cli_compare runs one in the default set); CI runs it
def test_compare_json(tmp_path):
    r = _uvs("compare", "-c", str(ROOT / "fixtures/compare/tiny.yaml"), "-o", "res", "-j", "1", "--json",
             cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["runs"] == sum(s["runs"] for s in data["summary"]) > 0
    assert all(Path(tmp_path, f).is_file() for f in data["files"])
    r = _uvs("compare", "-c", str(ROOT / "fixtures/compare/tiny.yaml"), "-o", "res", "-j", "1", cwd=tmp_path)
    assert r.returncode == 2 and "already exists (use --force" in r.stderr


def test_annotate_json(tmp_path):
    r = _uvs("annotate", str(LOGS / "approach.mcap"), "--topic", "/camera/image_raw/compressed",
             "--max-corners", "8", "-o", "t.yaml", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["out"] == "t.yaml" and data["png"] == "t.png" and 0 < data["points"] <= 8
    assert data["topic"] == "/camera/image_raw/compressed" and data["frame_index"] == 0
    assert (tmp_path / "t.yaml").is_file() and (tmp_path / "t.png").is_file()
