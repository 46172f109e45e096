"""`uvs annotate --kind dots|faces` through the command line on rendered logs: the templates
hold the true dot centres / face corners and load with load_target once completed (faces: their
size filled in), and a points template is still the default."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from uvs_cli.errors import TargetError
from uvs_cli.logs.writer import OutputWriter
from uvs_cli.sim.render_box import face_corners_px, render_box, turn_poses
from uvs_cli.sim.render_dots import render_dot_grid, shaded_box
from uvs_cli.vision.target import load_target

A = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def _uvs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "uvs_cli", *args], capture_output=True, text=True, timeout=120)


def _write_log(path: Path, images: list[np.ndarray]) -> None:
    with OutputWriter(path, "ros2", compression="zstd") as w:
        for k, img in enumerate(images):
            stamp = 1_700_000_000_000_000_000 + k * 33_333_333
            sec, nsec = divmod(stamp, 1_000_000_000)
            w.write_message("/camera/image_raw", "sensor_msgs/msg/Image",
                            {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "camera"},
                             "height": img.shape[0], "width": img.shape[1], "encoding": "mono8",
                             "is_bigendian": 0, "step": img.shape[1], "data": img.reshape(-1)}, stamp)


@pytest.fixture(scope="module")
def dots_log(tmp_path_factory):
    img, truth = render_dot_grid(polarity="bright", seed=5, stray_dots=[(30.2, 40.7), (350.5, 260.1)])
    p = tmp_path_factory.mktemp("dots") / "plate.mcap"
    _write_log(p, [img, img])
    return p, truth


@pytest.fixture(scope="module")
def box_log(tmp_path_factory):
    box = shaded_box()
    R, t = turn_poses(5, box=box)[2]
    img = render_box(box, A, R, t, (640, 480), 1.0, np.random.default_rng(0))
    p = tmp_path_factory.mktemp("faces") / "box.mcap"
    _write_log(p, [img, img])
    return p, {f: face_corners_px(box, f, A, R, t) for f in ("top", "front", "right")}, box.side


def _complete_plate(doc: dict, names: list[str]) -> None:
    """What the user fills in for the 3 x 4 plate (names in reading order): O_1..O_4 its corners,
    and four families of its rows, columns and diagonals."""
    doc["coplanar_points"] = [names[0], names[3], names[11], names[8]]
    doc["vanishing_families"] = [[[names[0], names[3]], [names[4], names[7]]],
                                 [[names[0], names[8]], [names[1], names[9]]],
                                 [[names[0], names[9]], [names[1], names[10]]],
                                 [[names[3], names[10]], [names[2], names[9]]]]


def test_annotate_dots_writes_the_true_centres_and_loads_once_families_are_given(dots_log, tmp_path):
    log, truth = dots_log
    out = tmp_path / "dots.yaml"
    r = _uvs("annotate", str(log), "--kind", "dots", "--max-corners", "12", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert "12 dots" in r.stdout and out.with_suffix(".png").exists()
    doc = yaml.safe_load(out.read_text())
    assert doc["kind"] == "dots" and doc["polarity"] == "bright" and doc["frame"] == "first"
    xy = np.array(list(doc["points"].values()), float)
    assert np.all(np.linalg.norm(xy[:, None] - truth[None], axis=2).min(axis=1) < 0.05)
    with pytest.raises(TargetError, match="coplanar_points"):
        load_target(out)
    names = list(doc["points"])        # reading order: 3 rows of 4
    _complete_plate(doc, names)
    out.write_text(yaml.safe_dump(doc))
    t = load_target(out)
    assert t.kind == "dots" and t.polarity == "bright" and len(t.names) == 12


def test_annotate_dots_keeps_to_the_roi(dots_log, tmp_path):
    log, truth = dots_log
    out = tmp_path / "roi.yaml"
    r = _uvs("annotate", str(log), "--kind", "dots", "--roi", "140,100,60,70", "-o", str(out))
    assert r.returncode == 0, r.stderr
    xy = np.array(list(yaml.safe_load(out.read_text())["points"].values()), float)
    assert len(xy) == 6 and np.all((xy[:, 0] >= 140) & (xy[:, 0] < 200) & (xy[:, 1] >= 100) & (xy[:, 1] < 170))


def test_annotate_dots_in_the_last_frame_says_so_and_loads(dots_log, tmp_path):
    """Dots proposed in a later frame: the template's ``frame`` names it, so the target loads
    and is followed from there (forwards and backwards)."""
    log, truth = dots_log
    out = tmp_path / "x.yaml"
    r = _uvs("annotate", str(log), "--kind", "dots", "--max-corners", "12", "--frame", "last", "-o", str(out))
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load(out.read_text())
    assert doc["frame"] == "last"
    xy = np.array(list(doc["points"].values()), float)
    assert np.all(np.linalg.norm(xy[:, None] - truth[None], axis=2).min(axis=1) < 0.05)
    names = list(doc["points"])
    _complete_plate(doc, names)
    out.write_text(yaml.safe_dump(doc))
    t = load_target(out)
    assert t.kind == "dots" and len(t.names) == 12


def test_annotate_faces_writes_the_true_corners_and_loads_once_the_size_is_filled_in(box_log, tmp_path):
    log, truths, side = box_log
    out = tmp_path / "faces.yaml"
    r = _uvs("annotate", str(log), "--kind", "faces", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert "size" in r.stdout and "fill in" in r.stdout
    text = out.read_text()
    assert "fill in" in text
    with pytest.raises(TargetError, match="size"):
        load_target(out)
    doc = yaml.safe_load(text)
    assert doc["kind"] == "faces" and len(doc["faces"]) >= 2
    for face in doc["faces"]:
        q = np.array(face["corners"], float)
        err = min(np.abs(np.roll(T[::s], k, axis=0) - q).max()
                  for T in truths.values() for k in range(4) for s in (1, -1))
        assert err < 2.0
    out.write_text(text.replace("size: [W, H]", f"size: [{side}, {side}]"))
    t = load_target(out)
    assert t.kind == "faces" and len(t.faces) == len(doc["faces"])


def test_no_face_found_says_what_to_do_instead(box_log, tmp_path):
    out = tmp_path / "none.yaml"
    r = _uvs("annotate", str(box_log[0]), "--kind", "faces", "--roi", "0,0,40,40", "-o", str(out))
    assert r.returncode == 2 and "Traceback" not in r.stderr and not out.exists()
    line, = r.stderr.splitlines()
    assert "no face" in line and "inside --roi 0,0,40,40" in line
    assert "write the faces by hand" in line and "docs/targets.md" in line


def test_annotate_default_is_still_a_points_template(box_log, tmp_path):
    out = tmp_path / "p.yaml"
    r = _uvs("annotate", str(box_log[0]), "--max-corners", "10", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert yaml.safe_load(out.read_text())["kind"] == "points"


def test_clicked_dots_move_to_their_centroids_and_a_click_on_no_dot_says_so(dots_log, tmp_path):
    log, truth = dots_log
    clicks = tmp_path / "clicks.csv"
    rows = [f"d{k},{u + 3.2:.2f},{v - 2.7:.2f}" for k, (u, v) in enumerate(truth[:5])] + ["none,300.0,20.0"]
    clicks.write_text("name,u,v\n" + "\n".join(rows) + "\n")
    out = tmp_path / "clicked.yaml"
    r = _uvs("annotate", str(log), "--kind", "dots", "--polarity", "bright", "--points", str(clicks), "-o", str(out))
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load(out.read_text())
    xy = np.array([doc["points"][f"d{k}"] for k in range(5)], float)
    assert np.all(np.linalg.norm(xy - truth[:5], axis=1) < 0.05)
    assert doc["points"]["none"] == [300.0, 20.0] and "no bright dot here" in out.read_text()


@pytest.mark.parametrize("args, words", [(["--kind", "blobs"], "--kind"), (["--kind", "dots", "--polarity", "grey"], "--polarity"),
                                         (["--kind", "faces", "--points", "x.csv"], "--points")])
def test_bad_kind_options_are_bad_input(dots_log, tmp_path, args, words):
    r = _uvs("annotate", str(dots_log[0]), *args, "-o", str(tmp_path / "x.yaml"))
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr


def _clicks(tmp_path: Path, rows: list[str]) -> Path:
    clicks = tmp_path / "clicks.csv"
    clicks.write_text("name,u,v\n" + "\n".join(rows) + "\n")
    return clicks


def test_clicks_without_a_polarity_are_refined_with_the_one_that_finds_them(dots_log, tmp_path):
    """Clicks on the rendered bright dots, no --polarity: the bright dots are found (dark would
    find none of them), at their true centres, and no hint is printed."""
    log, truth = dots_log
    clicks = _clicks(tmp_path, [f"d{k},{u + 3.2:.2f},{v - 2.7:.2f}" for k, (u, v) in enumerate(truth[:6])])
    out = tmp_path / "auto.yaml"
    r = _uvs("annotate", str(log), "--kind", "dots", "--points", str(clicks), "-o", str(out))
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load(out.read_text())
    assert doc["polarity"] == "bright"
    xy = np.array([doc["points"][f"d{k}"] for k in range(6)], float)
    assert np.all(np.linalg.norm(xy - truth[:6], axis=1) < 0.05)
    assert "no bright dot here" not in out.read_text() and "hint" not in r.stderr


def test_most_clicks_on_no_dot_give_a_hint_naming_polarity(dots_log, tmp_path):
    """Clicks on the bright dots with --polarity dark, and clicks on no dot at all: the template
    is written (exit 0), the failures marked in it, and one line on stderr names --polarity."""
    log, truth = dots_log
    on_dots = _clicks(tmp_path, [f"d{k},{u:.2f},{v:.2f}" for k, (u, v) in enumerate(truth[:4])])
    out = tmp_path / "dark.yaml"
    r = _uvs("annotate", str(log), "--kind", "dots", "--polarity", "dark", "--points", str(on_dots), "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert out.read_text().count("no dark dot here") == 4
    [hint] = [ln for ln in r.stderr.splitlines() if "hint" in ln]
    assert "4 of 4 clicks" in hint and "--polarity bright" in hint
    nowhere = _clicks(tmp_path, ["a,300.0,20.0", "b,10.0,280.0", "c,370.0,150.0"])
    out = tmp_path / "none.yaml"
    r = _uvs("annotate", str(log), "--kind", "dots", "--points", str(nowhere), "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert yaml.safe_load(out.read_text())["polarity"] == "dark"  # a tie (none found either way)
    [hint] = [ln for ln in r.stderr.splitlines() if "hint" in ln]
    assert "3 of 3 clicks" in hint and "--polarity" in hint


def test_too_few_dots_for_a_target_are_refused_at_once(dots_log, tmp_path):
    """A region holding one stray dot: a template of it could not load (a dots target needs
    four points), so annotate says so and writes nothing, rather than the replay later."""
    out = tmp_path / "few.yaml"
    r = _uvs("annotate", str(dots_log[0]), "--kind", "dots", "--roi", "15,25,35,35", "-o", str(out))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "only 1 bright dot" in r.stderr and "4 or more" in r.stderr, r.stderr
    assert not out.exists()


@pytest.mark.parametrize("rows, words", [(["a,500,10"], "point a is outside the"),
                                         (["a,150,-30"], "point a is outside the"),
                                         (["a,10"], "row 1: u and v must be numbers")])
def test_clicked_dots_outside_the_image_or_a_short_row_are_named(dots_log, tmp_path, rows, words):
    """As for a points template: a click outside the frame, or a row missing a coordinate, is
    one line naming it (not 'too many points to draw', not a click kept outside the image)."""
    clicks = tmp_path / "clicks.csv"
    clicks.write_text("\n".join(rows) + "\n")
    r = _uvs("annotate", str(dots_log[0]), "--kind", "dots", "--points", str(clicks), "-o", str(tmp_path / "x.yaml"))
    assert r.returncode == 2 and words in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_a_frame_past_the_end_names_where_the_log_ends(dots_log, tmp_path):
    r = _uvs("annotate", str(dots_log[0]), "--kind", "dots", "--frame", "99", "-o", str(tmp_path / "x.yaml"))
    assert r.returncode == 2 and "no frame at 99.0 s" in r.stderr and "images end at" in r.stderr, r.stderr


def test_annotate_says_when_its_dots_move_as_one_plane(tmp_path):
    """A flat plate sliding through the log (its dots move by one homography): annotate --kind
    dots warns, on stderr and atop the template, as init does; a plate that does not move
    (dots_log) tells nothing, so no warning."""
    frames = [render_dot_grid(origin=(60.3 + 6 * k, 50.6 + 4 * k), polarity="bright", seed=k)[0] for k in range(12)]
    log = tmp_path / "slide.mcap"
    _write_log(log, frames)
    out = tmp_path / "t.yaml"
    r = _uvs("annotate", str(log), "--kind", "dots", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert "uvs: warning: " in r.stderr and "look like one plane" in r.stderr, r.stderr
    assert "# Note: " in out.read_text() and yaml.safe_load(out.read_text())["kind"] == "dots"
