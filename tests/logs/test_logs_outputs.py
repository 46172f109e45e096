"""The output format follows OUT's name (.mcap, .bag, a folder), --out-format overrides it, and a
name that contradicts it or has another suffix is refused; an existing OUT is refused without
force, and even with it only a file or a ROS 2 bag directory is replaced."""

from __future__ import annotations

import pytest

from uvs_cli.errors import UvsError
from uvs_cli.logs.outputs import default_out, output_format, refuse_existing


@pytest.mark.parametrize("name, fmt", [
    ("out.mcap", "mcap"), ("OUT.MCAP", "mcap"), ("out.bag", "rosbag1"), ("dir/out.bag", "rosbag1"),
    ("out", "rosbag2"), ("out/", "rosbag2"), ("run.2024/", "rosbag2"), (None, "mcap"),
])
def test_format_from_the_name(name, fmt):
    assert output_format(name) == fmt


@pytest.mark.parametrize("name", ["out.txt", "out.db3", "out.mcap.gz", "run.2024"])
def test_other_suffixes_are_refused(name):
    with pytest.raises(UvsError, match="unknown output suffix"):
        output_format(name)


def test_explicit_format():
    assert output_format(None, "rosbag1") == "rosbag1"
    assert output_format("run.2024", "rosbag2") == "rosbag2"
    assert output_format("out.bag", "rosbag1") == "rosbag1"
    for name, fmt in (("out.mcap", "rosbag1"), ("out.bag", "mcap"), ("out/", "rosbag1"), ("out.mcap", "rosbag2")):
        with pytest.raises(UvsError, match=f"--out-format {fmt} needs"):
            output_format(name, fmt)
    with pytest.raises(UvsError, match="unknown format"):
        output_format("out.mcap", "avi")


def test_an_existing_directory_is_a_ros2_bag_name(tmp_path):
    d = tmp_path / "bag.v1"
    d.mkdir()
    assert output_format(str(d)) == "rosbag2"


def test_default_out(tmp_path):
    log = tmp_path / "run.bag"
    assert default_out(log) == tmp_path / "run.uvs.mcap"  # a .bag input still gets MCAP by default
    assert default_out(log, "rosbag1") == tmp_path / "run.uvs.bag"
    assert default_out(log, "rosbag2") == tmp_path / "run.uvs"
    bag2 = tmp_path / "bag2"
    bag2.mkdir()
    assert default_out(bag2) == tmp_path / "bag2.uvs.mcap"


def test_refuse_existing(tmp_path):
    f = tmp_path / "out.mcap"
    refuse_existing(f, "mcap", force=False)  # absent: fine
    f.write_bytes(b"x")
    with pytest.raises(UvsError, match=r"already exists \(pass force=True to replace it\)"):
        refuse_existing(f, "mcap", force=False)
    refuse_existing(f, "mcap", force=True)
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "a.jpg").write_bytes(b"x")
    with pytest.raises(UvsError, match="not a ROS 2 bag directory"):
        refuse_existing(folder, "rosbag2", force=True)  # --force never removes some other folder
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    refuse_existing(folder, "rosbag2", force=True)
    with pytest.raises(UvsError, match="OUT is a directory"):
        refuse_existing(folder, "mcap", force=True)
