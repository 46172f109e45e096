"""`uvs annotate LOG --frame first -o target.yaml` (issue #8), through the real command line on
a rendered log of the textured cube: the YAML holds named sub-pixel corners of the chosen frame,
the PNG beside it shows them with their names, and the file becomes a target once filled in."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from uvs_cli.errors import TargetError
from uvs_cli.sim.render_box import (Box, face_grid, orbit_poses, project_points, visible_faces,
                                    write_box_log)
from uvs_cli.vision.target import load_target

SIZE = (320, 240)
A = np.array([[400.0, 2.0, 160.0], [0.0, 390.0, 120.0], [0.0, 0.0, 1.0]])
BOX = Box()
POSES = orbit_poses(6, sweep_deg=20, rise=0.05, approach=0.1)


def _uvs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "uvs_cli", *args], capture_output=True, text=True,
                          timeout=120)


def _true_corners(k: int) -> np.ndarray:
    """Every inner checker corner of the faces seen in frame k, in pixels."""
    names = [n for f in visible_faces(BOX, *POSES[k]) for n in face_grid(f, BOX.texture(f).cells)]
    return project_points(BOX, names, A, *POSES[k])


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("annotate") / "cube.mcap"
    write_box_log(p, POSES, A, SIZE, noise=1.0)
    return p


def _near(points: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.min(np.linalg.norm(points[:, None, :] - truth[None, :, :], axis=2), axis=1)


@pytest.mark.parametrize("frame, index, key", [("first", 0, "first"), ("last", len(POSES) - 1, "last"),
                                               ("0.1", 3, pytest.approx(3 / 30))])
def test_annotate_writes_named_subpixel_corners_and_a_png(log, tmp_path, frame, index, key):
    out = tmp_path / "target.yaml"
    r = _uvs("annotate", str(log), "--frame", frame, "-o", str(out), "--max-corners", "30")
    assert r.returncode == 0, r.stderr
    assert "target.png" in r.stdout
    doc = yaml.safe_load(out.read_text())
    # first / last as asked, else the frame's seconds (a 30 Hz log)
    assert doc["kind"] == "points" and doc["frame"] == key
    names = list(doc["points"])
    assert names[:3] == ["p00", "p01", "p02"] and len(names) == 30
    xy = np.array(list(doc["points"].values()), float)
    # most of the strongest corners are the checker's X-corners, found to a fraction of a pixel
    # in the chosen frame (the camera moves ~3 px a frame, so another frame would not match)
    d = _near(xy, _true_corners(index))
    assert np.sum(d < 0.3) >= 12, np.sort(d)[:15]
    if index:
        assert np.sum(_near(xy, _true_corners(0)) < 0.3) < np.sum(d < 0.3) / 2
    png = cv2.imread(str(tmp_path / "target.png"))
    # the frame scaled up to a legible size, and a legend beside it
    assert png is not None and png.shape[0] >= SIZE[1] * 2 and png.shape[1] > png.shape[0] * SIZE[0] / SIZE[1]
    yellow = (png[:, :, 2] > 200) & (png[:, :, 1] > 200) & (png[:, :, 0] < 80)   # the numbers
    assert yellow.sum() > 30 * 10
    # as written it is a template: loading it says what the user still has to fill in
    with pytest.raises(TargetError, match="coplanar_points"):
        load_target(out)
    # filled in (four of its points as O_1..O_4, families from its own points), it loads
    doc["coplanar_points"] = names[:4]
    doc["vanishing_families"] = [[[names[i], names[i + 1]], [names[i + 2], names[i + 3]]]
                                 for i in (4, 8, 12, 16)]
    filled = tmp_path / "filled.yaml"
    filled.write_text(yaml.safe_dump(doc, sort_keys=False))
    try:
        t = load_target(filled)
    except TargetError as exc:               # only possible complaint: the picked O_i collinear
        assert "collinear" in str(exc)
    else:
        assert t.names == tuple(names)


def test_annotate_bad_frame_and_frame_past_the_end_are_bad_input(log, tmp_path):
    out = tmp_path / "t.yaml"
    r = _uvs("annotate", str(log), "--frame", "soon", "-o", str(out))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--frame" in r.stderr
    r = _uvs("annotate", str(log), "--frame", "60", "-o", str(out))
    assert r.returncode == 2 and "no frame at 60.0 s" in r.stderr
    assert not out.exists()
    r = _uvs("annotate", str(log), "-o", str(log))
    assert r.returncode == 2 and "input log" in r.stderr


def test_annotate_past_undecodable_first_frames_says_which_frame_it_took(log, tmp_path):
    """The log's first two frames damaged (JPEG data that does not decode): annotate takes the
    first frame that decodes, as a replay's `frame: first` does, and says so on stderr; a log of
    which no frame decodes is one line saying so (exit 2)."""
    from uvs_cli.logs.messages import header_dict
    from uvs_cli.logs.reader import open_log
    from uvs_cli.logs.writer import OutputWriter

    def damaged(path: Path, bad: int) -> Path:
        with OutputWriter(path, "ros2", compression="none") as w:
            for k, fr in enumerate(open_log(log).iter_frames("/camera/image_raw", gray=True)):
                jpg = cv2.imencode(".jpg", fr.image)[1].tobytes()
                w.write_message("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage",
                                {"header": header_dict(fr.stamp_ns, "camera"), "format": "jpeg",
                                 "data": jpg[:40] if k < bad else jpg}, fr.stamp_ns)
        return path

    two = damaged(tmp_path / "two_bad.mcap", 2)
    r = _uvs("annotate", str(two), "-o", str(tmp_path / "t.yaml"), "--max-corners", "20")
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip() == (f"uvs: warning: {two}: frames 0–1 of /camera/image_raw/compressed do not decode: "
                                "the points are given in frame 2 (0.067 s), the first that decodes, which the "
                                "target's `frame: first` names for a replay too"), r.stderr
    assert yaml.safe_load((tmp_path / "t.yaml").read_text())["frame"] == "first"
    dead = damaged(tmp_path / "all_bad.mcap", len(POSES))
    r = _uvs("annotate", str(dead), "-o", str(tmp_path / "d.yaml"))
    assert r.returncode == 2 and not (tmp_path / "d.yaml").exists()
    assert r.stderr.strip() == (f"uvs: {dead}: none of the {len(POSES)} image(s) on /camera/image_raw/compressed "
                                "decodes (the first: jpeg data does not decode)"), r.stderr
