"""Golden files: replaying the shipped fixture logs reproduces fixtures/golden/* (through `uvs diff`
with the tolerances written beside each golden file), on any CPU.

The golden files are made by tools/make_golden.py only; a failure here means the numbers changed:
if that was deliberate, regenerate them and say why in the commit. The same tolerances must
still catch a real change: 0.1 % of one gain, or 0.01 px of the corners of one frame.
CI also runs this file under other CPU dispatch variants (tools/dispatch.py, .ci/run).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from uvs_testing import ROOT, make_golden, uvs_cmd


MG = make_golden()
sys.path.insert(0, str(ROOT / "tools"))
import dispatch  # noqa: E402


@pytest.mark.parametrize("name", sorted(MG.FIXTURES))
def test_replay_of_fixture_matches_golden(name, tmp_path):
    golden = MG.golden_out(name)
    assert golden.exists(), f"{golden} missing: run tools/make_golden.py"
    s = MG.replay_fixture(name, tmp_path / f"{name}.uvs.mcap")
    r = subprocess.run(uvs_cmd() + ["diff", str(golden), str(s.out), "--tolerances", str(MG.golden_meta(name))],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_golden_files_record_their_tolerances_and_variants():
    for name in MG.FIXTURES:
        meta = yaml.safe_load(MG.golden_meta(name).read_text())
        assert meta["golden"] == MG.golden_out(name).name
        assert meta["tolerances"]["/uvs/state"]["rbar"]["kind"] == "rotation"
        held = {v for v, r in meta["variants"].items() if r["result"] == "held"}
        assert {"default", "openblas-prescott", "opencv-no-sse4"} <= held, meta["variants"]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(MG.FIXTURES))
def test_replays_under_two_dispatch_variants_agree_within_the_default_tolerances(name, tmp_path):
    """OpenBLAS's SSE3 kernels and OpenCV without SSE4/AVX against the default build: the
    replays differ in their last bits only, far inside uvs diff's default tolerances."""
    outs = []
    for variant in ("openblas-prescott", "opencv-no-sse4"):
        outs.append(tmp_path / f"{variant}.mcap")
        MG.replay_under(name, variant, outs[-1])
    r = subprocess.run(uvs_cmd() + ["diff", *map(str, outs)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def _config_with(tmp_path: Path, change) -> Path:
    src = ROOT / MG.FIXTURES["approach"][1]
    cfg = yaml.safe_load(src.read_text())
    cfg["target"] = str((src.parent / cfg["target"]).resolve())
    change(cfg["gains"])
    out = tmp_path / "changed.yaml"
    out.write_text(yaml.safe_dump(cfg))
    return out


def _scale(keys: tuple, index: int | None = None, factor: float = 1.001):
    def change(gains):
        d = gains
        for k in keys[:-1]:
            d = d[k]
        if index is None:
            d[keys[-1]] = d[keys[-1]] * factor
        else:
            d[keys[-1]][index] = d[keys[-1]][index] * factor
    return change


@pytest.mark.slow
@pytest.mark.parametrize("keys, index, channel, field", [
    (("rotation", "k11"), None, "/uvs/cmd", "twist.angular"),
    (("translation", "kv"), 0, "/uvs/cmd", "twist.linear"),
    (("translation", "kv"), 2, "/uvs/cmd", "twist.linear"),
    (("adaptation", "gamma1"), None, "/uvs/state", "phi1"),
    (("adaptation", "gamma2"), None, "/uvs/state", "phi2"),
    (("adaptation", "gamma3"), None, "/uvs/state", "phi3"),
])
def test_a_gain_changed_by_a_tenth_of_a_percent_fails_naming_the_channel(tmp_path, keys, index, channel, field):
    cfg = _config_with(tmp_path, _scale(keys, index))
    out = tmp_path / "changed.uvs.mcap"
    subprocess.run(uvs_cmd() + ["replay", str(ROOT / MG.FIXTURES["approach"][0]), "-c", str(cfg), "-o", str(out)],
                   check=True, capture_output=True)
    r = subprocess.run(uvs_cmd() + ["diff", str(MG.golden_out("approach")), str(out), "--tolerances",
                                    str(MG.golden_meta("approach")), "--json"], capture_output=True, text=True)
    assert r.returncode == 1, r.stdout + r.stderr
    import json
    found = {(d["channel"], d["field"]) for d in json.loads(r.stdout)["differences"]}
    assert (channel, field) in found, found


def test_a_hundredth_of_a_pixel_on_one_frame_fails_naming_the_channel(tmp_path, monkeypatch):
    """Every detected corner of frame 30 moved by 0.01 px: the golden comparison must see it."""
    from uvs_cli.config import load_config
    from uvs_cli.diff import diff_outputs
    from uvs_cli.replay.run import ReplayOptions, replay
    from uvs_cli.replay.step import ServoStep

    frame_fn, seen = ServoStep.step, [0]

    def frame(self, det):
        k = seen[0]
        seen[0] += 1
        if k == 30 and det.corners is not None:
            boards = tuple(replace(b, xy=np.asarray(b.xy, float) + [0.01, 0.0]) for b in det.corners.boards)
            det = replace(det, corners=replace(det.corners, boards=boards), vision=None)
        return frame_fn(self, det)

    monkeypatch.setattr(ServoStep, "step", frame)
    log, cfg = MG.FIXTURES["approach"]
    s = replay(ReplayOptions(log=ROOT / log, config=load_config(ROOT / cfg),
                             out=tmp_path / "shifted.uvs.mcap", jobs=2))
    res = diff_outputs(MG.golden_out("approach"), s.out, MG.golden_meta("approach"))
    assert not res.equal
    fields = {(d.channel, d.field) for d in res.differences}
    assert ("/uvs/state", "points") in fields and ("/uvs/cmd", "twist.linear") in fields, res.message
    # per frame, the first difference is at frame 30; /uvs/camera_info (one message per fit of
    # the camera estimate, not per frame) changes at the first fit that saw frame 30
    assert min(d.frame for d in res.differences if d.channel != "/uvs/camera_info") == 30, res.message
    lines = [d.line() for d in res.differences]
    assert all(" at frame 30 " in ln for ln in lines if not ln.startswith("/uvs/camera_info")), lines


def test_uvs_diff_exits_1_naming_the_difference():
    a, b = MG.golden_out("approach"), MG.golden_out("faults")
    r = subprocess.run(uvs_cmd() + ["diff", str(a), str(b)], capture_output=True, text=True)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "/uvs/" in r.stdout + r.stderr


# the ROS 1 bag: CI's slow set (ROS 2 and the Foxglove MCAP stay)
@pytest.mark.parametrize("log", [pytest.param("approach.bag", marks=pytest.mark.slow), "approach_ros2",
                                 "approach_foxglove.mcap"])
def test_same_images_from_any_log_format_give_the_golden_output(log, tmp_path):
    """ROS 1 bag, ROS 2 bag directory (default OUT beside it) and a json-family MCAP of the same
    frames: the derived channels equal the MCAP's golden file (diff decodes each with its schema)."""
    from uvs_cli.config import load_config
    from uvs_cli.replay.run import ReplayOptions, replay

    src = ROOT / "fixtures" / "logs" / log
    work = tmp_path / log
    if src.is_dir():
        shutil.copytree(src, work)
    else:
        shutil.copy(src, work)
    cfg = load_config(ROOT / MG.FIXTURES["approach"][1])
    s = replay(ReplayOptions(log=work, config=cfg, jobs=2))
    assert s.out == tmp_path / f"{Path(log).stem}.uvs.mcap"
    r = subprocess.run(uvs_cmd() + ["diff", str(MG.golden_out("approach")), str(s.out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def _rewrite_ros2_bag(src: Path, dst: Path, mode: str) -> None:
    """The ROS 2 fixture bag as rosbag2 would record it with mcap storage and its own zstd
    compression (``mode`` file: the .mcap itself compressed; message: each message alone)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer

    w = Writer(dst, version=8, storage_plugin=StoragePlugin.MCAP)
    if mode != "none":
        w.set_compression(CompressionMode[mode.upper()], CompressionFormat.ZSTD)
    with Reader(src) as r:
        w.open()
        conns = {c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest)
                 for c in r.connections}
        for c, t, data in r.messages():
            w.write(conns[c.id], t, data)
        w.close()


# one mode in the default run, the other two in CI's slow set
@pytest.mark.parametrize("mode", [pytest.param("none", marks=pytest.mark.slow), "file",
                                  pytest.param("message", marks=pytest.mark.slow)])
def test_ros2_bag_with_mcap_storage_and_rosbag2_compression_gives_the_golden_output(mode, tmp_path):
    """`ros2 bag record -s mcap --compression-mode file|message`: the same frames, read through
    rosbags' decompression, replay to the MCAP fixture's golden file."""
    from uvs_cli.config import load_config
    from uvs_cli.logs.reader import open_log
    from uvs_cli.replay.run import ReplayOptions, replay

    bag = tmp_path / f"bag_{mode}"
    _rewrite_ros2_bag(ROOT / "fixtures" / "logs" / "approach_ros2", bag, mode)
    assert len(list(open_log(bag).iter_raw())) == 204
    cfg = load_config(ROOT / MG.FIXTURES["approach"][1])
    s = replay(ReplayOptions(log=bag, config=cfg, jobs=2))
    assert s.frames == 101 and s.valid == 101
    r = subprocess.run(uvs_cmd() + ["diff", str(MG.golden_out("approach")), str(s.out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
