"""The docs say what the tool does: each claim below is read out of the doc and checked against
the tool itself (a command run as a user runs it, a file the tool wrote, a default it applies)."""

from __future__ import annotations

import dataclasses
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"


def _section(text: str, heading: str) -> str:
    start = text.index(heading)
    end = text.find("\n#", start + len(heading))
    return text[start: end if end >= 0 else len(text)]


def _table_rows(body: str) -> list[list[str]]:
    """The cells of every row of the first markdown table in ``body`` (header and rule left out)."""
    rows = [ln for ln in body.splitlines() if ln.startswith("|")]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in rows[2:]]


def _derived_topics_written() -> set[str]:
    """The /uvs/ topics of a replay's OUT: those of the shipped golden outputs."""
    topics: set[str] = set()
    for p in (ROOT / "fixtures/golden").glob("*.mcap"):
        with open(p, "rb") as f:
            topics |= {c.topic for c in make_reader(f).get_summary().channels.values()}
    return {t for t in topics if t.startswith("/uvs/")}


# ------------------------------------------------------------------------------ reference.md

def test_the_points_frame_values_reference_md_allows_are_the_ones_a_target_accepts(tmp_path):
    from uvs_cli.vision.target import load_target

    body = _section((DOCS / "reference.md").read_text(), "### `kind: points`")
    meaning = next(r[1] for r in _table_rows(body) if r[0] == "`frame`")
    words = re.findall(r"`(\w+)`", meaning)
    assert words, meaning
    base = yaml.safe_load((ROOT / "fixtures/targets/box_points.yaml").read_text())
    for value in words + ([0.5] if "seconds" in meaning else []):
        p = tmp_path / f"t_{value}.yaml"
        p.write_text(yaml.safe_dump({**base, "frame": value}))
        assert load_target(p).frame in (value, float(value) if not isinstance(value, str) else value)


def test_the_dots_frame_values_reference_md_allows_are_the_ones_a_dots_target_accepts(tmp_path):
    from uvs_cli.vision.target import load_target

    body = _section((DOCS / "reference.md").read_text(), "### `kind: dots`")
    meaning = re.search(r"`frame` is ([^;.(]*)", body).group(1)
    words = re.findall(r"`(\w+)`", meaning)
    assert words and "seconds" in meaning, meaning
    base = {**yaml.safe_load((ROOT / "fixtures/targets/box_points.yaml").read_text()), "kind": "dots"}
    for value in words + [0.5]:
        p = tmp_path / f"d_{value}.yaml"
        p.write_text(yaml.safe_dump({**base, "frame": value}))
        assert load_target(p).frame == value


def test_reference_md_lists_every_topic_a_replay_writes():
    body = _section((DOCS / "reference.md").read_text(), "## Output")
    documented = {r[0].strip("`") for r in _table_rows(body)}
    assert documented == _derived_topics_written()


def test_outputs_md_lists_every_topic_a_replay_writes():
    text = (DOCS / "outputs.md").read_text()
    sentence = text[text.index("In every format the derived topics are"):]
    sentence = sentence[: sentence.index(".\n") if ".\n" in sentence else len(sentence)]
    documented = set(re.findall(r"`(/uvs/[\w/]+)`", sentence))
    assert documented == _derived_topics_written()


# ------------------------------------------------------------------------------ python-api.md

def test_python_api_md_gives_the_defaults_replay_options_has():
    from uvs_cli import ReplayOptions

    body = _section((DOCS / "python-api.md").read_text(), "## `ReplayOptions`")
    defaults = {f.name: f.default for f in dataclasses.fields(ReplayOptions)}
    checked = 0
    for name, _, default in _table_rows(body):
        literal = re.fullmatch(r'`("[^"]*"|[\d.]+|True|False|None)`(?: \(.*\))?', default)
        if literal:
            assert defaults[name.strip("`")] == eval(literal.group(1)), name  # noqa: S307 - a literal
            checked += 1
    assert checked >= 3  # compression, min_valid, force


# ------------------------------------------------------------------------------ your-own-log.md

def _annotate_commands() -> list[str]:
    text = (DOCS / "your-own-log.md").read_text()
    body = text[text.index("`uvs annotate` makes such a template directly"):]
    block = re.search(r"```bash\n(.*?)```", body, flags=re.S).group(1)
    return [ln.split("#")[0].strip() for ln in block.splitlines() if ln.strip()]


