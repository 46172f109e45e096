"""A write that fails (here: a file-size limit, as a full disk would) is one line naming the file
with exit 2, and leaves neither the file nor a temporary one behind: OUT of replay and simulate
(MCAP, ROS 1, ROS 2), the report PNG, the gains file, annotate's target."""

from __future__ import annotations

import resource
import signal
import subprocess
import sys

import pytest

from uvs_testing import ROOT, short_sim_config, uvs_cmd

LOG = ROOT / "fixtures" / "logs" / "approach.mcap"
REPLAY_CFG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
SIM_CFG = ROOT / "fixtures" / "configs" / "approach.yaml"
GOLDEN = ROOT / "fixtures" / "golden" / "approach.golden.mcap"


def _run_limited(args: list[str], limit_bytes: int) -> subprocess.CompletedProcess:
    def limit() -> None:
        # past the limit write() fails with EFBIG (SIGXFSZ ignored), as it fails with ENOSPC
        # on a full disk: the same OSError path, without mounting a small file system
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return subprocess.run(uvs_cmd() + args, capture_output=True, text=True, timeout=300, preexec_fn=limit)


@pytest.mark.parametrize("name, args, limit", [
    # replay: the first frames of the approach log (short_logs), its images alone past the limit
    ("out.mcap", ["replay", "{short_log}", "-c", str(REPLAY_CFG), "-o", "{out}"], 300_000),
    # simulate in each format: CI's slow set
    pytest.param("sim.mcap", ["simulate", "-c", "{short_sim}", "-o", "{out}", "--format", "mcap"], 300_000,
                 marks=pytest.mark.slow),
    pytest.param("sim.bag", ["simulate", "-c", "{short_sim}", "-o", "{out}", "--format", "rosbag1"], 300_000,
                 marks=pytest.mark.slow),
    pytest.param("sim_ros2", ["simulate", "-c", "{short_sim}", "-o", "{out}", "--format", "rosbag2"], 300_000,
                 marks=pytest.mark.slow),
    # the report: CI's slow set (matplotlib's start-up; the other commands show the same rule)
    pytest.param("report.png", ["report", str(GOLDEN), "-o", "{out}"], 20_000, marks=pytest.mark.slow),
    ("gains.yaml", ["calibrate-bounds", "-c", str(SIM_CFG), "-o", "{out}"], 100),
    ("target.yaml", ["annotate", str(LOG), "--topic", "/camera/image_raw/compressed", "-o", "{out}"], 100),
])
def test_a_failed_write_is_one_line_and_leaves_nothing(tmp_path, short_logs, name, args, limit):
    out = tmp_path / "results" / name
    out.parent.mkdir()
    if name.endswith(".png"):
        # matplotlib builds its font cache on its first run in a fresh environment, and warns
        # on stderr when it cannot write it: built first, as any earlier plot would have
        subprocess.run([sys.executable, "-c", "import matplotlib.font_manager"], check=True, timeout=300)
    # simulate: 1 s of the approach scene, 11 raw frames, still well past the limit
    sim = str(short_sim_config(tmp_path)) if "{short_sim}" in args else ""
    log = str(short_logs()) if "{short_log}" in args else ""
    r = _run_limited([a.replace("{out}", str(out)).replace("{short_sim}", sim).replace("{short_log}", log)
                      for a in args], limit)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = [x for x in r.stderr.splitlines() if not x.startswith("uvs: warning")]
    assert len(lines) == 1 and lines[0].startswith(f"uvs: {out}") and "cannot write" in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert list(out.parent.iterdir()) == []  # neither the file nor a temporary one
