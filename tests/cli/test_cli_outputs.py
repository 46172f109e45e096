"""`-o` decides the output format and is never silently overwritten:

- OUT.bag is a ROS 1 bag and OUT/ a ROS 2 bag (MCAP storage), which rosbags' AnyReader opens,
  with /uvs/cmd and /uvs/state decodable; a .bag input still gets MCAP by default; any other
  suffix is refused.
- an existing OUT (replay, simulate, report, compare results) is refused with one line and left
  as it was; --force replaces it."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from uvs_testing import ROOT, SHORT_FRAMES, short_sim_config, uvs_cmd

LOGS = ROOT / "fixtures" / "logs"
CFG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
SIM_CFG = ROOT / "fixtures" / "configs" / "approach.yaml"
GOLDEN = ROOT / "fixtures" / "golden" / "approach.golden.mcap"


def _uvs(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(uvs_cmd() + list(args), capture_output=True, text=True, timeout=300, cwd=cwd)


def _replay(log: Path, out: str, *extra: str) -> subprocess.CompletedProcess:
    return _uvs("replay", str(log), "-c", str(CFG), "-o", out, "-j", "2", *extra)


def _derived(path: Path) -> dict[str, int]:
    """Messages per /uvs/* topic, each deserialised by rosbags' AnyReader."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    counts: dict[str, int] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic.startswith("/uvs/")]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/uvs/cmd":
                assert all(abs(x) < 1e3 for x in (msg.twist.linear.x, msg.twist.angular.z))
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    return counts


# the logs replayed here are the first SHORT_FRAMES frames of the approach fixture, in its formats
@pytest.mark.parametrize("fmt", ["mcap", "rosbag1"])
def test_a_bag_name_writes_a_ros1_bag(tmp_path, short_logs, fmt):
    out = tmp_path / "out.bag"
    r = _replay(short_logs(fmt), str(out))
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:13] == b"#ROSBAG V2.0\n"
    counts = _derived(out)
    assert counts["/uvs/cmd"] == counts["/uvs/state"] == counts["/uvs/annotations"] == SHORT_FRAMES


@pytest.mark.parametrize("fmt", ["mcap", "rosbag2"])
def test_a_folder_name_writes_a_ros2_bag_with_mcap_storage(tmp_path, short_logs, fmt):
    out = tmp_path / "out"
    r = _replay(short_logs(fmt), f"{out}/")
    assert r.returncode == 0, r.stderr
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    counts = _derived(out)
    assert counts["/uvs/cmd"] == counts["/uvs/state"] == SHORT_FRAMES


def test_a_ros1_log_into_a_ros2_bag_is_refused(tmp_path):
    r = _replay(LOGS / "approach.bag", str(tmp_path / "out"))
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
    assert "ROS 2 bag cannot hold" in r.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["out.txt", "out.db3"])
def test_other_suffixes_are_refused(tmp_path, name):
    r = _replay(LOGS / "approach.mcap", str(tmp_path / name))
    assert r.returncode == 2 and r.stderr.splitlines() == [r.stderr.strip()], r.stderr
    assert "unknown output suffix" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_out_format_must_agree_with_the_name(tmp_path):
    r = _replay(LOGS / "approach.mcap", str(tmp_path / "out.mcap"), "--out-format", "rosbag1")
    assert r.returncode == 2 and "--out-format rosbag1 needs a .bag name" in r.stderr, r.stderr


def test_a_bag_input_still_defaults_to_mcap(tmp_path, short_logs):
    log = tmp_path / "approach.bag"
    shutil.copy(short_logs("rosbag1"), log)
    r = _uvs("replay", str(log), "-c", str(CFG), "-j", "2")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "approach.uvs.mcap").read_bytes()[:8] == b"\x89MCAP0\r\n"


# the two ROS formats: CI's slow set
@pytest.mark.parametrize("name", ["out.mcap", pytest.param("out.bag", marks=pytest.mark.slow),
                                  pytest.param("out", marks=pytest.mark.slow)])
def test_an_existing_out_is_refused_unless_force(tmp_path, short_logs, name):
    out, log = tmp_path / name, short_logs()
    assert _replay(log, str(out)).returncode == 0
    before = sorted(p.stat().st_mtime_ns for p in [out, *out.glob("*")])
    r = _replay(log, str(out))
    assert r.returncode == 2, r.stderr
    assert r.stderr.splitlines() == [f"uvs: {out}: already exists (use --force to replace it)"]
    assert sorted(p.stat().st_mtime_ns for p in [out, *out.glob("*")]) == before
    r = _replay(log, str(out), "--force")
    assert r.returncode == 0, r.stderr
    assert _derived(out)["/uvs/state"] == SHORT_FRAMES if name != "out.mcap" else out.stat().st_size > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # no work folder left behind


def test_the_unfinished_output_of_a_killed_run_is_named_by_the_next_run_and_left_alone(tmp_path, short_logs):
    """SIGKILL leaves the temporary OUT (.OUT.*.tmp) behind, since nothing runs to remove it:
    the next run to that OUT says where it is and what to do, and never removes it (it may be
    another run's, being written now)."""
    out, log = tmp_path / "out.mcap", short_logs()
    stale = tmp_path / ".out.mcap.k3xv9q.tmp"
    stale.write_bytes(b"\x89MCAP0\r\n" + bytes(2_000_000))
    r = _replay(log, str(out), "--json")
    assert r.returncode == 0, r.stderr
    import json

    notes = json.loads(r.stdout)["warnings"]
    assert [n for n in notes if str(stale) in n] == [
        f"{stale}, 2.0 MB is the unfinished output of an earlier run to {out} that was stopped before "
        f"it could clean up (killed?): delete it, unless another uvs is writing {out} now"], notes
    assert stale.exists() and sorted(p.name for p in tmp_path.iterdir()) == [stale.name, "out.mcap"]


def test_force_never_removes_a_folder_that_is_not_a_bag(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "keep.jpg").write_bytes(b"x")
    r = _replay(LOGS / "approach.mcap", str(folder), "--force")
    assert r.returncode == 2 and "not a ROS 2 bag directory" in r.stderr, r.stderr
    assert (folder / "keep.jpg").read_bytes() == b"x"


@pytest.mark.slow   # 6 s; CI runs it with the other simulate file-mode variants
def test_simulate_refuses_an_existing_log_and_writes_a_bag_for_a_bag_name(tmp_path):
    out = tmp_path / "sim.bag"
    sim_cfg = short_sim_config(tmp_path)  # 1 s of the approach scene
    r = _uvs("simulate", "-c", str(sim_cfg), "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert out.read_bytes()[:13] == b"#ROSBAG V2.0\n"  # no longer MCAP bytes under a .bag name
    r = _uvs("simulate", "-c", str(sim_cfg), "-o", str(out))
    assert r.returncode == 2 and "already exists (use --force" in r.stderr, r.stderr
    assert _uvs("simulate", "-c", str(sim_cfg), "-o", str(out), "--force").returncode == 0
    r = _uvs("simulate", "-c", str(sim_cfg), "-o", str(tmp_path / "sim2"))
    assert r.returncode == 0, r.stderr
    meta = yaml.safe_load((tmp_path / "sim2" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"


def test_report_and_gains_refuse_an_existing_file(tmp_path):
    pytest.importorskip("matplotlib")
    png, gains = tmp_path / "r.png", tmp_path / "g.yaml"
    png.write_bytes(b"old")
    gains.write_text("old")
    r = _uvs("report", str(GOLDEN), "-o", str(png))
    assert r.returncode == 2 and "already exists" in r.stderr and png.read_bytes() == b"old"
    r = _uvs("calibrate-bounds", "-c", str(SIM_CFG), "-o", str(gains))
    assert r.returncode == 2 and "already exists" in r.stderr and gains.read_text() == "old"
    assert _uvs("report", str(GOLDEN), "-o", str(png), "--force").returncode == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert _uvs("calibrate-bounds", "-c", str(SIM_CFG), "--output", str(gains), "--force").returncode == 0
    assert "gains" in yaml.safe_load(gains.read_text())


def test_annotate_and_rig_print_refuse_existing_files(tmp_path):
    target = tmp_path / "t.yaml"
    (tmp_path / "t.png").write_bytes(b"old")  # the PNG beside the target counts too
    r = _uvs("annotate", str(LOGS / "approach.mcap"), "--topic", "/camera/image_raw/compressed",
             "--max-corners", "8", "-o", str(target))
    assert r.returncode == 2 and "t.png: already exists (use --force" in r.stderr, r.stderr
    assert not target.exists() and (tmp_path / "t.png").read_bytes() == b"old"
    r = _uvs("annotate", str(LOGS / "approach.mcap"), "--topic", "/camera/image_raw/compressed",
             "--max-corners", "8", "-o", str(target), "--force")
    assert r.returncode == 0, r.stderr
    rig = ROOT / "fixtures" / "targets" / "two_face_charuco.yaml"
    board_a = tmp_path / "rig-A.png"
    board_a.write_bytes(b"old")
    r = _uvs("rig", "print", str(rig), "-o", str(tmp_path / "rig.png"), "--dpi", "50")
    assert r.returncode == 2 and "rig-A.png: already exists" in r.stderr, r.stderr
    assert board_a.read_bytes() == b"old" and not (tmp_path / "rig-B.png").exists()
    r = _uvs("rig", "print", str(rig), "-o", str(tmp_path / "rig.png"), "--dpi", "50", "--force")
    assert r.returncode == 0, r.stderr
    assert board_a.read_bytes()[:4] == b"\x89PNG"


def test_a_bad_estimator_name_is_blamed_on_where_it_came_from(tmp_path):
    """--estimator on the command line is named as the culprit, not the config (which may have
    no estimator key at all); a bad name in the config names the config file."""
    r = _replay(LOGS / "approach.mcap", str(tmp_path / "o.mcap"), "--estimator", "pinhol")
    assert r.returncode == 2 and r.stderr.splitlines() == [r.stderr.strip()], r.stderr
    assert r.stderr.startswith("uvs: --estimator: unknown estimator 'pinhol'"), r.stderr
    cfg = yaml.safe_load(CFG.read_text())
    cfg["estimator"], cfg["target"] = "pinhol", str(ROOT / "fixtures" / "targets" / "two_face_charuco.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(cfg))
    r = _uvs("replay", str(LOGS / "approach.mcap"), "-c", str(bad), "-o", str(tmp_path / "p.mcap"))
    assert r.returncode == 2 and f"{bad}: estimator: unknown estimator 'pinhol'" in r.stderr, r.stderr
    assert not (tmp_path / "o.mcap").exists() and not (tmp_path / "p.mcap").exists()
    # named before OUT's existence: --force would not have helped
    (tmp_path / "o.mcap").write_bytes(b"old")
    r = _replay(LOGS / "approach.mcap", str(tmp_path / "o.mcap"), "--estimator", "pinhol")
    assert r.returncode == 2 and r.stderr.startswith("uvs: --estimator: unknown estimator 'pinhol'"), r.stderr
    assert (tmp_path / "o.mcap").read_bytes() == b"old"
