"""Every file uvs writes gets the mode a plain open() gives under the user's umask (0666 less
the umask), not the private 0600 of the temporary file it was written to: OUT of replay and
simulate (MCAP, ROS 1 bag), the summary JSON, the report PNG, the gains YAML."""

from __future__ import annotations

import os
import stat
import subprocess

import pytest

from uvs_testing import ROOT, short_sim_config, uvs_cmd

LOG = ROOT / "fixtures" / "logs" / "approach.mcap"
REPLAY_CFG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
SIM_CFG = ROOT / "fixtures" / "configs" / "approach.yaml"
GOLDEN = ROOT / "fixtures" / "golden" / "approach.golden.mcap"


def _run(args: list[str], mask: int) -> subprocess.CompletedProcess:
    return subprocess.run(uvs_cmd() + args, capture_output=True, text=True, timeout=300,
                          preexec_fn=lambda: os.umask(mask))


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("mask", [0o002, 0o027])
def test_replay_out_and_summary_get_the_umask_mode(tmp_path, short_logs, mask):
    out, js = tmp_path / "out.mcap", tmp_path / "summary.json"
    r = _run(["replay", str(short_logs()), "-c", str(REPLAY_CFG), "-o", str(out), "-j", "1",
              "--summary-json", str(js)], mask)
    assert r.returncode == 0, r.stderr
    assert _mode(out) == 0o666 & ~mask
    assert _mode(js) == 0o666 & ~mask


@pytest.mark.parametrize("name, args", [
    ("report.png", ["report", str(GOLDEN), "-o", "{out}"]),
    ("gains.yaml", ["calibrate-bounds", "-c", str(SIM_CFG), "-o", "{out}"]),
    ("sim.mcap", ["simulate", "-c", "{short_sim}", "-o", "{out}"]),
    pytest.param("sim.bag", ["simulate", "-c", "{short_sim}", "-o", "{out}", "--format", "rosbag1"],
                 marks=pytest.mark.slow),  # the second simulate format: CI's slow set
])
def test_result_files_get_the_umask_mode(tmp_path, name, args):
    if name == "report.png":
        pytest.importorskip("matplotlib")
    out = tmp_path / name
    sim = str(short_sim_config(tmp_path)) if "{short_sim}" in args else ""  # 1 s of the scene
    r = _run([a.replace("{out}", str(out)).replace("{short_sim}", sim) for a in args], 0o002)
    assert r.returncode == 0, r.stderr
    assert _mode(out) == 0o664
