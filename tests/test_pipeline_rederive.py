"""Replaying a log that already holds /uvs/* channels (a `uvs simulate` log, an earlier replay).

The input's derived messages are kept byte for byte on /input/uvs/*, and the output's /uvs/* are
this run's only: one state and one command per frame, equal to the simulator's own within 1e-9.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from uvs_cli.diff import diff_outputs

ROOT = Path(__file__).resolve().parents[1]


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return [(c.topic, m.log_time, bytes(m.data)) for _, c, m in make_reader(f).iter_messages()]


def _short_sim_config(tmp: Path) -> Path:
    cfg = yaml.safe_load((ROOT / "fixtures/configs/approach.yaml").read_text())
    cfg["target"] = str(ROOT / "fixtures/targets/two_face_charuco.yaml")
    cfg["simulation"]["duration"] = 0.6
    cfg["estimator"] = "best"   # simulated and replayed with the same (default) estimator
    path = tmp / "sim.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _replay_config(tmp: Path) -> Path:
    cfg = yaml.safe_load((ROOT / "fixtures/configs/replay_approach.yaml").read_text())
    cfg["target"] = str(ROOT / "fixtures/targets/two_face_charuco.yaml")
    cfg["calibration"] = "per-frame"  # as approach.yaml simulates (uvs simulate writes no /uvs/camera_info)
    path = tmp / "replay.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


# a simulation and two replays: CI's slow set
@pytest.mark.slow
def test_replay_of_a_simulated_log_keeps_its_uvs_channels_on_input_topics(tmp_path: Path) -> None:
    sim, out = tmp_path / "sim.mcap", tmp_path / "out.mcap"
    subprocess.run(["uvs", "simulate", "-c", str(_short_sim_config(tmp_path)), "-o", str(sim),
                    "--compressed"],
                   check=True, capture_output=True, timeout=300)
    # --no-track: the simulator's servo loop detects every frame; the replay reproduces it
    # exactly when it does the same
    subprocess.run(["uvs", "replay", str(sim), "-c", str(_replay_config(tmp_path)), "-o", str(out), "-j", "1",
                    "--no-track"], check=True, capture_output=True, timeout=300)
    inp, got = _messages(sim), _messages(out)
    n_frames = sum(1 for t, _, _ in inp if t == "/uvs/state")
    assert n_frames > 0
    assert sum(1 for t, _, _ in got if t == "/uvs/state") == n_frames
    assert sum(1 for t, _, _ in got if t == "/uvs/cmd") == n_frames
    # every input message is in OUT byte for byte, its /uvs/* under /input/uvs/*
    renamed = sorted(("/input" + t if t.startswith("/uvs/") else t, lt, d) for t, lt, d in inp)
    assert sorted(m for m in got if not m[0].startswith("/uvs/")) == renamed
    result = diff_outputs(sim, out, rtol=1e-9, atol=1e-12)
    assert result.equal, result.message
