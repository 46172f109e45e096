"""Golden files: replaying the shipped fixture logs reproduces fixtures/golden/* (through `uvs diff`).

The golden files are made by tools/make_golden.py only; a failure here means the numbers changed:
if that was deliberate, regenerate them and say why in the commit.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from uvs_testing import ROOT, make_golden, uvs_cmd


MG = make_golden()


@pytest.mark.parametrize("name", sorted(MG.FIXTURES))
def test_replay_of_fixture_matches_golden(name, tmp_path):
    golden = MG.golden_out(name)
    assert golden.exists(), f"{golden} missing: run tools/make_golden.py"
    s = MG.replay_fixture(name, tmp_path / f"{name}.uvs.mcap")
    r = subprocess.run(uvs_cmd() + ["diff", str(golden), str(s.out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_uvs_diff_exits_1_naming_the_difference():
    a, b = MG.golden_out("approach"), MG.golden_out("faults")
    r = subprocess.run(uvs_cmd() + ["diff", str(a), str(b)], capture_output=True, text=True)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "/uvs/" in r.stdout + r.stderr


@pytest.mark.parametrize("log", ["approach.bag", "approach_ros2", "approach_foxglove.mcap"])
def test_same_images_from_any_log_format_give_the_golden_output(log, tmp_path):
    """ROS 1 bag, ROS 2 bag directory (default OUT beside it) and a json-family MCAP of the same
    frames: the derived channels equal the MCAP's golden file (diff decodes each with its schema)."""
    from uvs_cli.config import load_config
    from uvs_cli.pipeline import ReplayOptions, replay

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


@pytest.mark.parametrize("mode", ["none", "file", "message"])
def test_ros2_bag_with_mcap_storage_and_rosbag2_compression_gives_the_golden_output(mode, tmp_path):
    """`ros2 bag record -s mcap --compression-mode file|message`: the same frames, read through
    rosbags' decompression, replay to the MCAP fixture's golden file."""
    from uvs_cli.config import load_config
    from uvs_cli.logs.reader import open_log
    from uvs_cli.pipeline import ReplayOptions, replay

    bag = tmp_path / f"bag_{mode}"
    _rewrite_ros2_bag(ROOT / "fixtures" / "logs" / "approach_ros2", bag, mode)
    assert len(list(open_log(bag).iter_raw())) == 204
    cfg = load_config(ROOT / MG.FIXTURES["approach"][1])
    s = replay(ReplayOptions(log=bag, config=cfg, jobs=2))
    assert s.frames == 101 and s.valid == 101
    r = subprocess.run(uvs_cmd() + ["diff", str(MG.golden_out("approach")), str(s.out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
