"""`uvs replay` of a simulated log reproduces the simulator's own derived channels, and nothing in
the controller path reads /sim/intrinsics (the true A)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore

from uvs_cli.config import load_config
from uvs_cli.diff import diff_outputs
from uvs_cli.logs.readback import read_derived
from uvs_cli.replay.run import ReplayOptions, replay
from uvs_cli.sim.logtools import DERIVED_PREFIX, rewrite_mcap
from uvs_cli.sim.simulator import INTRINSICS_TOPIC, run_simulation, setup_from_config

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "fixtures" / "configs" / "approach.yaml"


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIG)


@pytest.fixture(scope="module")
def sim_log(cfg, tmp_path_factory):
    """2 s at 10 Hz (21 frames) of the approach scene with σ = 1 noise, CompressedImage png."""
    setup = dataclasses.replace(setup_from_config(cfg), duration=2.0)
    out = tmp_path_factory.mktemp("simreplay") / "sim.mcap"
    run_simulation(setup, cfg, out, seed=11, compressed=True)
    return out


def _replay(log: Path, cfg, out: Path, jobs: int = 2) -> Path:
    # --no-track: the simulator's own servo loop detects every frame, and the replay reproduces
    # it exactly when it does the same (tracking carries corners ~0.02 px from detected ones)
    replay(ReplayOptions(log=log, config=cfg, out=out, jobs=jobs, track=False))
    return out


@pytest.mark.parametrize("as_recording", [False, True])
def test_replay_reproduces_the_simulator(cfg, sim_log, tmp_path, as_recording):
    """The simulated log itself (its /uvs/* then sit on /input/uvs/* of OUT), and the same log
    as a bare recording without them."""
    log = _recording(sim_log, tmp_path / "rec.mcap") if as_recording else sim_log
    out = _replay(log, cfg, tmp_path / "replayed.mcap")
    res = diff_outputs(sim_log, out, rtol=1e-9, atol=1e-12)
    assert res.equal, res.message
    # not vacuous: the run servoed (valid frames, non-zero commands) and the replay saw them all
    d = read_derived(out)
    assert len(d["/uvs/state"]) == 21 and all(s["valid"] for s in d["/uvs/state"])
    assert np.linalg.norm(d["/uvs/cmd"][0]["twist"]["angular"]["x"]) > 0


def _recording(sim_log: Path, dst: Path, transform=None) -> Path:
    """The simulated log as a camera recording: without the simulator's own /uvs/* channels
    (what a camera rig would record; the replay derives /uvs/* from it)."""
    rewrite_mcap(sim_log, dst, drop=lambda topic: topic.startswith(DERIVED_PREFIX), transform=transform)
    return dst


def _wrong_intrinsics(topic: str, data: bytes) -> bytes:
    """A well-formed CameraInfo whose K, P are a different camera altogether."""
    if topic != INTRINSICS_TOPIC:
        return data
    ts = get_typestore(Stores.ROS2_HUMBLE)
    msg = ts.deserialize_cdr(data, "sensor_msgs/msg/CameraInfo")
    assert msg.k[0] > 0
    msg.k = np.array([1500.0, 50.0, 100.0, 0.0, 400.0, 90.0, 0.0, 0.0, 1.0])
    msg.p = np.array([1500.0, 50.0, 100.0, 0.0, 0.0, 400.0, 90.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    return bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/CameraInfo"))


@pytest.mark.parametrize("how", ["drop", "garble"])
def test_controller_path_never_reads_the_true_intrinsics(cfg, sim_log, tmp_path, how):
    """Replaying with /sim/intrinsics removed, or holding another camera, changes no derived value."""
    ref = _replay(_recording(sim_log, tmp_path / "rec.mcap"), cfg, tmp_path / "ref.mcap", jobs=1)
    tampered = tmp_path / f"{how}.mcap"
    if how == "drop":
        rewrite_mcap(tmp_path / "rec.mcap", tampered, drop=lambda topic: topic == INTRINSICS_TOPIC)
    else:
        rewrite_mcap(tmp_path / "rec.mcap", tampered, transform=_wrong_intrinsics)
    topics = {c.topic for c in make_reader(open(tampered, "rb")).get_summary().channels.values()}
    assert (INTRINSICS_TOPIC in topics) == (how == "garble")
    out = _replay(tampered, cfg, tmp_path / f"{how}.uvs.mcap", jobs=1)
    res = diff_outputs(ref, out, rtol=0.0, atol=0.0)
    assert res.equal, res.message


def test_no_controller_path_module_names_the_intrinsics_topic():
    """Belt and braces: geometry, control, vision and the pipeline never name the topic."""
    pkg = ROOT / "uvs_cli"
    files = [*(pkg / "geometry").rglob("*.py"), *(pkg / "control").rglob("*.py"),
             *(pkg / "vision").rglob("*.py"), *(pkg / "replay").rglob("*.py")]
    assert len(files) > 5
    assert [p.name for p in files if "/sim/intrinsics" in p.read_text()] == []
