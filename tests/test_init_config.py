"""`uvs init LOG` → `uvs replay LOG -c CONFIG` with no hand editing, on simulated logs whose true
camera and rig are known: the bounds hold the true K, the recognised rig is the one rendered, and
the replay is valid on every frame. Also: no camera_info (bounds from the image size), no rig
(a points template, and replay says what is missing)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from uvs_cli.init_config import bounds_from_k, bounds_from_size

ROOT = Path(__file__).resolve().parents[1]
APPROACH = ROOT / "fixtures" / "configs" / "approach.yaml"
TRUE_A = np.array([[800.0, 4.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])


def _uvs(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "uvs_cli", *args], capture_output=True, text=True,
                          timeout=600, cwd=cwd)


def _holds(bounds: dict, A: np.ndarray) -> bool:
    return (bounds["a11"][0] < A[0, 0] < bounds["a11"][1] and bounds["a22"][0] < A[1, 1] < bounds["a22"][1]
            and abs(A[0, 1]) < bounds["a12_max"] and abs(A[0, 2]) < bounds["a13_max"]
            and abs(A[1, 2]) < bounds["a23_max"])


def test_bounds_from_k_map_fx_fy_skew_cx_cy():
    K = np.array([[512.0, -3.0, 300.0], [0.0, 498.0, 201.0], [0.0, 0.0, 1.0]])
    b = bounds_from_k(K, 0.1)
    assert b["a11"] == pytest.approx([460.8, 563.2]) and b["a22"] == pytest.approx([448.2, 547.8])
    assert b["a12_max"] == pytest.approx(5.12)      # 1 % of fx beats 1.1 x |skew| = 3.3
    assert b["a13_max"] == pytest.approx(330.0) and b["a23_max"] == pytest.approx(221.1)
    assert _holds(b, K)


def test_bounds_from_size_span_the_field_of_view_range():
    b = bounds_from_size(640, 480)
    # 100 degrees: fx = 320 / tan(50°); 40 degrees: 320 / tan(20°)
    assert b["a11"] == pytest.approx([320 / math.tan(math.radians(50)), 320 / math.tan(math.radians(20))], rel=1e-5)
    assert _holds(b, TRUE_A) and b["a12_max"] > 0


def _sim_config(tmp: Path, target: Path | None = None, rig: dict | None = None, duration: float = 3) -> Path:
    doc = yaml.safe_load(APPROACH.read_text())
    doc["target"] = str(target or (APPROACH.parent / doc["target"]).resolve())
    doc["simulation"]["duration"] = duration
    if rig is not None:
        doc["simulation"]["rig"] = rig
    p = tmp / "sim.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def _init_then_replay(tmp: Path, log: str) -> tuple[dict, dict, dict]:
    r = _uvs("init", log, "-o", "my.yaml", cwd=tmp)
    assert r.returncode == 0, r.stderr
    assert "still missing" not in r.stdout
    for word in ("topic:", "bounds:", "desired: last", "target:", "a11 = fx"):
        assert word in r.stdout, r.stdout
    summary = tmp / "summary.json"
    r = _uvs("replay", log, "-c", "my.yaml", "-o", "out.mcap", "-j", "1", "--summary-json", str(summary), cwd=tmp)
    assert r.returncode == 0, r.stderr
    cfg = yaml.safe_load((tmp / "my.yaml").read_text())
    target = yaml.safe_load((tmp / "my.target.yaml").read_text())
    return json.loads(summary.read_text()), cfg, target


@pytest.mark.slow
@pytest.mark.parametrize("fmt, name", [("rosbag1", "my.bag"), ("rosbag2", "my_ros2")])
def test_init_then_replay_is_valid_on_every_frame(tmp_path, fmt, name):
    sim = _sim_config(tmp_path)
    r = _uvs("simulate", "-c", str(sim), "-o", name, "--format", fmt, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    summary, cfg, target = _init_then_replay(tmp_path, name)
    assert summary["frames"] == 31 and summary["valid"] == 31, summary
    assert cfg["topic"] == "/camera/image_raw" and cfg["desired"] == "last"
    assert _holds(cfg["bounds"], TRUE_A)
    # the rig that was rendered: fixtures/targets/two_face_charuco.yaml
    assert [(b["squares"], b["first_marker_id"]) for b in target["boards"]] == [([6, 6], 0), ([6, 6], 18)]
    assert target["dictionary"].startswith("DICT_5X5_")
    for b in target["boards"]:
        assert b["marker_length"] / b["square_length"] == pytest.approx(0.022 / 0.030, abs=0.01)


@pytest.mark.slow
def test_init_recognises_another_rig_layout(tmp_path):
    """A rig init has never seen: 6x6-bit markers, 5x4 and 4x6 boards, ids 0..9 and 10..21."""
    rig_target = tmp_path / "rig.yaml"
    rig_target.write_text(yaml.safe_dump({
        "dictionary": "DICT_6X6_250",
        "boards": [{"name": "L", "squares": [5, 4], "square_length": 0.04, "marker_length": 0.024, "first_marker_id": 0},
                   {"name": "R", "squares": [4, 6], "square_length": 0.035, "marker_length": 0.021, "first_marker_id": 10}],
        "coplanar_points": {"board": "L", "corner_ids": [0, 3, 11, 8]},
        "vanishing_families": [{"board": "L", "axis": "rows"}, {"board": "L", "axis": "cols"},
                               {"board": "R", "axis": "rows"}, {"board": "R", "axis": "cols"}]}))
    rig = {"L": {"center": [0.16, 0, 0], "x_axis": [0.707, 0.707, 0], "y_axis": [0.707, -0.707, 0]},
           "R": {"center": [0, 0, 0.16], "x_axis": [0, 0.707, 0.707], "y_axis": [0, 0.707, -0.707]}}
    sim = _sim_config(tmp_path, rig_target, rig, duration=1)
    r = _uvs("simulate", "-c", str(sim), "-o", "rig.mcap", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = _uvs("init", "rig.mcap", "-o", "my.yaml", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    target = yaml.safe_load((tmp_path / "my.target.yaml").read_text())
    assert target["dictionary"] == "DICT_6X6_50"
    assert [(b["squares"], b["first_marker_id"]) for b in target["boards"]] == [([5, 4], 0), ([4, 6], 10)]
    assert target["boards"][0]["marker_length"] / target["boards"][0]["square_length"] == pytest.approx(0.6, abs=0.01)


def test_without_camera_info_the_bounds_come_from_the_image_size(tmp_path):
    """The shipped approach.mcap has no camera_info (and the simulator's /sim/intrinsics is
    ground truth, not a driver's topic): the bounds are the field-of-view range, said so."""
    r = _uvs("init", str(ROOT / "fixtures" / "logs" / "approach.mcap"), "-o", "a.yaml", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "no camera_info topic" in r.stdout and "640x480" in r.stdout
    assert "/sim/intrinsics: the simulator's true camera, not taken" in r.stdout     # said, not silent
    cfg = yaml.safe_load((tmp_path / "a.yaml").read_text())
    assert cfg["bounds"] == bounds_from_size(640, 480) and _holds(cfg["bounds"], TRUE_A)


def test_without_a_rig_init_writes_a_points_template_and_replay_says_what_is_missing(tmp_path):
    from uvs_cli.sim.render_box import orbit_poses, write_box_log

    A = np.array([[400.0, 2.0, 160.0], [0.0, 390.0, 120.0], [0.0, 0.0, 1.0]])
    write_box_log(tmp_path / "cube.mcap", orbit_poses(4, sweep_deg=10), A, (320, 240))
    r = _uvs("init", "cube.mcap", "-o", "c.yaml", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "points template" in r.stdout and "still missing" in r.stdout and "coplanar_points" in r.stdout
    assert (tmp_path / "c.target.png").is_file()
    # the template's frame is written as `uvs annotate` writes it for the log's first frame
    assert yaml.safe_load((tmp_path / "c.target.yaml").read_text())["frame"] == "first"
    # ... and its first line names the command that wrote it
    assert (tmp_path / "c.target.yaml").read_text().startswith("# uvs init: ")
    r = _uvs("replay", "cube.mcap", "-c", "c.yaml", cwd=tmp_path)
    assert r.returncode == 2 and "c.target.yaml: coplanar_points: not filled in" in r.stderr, r.stderr
    # and init does not replace what it wrote unless told to
    r = _uvs("init", "cube.mcap", "-o", "c.yaml", cwd=tmp_path)
    assert r.returncode == 2 and "--force" in r.stderr


def test_json_lists_every_guess_with_its_reason(tmp_path):
    r = _uvs("init", str(ROOT / "fixtures" / "logs" / "approach.mcap"), "-o", "a.yaml", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["config"] == "a.yaml" and data["missing"] is None
    assert [g["guess"].split(":")[0] for g in data["guesses"]] == ["topic", "bounds", "desired", "target"]
    assert all(g["reason"] for g in data["guesses"])


@pytest.mark.slow
def test_board_axes_along_the_crease_get_diagonal_families(tmp_path):
    """Boards turned so that a grid axis runs along the crease between them: rows and columns
    would put three vanishing directions on one plane (degenerate), so init picks the diagonals,
    and the replay is valid on every frame."""
    rig_target = tmp_path / "rig.yaml"
    doc = yaml.safe_load((ROOT / "fixtures" / "targets" / "two_face_charuco.yaml").read_text())
    doc["vanishing_families"] = [{"board": b, "axis": ax} for b in ("A", "B") for ax in ("diag", "antidiag")]
    rig_target.write_text(yaml.safe_dump(doc))
    rig = {"A": {"center": [0.16, 0, 0], "x_axis": [0, 1, 0], "y_axis": [1, 0, 0]},
           "B": {"center": [0, 0, 0.16], "x_axis": [0, 1, 0], "y_axis": [0, 0, -1]}}
    sim = _sim_config(tmp_path, rig_target, rig, duration=2)
    r = _uvs("simulate", "-c", str(sim), "-o", "crease.mcap", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    summary, cfg, target = _init_then_replay(tmp_path, "crease.mcap")
    axes = {(f["board"], f["axis"]) for f in target["vanishing_families"]}
    assert axes == {("A", "diag"), ("A", "antidiag"), ("B", "diag"), ("B", "antidiag")}
    assert summary["valid"] == summary["frames"] == 21


def test_a_foxglove_camera_calibration_gives_the_bounds(tmp_path):
    """json-family logs (Foxglove's schemas) carry K in foxglove.CameraCalibration."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    src = ROOT / "fixtures" / "logs" / "approach_foxglove.mcap"
    dst = tmp_path / "fox.mcap"
    K = [700.0, 0.0, 318.0, 0.0, 705.0, 242.0, 0.0, 0.0, 1.0]
    with open(src, "rb") as f, open(dst, "wb") as g:
        w = Writer(g)
        w.start("", "")
        ids: dict[int, int] = {}
        cal_schema = w.register_schema("foxglove.CameraCalibration", "jsonschema",
                                       json.dumps({"type": "object"}).encode())
        cal = w.register_channel("/camera/calibration", "json", cal_schema)
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=True):
            if channel.id not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid, channel.metadata)
            w.add_message(ids[channel.id], msg.log_time, msg.data, msg.publish_time)
            if channel.topic == "/camera/image_raw/compressed":
                body = {"timestamp": {"sec": 0, "nsec": 0}, "frame_id": "camera", "width": 640, "height": 480,
                        "distortion_model": "plumb_bob", "D": [0.0] * 5, "K": K, "R": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                        "P": K[:3] + [0.0] + K[3:6] + [0.0] + K[6:] + [0.0]}
                w.add_message(cal, msg.log_time, json.dumps(body).encode(), msg.log_time)
        w.finish()
    r = _uvs("init", str(dst), "-o", "f.yaml", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "from K of /camera/calibration" in r.stdout and "a11 = fx = 700" in r.stdout
    cfg = yaml.safe_load((tmp_path / "f.yaml").read_text())
    assert cfg["bounds"] == bounds_from_k(np.reshape(K, (3, 3)))


def test_a_log_cut_short_is_said_and_its_last_frame_is_not_taken_for_the_goal_silently(tmp_path):
    """A log cut by a crash: init warns as info and replay do, and its desired guess says that
    the last frame recovered need not be the goal."""
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((ROOT / "fixtures" / "logs" / "approach.mcap").read_bytes()[:1_500_000])
    r = _uvs("init", str(cut), "-o", "a.yaml", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr.startswith("uvs: warning: ") and "truncated" in r.stderr, r.stderr
    assert "cut short" in r.stdout and "--desired" in r.stdout
    from uvs_cli.init_config import init_config

    res = init_config(cut, tmp_path / "b.yaml", target=ROOT / "fixtures" / "targets" / "two_face_charuco.yaml")
    assert any("truncated" in w for w in res.warnings)
    whole = init_config(ROOT / "fixtures" / "logs" / "approach.mcap", tmp_path / "c.yaml",
                        target=ROOT / "fixtures" / "targets" / "two_face_charuco.yaml")
    assert whole.warnings == [] and "cut short" not in json.dumps(whole.guesses)


def test_what_reading_met_is_said_before_the_files_written_and_the_next_command(tmp_path):
    """In a terminal (both streams as they are written), a cut log's warning comes before
    "wrote …", so that init's last lines are the files and the command to run next."""
    import os

    cut = tmp_path / "cut.mcap"
    cut.write_bytes((ROOT / "fixtures" / "logs" / "approach.mcap").read_bytes()[:1_500_000])
    r = subprocess.run([sys.executable, "-m", "uvs_cli", "init", str(cut), "-o", "a.yaml"], cwd=tmp_path,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600,
                       env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert r.returncode == 0, r.stdout
    lines = r.stdout.splitlines()
    warned = [i for i, x in enumerate(lines) if x.startswith("uvs: warning: ")]
    wrote = [i for i, x in enumerate(lines) if x.startswith("wrote ")]
    assert warned and wrote and max(warned) < wrote[0], r.stdout
    assert lines[-1].startswith(("next: uvs replay", "then: uvs replay")), r.stdout


def test_a_rig_without_charuco_corners_or_with_one_board_is_told_apart():
    """Markers of the guessed dictionary but no ChArUco corners (a tag board), or one ChArUco
    board: no target, and each says which."""
    import cv2
    import numpy as np

    from uvs_cli.init_config import charuco_target_doc
    from uvs_cli.vision.rig_guess import BoardGuess, RigGuess

    board = cv2.aruco.CharucoBoard((5, 5), 0.04, 0.028, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    image = cv2.copyMakeBorder(board.generateImage((500, 500)), 50, 50, 50, 50, cv2.BORDER_CONSTANT, value=255)
    rig = RigGuess("DICT_4X4_50", (BoardGuess((5, 5), 0, 12, 0.7, 1),), 12, "")
    doc, why = charuco_target_doc(rig, [np.full((600, 600), 128, np.uint8)])
    assert doc is None and "no ChArUco board's chessboard corners" in why, why
    doc, why = charuco_target_doc(rig, [image])
    assert doc is None and why.startswith("one ChArUco board of DICT_4X4_50 seen"), why


def test_a_target_that_names_no_file_is_bad_input_and_nothing_is_written(tmp_path):
    """--target with a typo in its path: exit 2 in one line naming it, no config written (a
    target that exists but does not load yet, a faces target awaiting its sizes, is written into
    the config with what is missing said)."""
    log = ROOT / "fixtures" / "logs" / "approach.mcap"
    r = _uvs("init", str(log), "-o", "a.yaml", "--target", "nonexist.target.yaml", cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "nonexist.target.yaml: --target: no such file" in lines[0], r.stderr
    assert not (tmp_path / "a.yaml").exists()
    (tmp_path / "faces.target.yaml").write_text("kind: faces\n")       # exists, does not load
    r = _uvs("init", str(log), "-o", "a.yaml", "--target", "faces.target.yaml", cwd=tmp_path)
    assert r.returncode == 0 and "still missing" in r.stdout, r.stdout + r.stderr


def test_a_desired_image_file_named_from_the_working_folder_is_written_as_the_config_reads_it(tmp_path):
    """`uvs init LOG --desired d.png -o sub/c.yaml`, run where d.png is: the config (in sub/)
    names d.png so that it loads and replays; a desired image of another size than the log's
    frames is refused at once (exit 2, one line naming the file and both sizes), nothing written."""
    import cv2

    from uvs_cli.logs.reader import open_log

    log = ROOT / "fixtures" / "logs" / "approach.mcap"
    target = ROOT / "fixtures" / "targets" / "two_face_charuco.yaml"
    last = list(open_log(log).iter_frames("/camera/image_raw/compressed", gray=True))[-1].image
    cv2.imwrite(str(tmp_path / "d.png"), last)
    (tmp_path / "sub").mkdir()
    r = _uvs("init", str(log), "--target", str(target), "--desired", "d.png", "-o", "sub/c.yaml", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "still missing" not in r.stdout, r.stdout
    doc = yaml.safe_load((tmp_path / "sub" / "c.yaml").read_text())
    assert (tmp_path / "sub" / doc["desired"]).resolve() == (tmp_path / "d.png").resolve(), doc["desired"]
    r = _uvs("replay", str(log), "-c", "sub/c.yaml", "-o", "sub/c.uvs.mcap", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    small = cv2.resize(last, (last.shape[1] // 2, last.shape[0] // 2))
    cv2.imwrite(str(tmp_path / "small.png"), small)
    r = _uvs("init", str(log), "--target", str(target), "--desired", "small.png", "-o", "sub/s.yaml", cwd=tmp_path)
    assert r.returncode == 2 and not (tmp_path / "sub" / "s.yaml").exists()
    assert r.stderr.strip() == (f"uvs: small.png: --desired: the image is {small.shape[1]}×{small.shape[0]} px, the "
                                f"frames of /camera/image_raw/compressed {last.shape[1]}×{last.shape[0]} px: give the "
                                "desired image as this camera took it, at its size"), r.stderr