@pytest.mark.slow
def test_the_annotate_examples_of_your_own_log_md_run_one_after_the_other(tmp_path):
    from uvs_cli.sim.render_box import Box, face_grid, orbit_poses, project_points, visible_faces, write_box_log

    A = np.array([[800.0, 4.0, 320.0], [0.0, 780.0, 240.0], [0.0, 0.0, 1.0]])  # the ROI example's size
    poses = orbit_poses(4, sweep_deg=10, rise=0.02, approach=0.05)
    write_box_log(tmp_path / "cube.mcap", poses, A, (640, 480), noise=1.0)
    box = Box()
    names = [n for f in visible_faces(box, *poses[0]) for n in face_grid(f, box.texture(f).cells)][:6]
    xy = project_points(box, names, A, *poses[0])
    (tmp_path / "clicks.csv").write_text("".join(f"{n},{u:.1f},{v:.1f}\n" for n, (u, v) in zip(names, xy)))
    cmds = _annotate_commands()
    assert len(cmds) == 3 and all(c.startswith("uvs annotate my.bag ") for c in cmds), cmds
    outs = []
    for cmd in cmds:
        args = shlex.split(cmd.replace("my.bag", "cube.mcap"))[1:]
        r = subprocess.run([sys.executable, "-m", "uvs_cli", *args], cwd=tmp_path, capture_output=True,
                           text=True, timeout=300, env=dict(os.environ, COLUMNS="200"))
        assert r.returncode == 0, f"{cmd}\n{r.stderr}"
        outs.append(args[args.index("-o") + 1])
    assert len(set(outs)) == 3 and all((tmp_path / o).is_file() for o in outs)


def test_the_bounds_written_from_a_known_calibration_are_what_init_takes_from_its_k(tmp_path):
    """docs/your-own-log.md's example bounds for a known K are camera_info's K ± 20 %, as
    `uvs init` writes them (to the digits shown), and a bounds file accepts them."""
    import yaml

    from uvs_cli.config import load_bounds_file
    from uvs_cli.init_config import MARGIN, bounds_from_k

    text = (DOCS / "your-own-log.md").read_text()
    body = text[text.index("## A folder of images"):text.index("## What `uvs init` guesses")]
    block = re.search(r"```yaml\n(.*?)```", body, re.S).group(1)
    fx, cx, cy, s = (float(v) for v in re.search(
        r"fx = fy = ([\d.]+), cx = ([\d.]+), cy = ([\d.]+), s = ([\d.]+)", block).groups())
    shown = yaml.safe_load(block)["bounds"]
    want = bounds_from_k(np.array([[fx, s, cx], [0.0, fx, cy], [0.0, 0.0, 1.0]]), MARGIN)
    assert MARGIN == 0.2 and set(shown) == set(want)
    for k, v in want.items():       # to the digit shown: 0.1 px, 0.01 px for the skew
        assert np.allclose(shown[k], v, atol=0.051 if k != "a12_max" else 0.0051), (k, shown[k], v)
    (tmp_path / "b.yaml").write_text(yaml.safe_dump({"bounds": shown}))
    load_bounds_file(tmp_path / "b.yaml")


# ------------------------------------------------------------------------------ README.md

def test_the_readme_says_where_an_inputs_own_uvs_topics_go():
    from uvs_cli.logs.writer import copied_topic

    body = _section((ROOT / "README.md").read_text(), "## What OUT holds")
    moved = copied_topic("/uvs/cmd")
    assert moved != "/uvs/cmd"
    assert moved.replace("/cmd", "/*") in body


def test_the_images_to_bag_script_of_your_own_log_makes_a_log_uvs_reads(tmp_path):
    """docs/your-own-log.md's script, as printed, turns a folder of PNGs into a bag that
    `uvs info` reads: one image a file, at the rate given, as sensor_msgs/Image or (with
    `compressed`) as the files' own bytes in sensor_msgs/CompressedImage, the same pixels."""
    import cv2
    body = _section((DOCS / "your-own-log.md").read_text(), "## A folder of images")
    code = re.search(r"```python\n(.*?)```", body, re.S).group(1)
    (tmp_path / "images_to_bag.py").write_text(code)
    frames = tmp_path / "frames"
    frames.mkdir()
    rng = np.random.default_rng(0)
    for k in range(3):
        cv2.imwrite(str(frames / f"f{k:03d}.png"), rng.integers(0, 255, (48, 64), dtype=np.uint8))
    import json
    for extra, want in (([], ("/camera/image_raw", "sensor_msgs/msg/Image")),
                        (["compressed"], ("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage"))):
        bag = f"frames_bag{len(extra)}"
        r = subprocess.run([sys.executable, "images_to_bag.py", "frames/*.png", bag, "30", *extra],
                           cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        r = subprocess.run([sys.executable, "-m", "uvs_cli", "info", bag, "--json"], cwd=tmp_path,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        (topic,) = json.loads(r.stdout)["topics"]
        assert (topic["topic"], topic["type"], topic["count"], topic["width"], topic["height"]) == (*want, 3, 64, 48)
        assert abs(topic["frequency_hz"] - 30) < 1e-3
    from uvs_cli.logs.reader import open_log
    grey = [f.image for f in open_log(tmp_path / "frames_bag0").iter_frames(gray=True)]
    packed = [f.image for f in open_log(tmp_path / "frames_bag1").iter_frames(gray=True)]
    assert all(np.array_equal(a, b) for a, b in zip(grey, packed)) and len(grey) == 3


def test_every_quality_value_uvs_writes_is_in_the_quality_doc():
    """docs/quality.md names every key /uvs/quality can carry (replay.quality's lists)."""
    from uvs_cli.replay.quality import CAMERA_KEYS, QUALITY_KEYS

    text = (DOCS / "quality.md").read_text()
    missing = [k for k in QUALITY_KEYS + CAMERA_KEYS if f"`{k}`" not in text]
    assert not missing, missing
