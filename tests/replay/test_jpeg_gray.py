"""A colour JPEG log: every grey use of its frames decodes them to grey directly (the JPEG's
luma), so the desired image is recognised among the frames and a JPEG file saved from the log
is that very frame."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from uvs_cli.config import load_config
from uvs_cli.logs.messages import header_dict
from uvs_cli.logs.readback import read_derived
from uvs_cli.logs.reader import open_log
from uvs_cli.logs.writer import OutputWriter
from uvs_cli.replay.run import ReplayOptions, replay
from uvs_testing import make_golden

ROOT = Path(__file__).resolve().parents[2]
MG = make_golden()
TOPIC = "/camera/image_raw/compressed"
N = 24


def _tinted(gray: np.ndarray) -> np.ndarray:
    """BGR with a colour cast: its luma and its cvtColor grey differ by rounding."""
    g = gray.astype(np.float64)
    return np.clip(np.rint(np.dstack([g * 0.8, g, np.minimum(255, g * 1.1 + 8)])), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def colour_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("jpeg_gray")
    src = open_log(ROOT / "fixtures/logs/approach.mcap")
    frames = [f for f in src.iter_frames(TOPIC)][:N]
    log, jpegs = d / "colour.mcap", []
    with OutputWriter(log, "ros2", compression="none") as w:
        for f in frames:
            gray = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY) if f.image.ndim == 3 else f.image
            ok, jpg = cv2.imencode(".jpg", _tinted(gray), [cv2.IMWRITE_JPEG_QUALITY, 90])
            jpegs.append(jpg.tobytes())
            w.write_message(TOPIC, "sensor_msgs/msg/CompressedImage",
                            {"header": header_dict(f.stamp_ns, "camera"), "format": "jpeg", "data": jpegs[-1]},
                            f.stamp_ns)
    return d, log, jpegs


def test_the_frames_are_their_luma_and_differ_from_the_colour_grey(colour_log):
    _, log, jpegs = colour_log
    gray = [f.image for f in open_log(log).iter_frames(TOPIC, gray=True)]
    colour = [f.image for f in open_log(log).iter_frames(TOPIC)]
    for g, c, jpg in zip(gray, colour, jpegs):
        assert g.ndim == 2 and c.ndim == 3
        np.testing.assert_array_equal(g, cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_GRAYSCALE))
        diff = np.abs(g.astype(int) - cv2.cvtColor(c, cv2.COLOR_BGR2GRAY))
        # chroma is subsampled: the colour decode's grey departs from the luma at colour edges
        assert diff.max() <= 8 and diff.mean() < 0.5, (diff.max(), diff.mean())
    assert any(np.any(g != cv2.cvtColor(c, cv2.COLOR_BGR2GRAY)) for g, c in zip(gray, colour))


def test_the_desired_frame_is_found_and_a_jpeg_saved_from_the_log_is_it(colour_log, tmp_path):
    d, log, jpegs = colour_log
    target = ROOT / "fixtures/targets/two_face_charuco.yaml"
    saved = tmp_path / "desired.jpg"
    saved.write_bytes(jpegs[-1])
    runs = {}
    for name, desired in (("last", "last"), ("file", str(saved))):
        cfg = load_config(MG.write_config(tmp_path / f"{name}.yaml", target, topic=TOPIC, desired=desired))
        out = tmp_path / f"{name}.mcap"
        replay(ReplayOptions(log=log, config=cfg, out=out, jobs=2))
        runs[name] = read_derived(out)
    last = runs["last"]["/uvs/state"][-1]
    # detected afresh as the desired image: at the goal to rounding (tracked into, its corners
    # would be a thousandth of a pixel or more off the desired ones)
    assert last["valid"] and np.max(np.abs(last["e"])) < 1e-12 and np.max(np.abs(last["qv"])) < 1e-12
    assert sum(s["valid"] for s in runs["last"]["/uvs/state"]) >= N - 2
    for topic in ("/uvs/cmd", "/uvs/state"):
        assert runs["file"][topic] == runs["last"][topic], topic


def test_a_desired_image_file_of_another_size_is_refused_before_any_work(colour_log, tmp_path):
    """A desired image at three quarters of the log's resolution (a resized file): the replay
    refuses it at once, naming the file and both sizes, and writes nothing (every frame would be
    a bad_image); a ServoStep loop, which has no log to compare with, refuses each frame in
    words, and nothing reaches the camera estimate or the fits (which would fail on it)."""
    from uvs_cli import ServoStep
    from uvs_cli.errors import UvsError

    _, log, jpegs = colour_log
    last = cv2.imdecode(np.frombuffer(jpegs[-1], np.uint8), cv2.IMREAD_GRAYSCALE)
    small = cv2.resize(last, (last.shape[1] * 3 // 4, last.shape[0] * 3 // 4), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(tmp_path / "small.png"), small)
    cfg = load_config(MG.write_config(tmp_path / "small.yaml", ROOT / "fixtures/targets/two_face_charuco.yaml",
                                      topic=TOPIC, desired=str(tmp_path / "small.png")))
    out = tmp_path / "small.mcap"
    with pytest.raises(UvsError) as err:
        replay(ReplayOptions(log=log, config=cfg, out=out, jobs=2))
    text = str(err.value)
    assert text.startswith(str(tmp_path / "small.png")), text
    assert f"{small.shape[1]}×{small.shape[0]} px" in text and f"{last.shape[1]}×{last.shape[0]} px" in text, text
    assert not out.exists()
    want = f"{last.shape[1]}×{last.shape[0]} px and the desired image {small.shape[1]}×{small.shape[0]}"
    step = ServoStep(cfg, small)
    for fr in list(open_log(log).iter_frames(TOPIC, gray=True))[:12]:
        r = step.frame(fr.image, fr.stamp_ns)
        assert not r.valid and r.status == "bad_image" and want in r.reason


def test_frames_of_a_log_that_changes_size_are_refused_in_words(colour_log, tmp_path):
    """A log whose first half was recorded at another resolution than its last frame (the
    desired image): those frames are bad_image frames that say both sizes; the rest measure."""
    d, log, jpegs = colour_log
    mixed = tmp_path / "mixed.mcap"
    frames = list(open_log(log).iter_frames(TOPIC, decode=False))
    half = N // 2
    with OutputWriter(mixed, "ros2", compression="none") as w:
        for k, (f, jpg) in enumerate(zip(frames, jpegs)):
            if k < half:
                img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
                img = cv2.resize(img, (img.shape[1] * 3 // 4, img.shape[0] * 3 // 4), interpolation=cv2.INTER_AREA)
                jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
            w.write_message(TOPIC, "sensor_msgs/msg/CompressedImage",
                            {"header": header_dict(f.stamp_ns, "camera"), "format": "jpeg", "data": jpg},
                            f.stamp_ns)
    cfg = load_config(MG.write_config(tmp_path / "mixed.yaml", ROOT / "fixtures/targets/two_face_charuco.yaml",
                                      topic=TOPIC, desired="last"))
    summary = replay(ReplayOptions(log=mixed, config=cfg, out=tmp_path / "mixed.uvs.mcap", jobs=2))
    states = read_derived(summary.out)["/uvs/state"]
    assert len(states) == N
    assert not any(s["valid"] for s in states[:half])
    assert sum(s["valid"] for s in states[half:]) >= N - half - 2
    quality = read_derived(summary.out)["/uvs/quality"]
    small = "the image is 480×360 px and the desired image 640×480"
    assert all(small in q["message"] for q in quality[:half]), quality[0]["message"]


def test_a_desired_image_file_the_log_matches_after_an_odd_first_frame_is_taken(colour_log, tmp_path):
    """A log whose first frame alone was recorded at another resolution, and a desired image
    file at the size of all the others: the replay runs (the size check looks past the odd
    frame), refuses that frame in words as bad_image naming both sizes, and measures the rest."""
    _, log, jpegs = colour_log
    frames = list(open_log(log).iter_frames(TOPIC, decode=False))
    odd = tmp_path / "odd_first.mcap"
    with OutputWriter(odd, "ros2", compression="none") as w:
        for k, (f, jpg) in enumerate(zip(frames, jpegs)):
            if k == 0:
                img = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
                img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)
                jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
            w.write_message(TOPIC, "sensor_msgs/msg/CompressedImage",
                            {"header": header_dict(f.stamp_ns, "camera"), "format": "jpeg", "data": jpg},
                            f.stamp_ns)
    saved = tmp_path / "desired.jpg"
    saved.write_bytes(jpegs[-1])
    cfg = load_config(MG.write_config(tmp_path / "odd.yaml", ROOT / "fixtures/targets/two_face_charuco.yaml",
                                      topic=TOPIC, desired=str(saved)))
    summary = replay(ReplayOptions(log=odd, config=cfg, out=tmp_path / "odd.uvs.mcap", jobs=2))
    got = read_derived(summary.out)
    states, quality = got["/uvs/state"], got["/uvs/quality"]
    assert len(states) == N
    assert not states[0]["valid"] and quality[0]["level"] != 0
    assert "the image is 320×240 px and the desired image 640×480" in quality[0]["message"], quality[0]["message"]
    assert sum(s["valid"] for s in states[1:]) >= N - 3


def test_a_frame_whose_jpeg_data_is_damaged_is_refused_in_words(colour_log, tmp_path, capfd):
    """One frame's JPEG data cut short and closed with its end marker (a transfer that lost
    the rest): OpenCV decodes it anyway, grey from there on, and libjpeg says so on stderr only. The
    replay refuses that frame as bad_image with libjpeg's words, nothing reaches stderr without
    uvs's name, and the other frames measure as before."""
    _, log, jpegs = colour_log
    frames = list(open_log(log).iter_frames(TOPIC, decode=False))
    bad_k = 5
    damaged = tmp_path / "damaged.mcap"
    with OutputWriter(damaged, "ros2", compression="none") as w:
        for k, (f, jpg) in enumerate(zip(frames, jpegs)):
            if k == bad_k:
                jpg = jpg[:len(jpg) * 6 // 10] + b"\xff\xd9"
            w.write_message(TOPIC, "sensor_msgs/msg/CompressedImage",
                            {"header": header_dict(f.stamp_ns, "camera"), "format": "jpeg", "data": jpg},
                            f.stamp_ns)
    cfg = load_config(MG.write_config(tmp_path / "damaged.yaml", ROOT / "fixtures/targets/two_face_charuco.yaml",
                                      topic=TOPIC, desired="last"))
    capfd.readouterr()
    summary = replay(ReplayOptions(log=damaged, config=cfg, out=tmp_path / "damaged.uvs.mcap", jobs=2))
    err = capfd.readouterr().err
    assert "Corrupt JPEG" not in err, err
    got = read_derived(summary.out)
    states, quality = got["/uvs/state"], got["/uvs/quality"]
    assert len(states) == N and states[bad_k]["status"] == "bad_image"
    assert "JPEG data is damaged (libjpeg: Corrupt JPEG data" in quality[bad_k]["message"], quality[bad_k]["message"]
    assert sum(s["valid"] for k, s in enumerate(states) if k != bad_k) >= N - 3
