"""A kind: faces target (SPEC §4) through `uvs replay` on a rendered textured box, against the
renderer's ground truth: every frame valid, R̄ = A R A⁻¹ within a small angle of the true
rotation, for the pinhole estimator (per frame), for the default causal calibration, which
learns Â from the faces (they have a metric size) and measures the frames with it, and for one
Â over the whole log."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from uvs_cli.config import load_config
from uvs_cli.errors import UvsError
from uvs_cli.logs.readback import read_derived
from uvs_cli.replay.run import ReplayOptions, replay
from uvs_cli.sim.render_box import Box, faces_target_dict, noise_textures, turn_poses, write_box_log
from uvs_cli.vision.target import load_target
from uvs_cli.vision.target_kind import kind_of
from uvs_testing import make_golden, rotation_error_deg, run_spec_check

A = np.array([[800.0, 2.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
N = 30
BOX = Box(textures=noise_textures())
# measured over the 30 frames, max (median): pinhole per frame 0.023° (0.011°), paper 0.12°
# (0.049°), causal 0.023° (0.009°), whole-log 0.023°; the margins are about 4x that
ROT_TOL_DEG = {("per-frame", "best"): 0.1, ("per-frame", "paper"): 0.5, ("causal", "best"): 0.1,
               ("whole-log", "best"): 0.1}


def _poses():
    # 20° of turn (front and top faces tracked throughout, the right one too oblique to take)
    return turn_poses(N, 20.0, 40.0, box=BOX)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("faces_replay")
    poses = _poses()
    log = d / "box.mcap"
    write_box_log(log, poses, A, SIZE, noise=1.0, seed=0, box=BOX, supersample=2)
    target = d / "box_faces.yaml"
    doc = faces_target_dict(BOX, A, *poses[0], faces=("top", "front"))
    # top's cols and front's rows are one 3-D direction: a direction of each face that the
    # other lacks and one diagonal of each (SPEC §4)
    doc["vanishing_families"] = [{"face": "top", "axis": "rows"}, {"face": "top", "axis": "diag"},
                                 {"face": "front", "axis": "cols"}, {"face": "front", "axis": "diag"}]
    target.write_text(yaml.safe_dump(doc, sort_keys=False))
    return d, log, target, poses


def _config(d: Path, target: Path, **extra) -> Path:
    return make_golden().write_config(d / f"config_{len(list(d.glob('config_*')))}.yaml", target,
                                      bounds={"a11": [700, 900], "a22": [700, 900], "a12_max": 10, "a13_max": 400, "a23_max": 300}, **extra)


def rot_error_deg(rbar: np.ndarray, R_true: np.ndarray) -> float:
    return rotation_error_deg(rbar, R_true, A)


def _errors(out: Path, poses) -> list[float]:
    states = read_derived(out)["/uvs/state"]
    R_des = poses[-1][0]
    return [rot_error_deg(np.array(st["rbar"]).reshape(3, 3), poses[k][0] @ R_des.T)
            for k, st in enumerate(states)]


def test_faces_target_loads_with_the_traits_of_its_kind(scene):
    _, _, target, _ = scene
    kind = kind_of(load_target(target))
    assert kind.name == "faces" and kind.metric_plane and not kind.detected and not kind.named_points


@pytest.mark.parametrize("calibration, estimator", list(ROT_TOL_DEG))
def test_replay_of_a_faces_target_matches_the_true_rotation(scene, calibration, estimator):
    d, log, target, poses = scene
    cfg = load_config(_config(d, target, calibration=calibration, estimator=estimator))
    out = d / f"out_{calibration}_{estimator}.mcap"
    s = replay(ReplayOptions(log=log, config=cfg, out=out, jobs=1, force=True))
    assert s.frames == N and s.valid == N, s.invalid_by_status
    err = _errors(s.out, poses)
    assert max(err) < ROT_TOL_DEG[calibration, estimator], np.round(err, 3)
    # the true rotation is not small: a measurement stuck at R̄ = I would fail the test above
    R_des = poses[-1][0]
    first = np.degrees(np.arccos(np.clip((np.trace(poses[0][0] @ R_des.T) - 1) / 2, -1, 1)))
    assert first > 10.0
    quality = read_derived(s.out)["/uvs/quality"]
    used = [q for q in quality if any(v.get("key") == "camera_used" and float(v["value"]) == 1.0
                                       for v in q.get("values", []))]
    if calibration != "per-frame":
        assert used, "the camera learned from the faces was never used"
        values = {v["key"]: float(v["value"]) for v in used[-1]["values"] if v["key"] in ("camera_fx", "camera_fy")}
        # the learned Â against the true A (measured fx 798.6, fy 788.5 for 800, 790)
        assert abs(values["camera_fx"] / A[0, 0] - 1) < 0.01 and abs(values["camera_fy"] / A[1, 1] - 1) < 0.01
    else:
        assert not used
    if (calibration, estimator) == ("causal", "best"):
        chk = run_spec_check(s.out, log)       # SPEC §7: the output's shape, as for any target
        assert chk.returncode == 0, chk.stdout + chk.stderr


@pytest.mark.slow  # two faces replays (5 s); CI runs it
def test_faces_given_at_a_later_frame_and_two_workers_give_the_same_output(scene):
    d, log, _, poses = scene
    k = 15
    doc = faces_target_dict(BOX, A, *poses[k], faces=("top", "front"), frame=k / 30)
    doc["vanishing_families"] = [{"face": "top", "axis": "rows"}, {"face": "top", "axis": "diag"},
                                 {"face": "front", "axis": "cols"}, {"face": "front", "axis": "diag"}]
    later = d / "later.yaml"
    later.write_text(yaml.safe_dump(doc, sort_keys=False))
    cfg = load_config(_config(d, later, desired="first"))
    outs = [replay(ReplayOptions(log=log, config=cfg, out=d / f"later_j{j}.mcap", jobs=j, force=True))
            for j in (1, 2)]
    assert all(s.frames == N and s.valid == N for s in outs), [s.invalid_by_status for s in outs]
    a, b = (read_derived(s.out)["/uvs/state"] for s in outs)
    assert a == b                                      # -j 1 and -j 2: the same numbers
    R_des = poses[0][0]
    err = [rot_error_deg(np.array(st["rbar"]).reshape(3, 3), poses[i][0] @ R_des.T) for i, st in enumerate(a)]
    assert max(err) < ROT_TOL_DEG["causal", "best"], np.round(err, 3)     # measured 0.029°


# a faces log rendered and replayed: CI's slow set
@pytest.mark.slow
def test_desired_last_with_a_face_lost_is_known_again_as_the_desired_image(tmp_path):
    """A 60° turn in which the front face leaves the view: with desired last, the replay still
    knows its last frame for the desired image (desired_frame; e = 0 there by construction)."""
    poses = turn_poses(31, 15.0, 75.0, box=BOX)
    log = tmp_path / "turn.mcap"
    write_box_log(log, poses, A, SIZE, noise=1.0, seed=0, box=BOX, supersample=2)
    target = tmp_path / "turn_faces.yaml"
    doc = faces_target_dict(BOX, A, *poses[0])
    doc["vanishing_families"] = [{"face": f, "axis": a} for f in ("top", "front", "right") for a in ("diag", "antidiag")]
    target.write_text(yaml.safe_dump(doc, sort_keys=False))
    s = replay(ReplayOptions(log=log, config=load_config(_config(tmp_path, target, desired="last")),
                             out=tmp_path / "turn.uvs.mcap", jobs=1, force=True))
    assert s.desired_frame == len(poses) - 1, s
    # the faces' rows and columns: with the front face gone, top and right share a direction,
    # and the refusal of the desired image says from when the front face has been lost
    doc["vanishing_families"] = [{"face": f, "axis": a} for f in ("top", "front", "right") for a in ("rows", "cols")]
    target.write_text(yaml.safe_dump(doc, sort_keys=False))
    with pytest.raises(UvsError) as ex:
        replay(ReplayOptions(log=log, config=load_config(_config(tmp_path, target, desired="last")),
                             out=tmp_path / "turn2.uvs.mcap", jobs=1, force=True))
    assert re.search(r"face front: lost \(oblique\);.*\(face front lost from \d\.\d{3} s on: take the desired "
                     r"image where the faces are in view \(desired: <seconds>\), or give the faces in a frame "
                     r"nearer it \(frame:\)\)$", str(ex.value)), ex.value
    # given in the last frame, desired first: the front face is lost on the way back, and the
    # refusal says from when, back in time
    doc = faces_target_dict(BOX, A, *poses[-1], faces=("top", "right", "front"), frame="last")
    target.write_text(yaml.safe_dump(doc, sort_keys=False))
    with pytest.raises(UvsError) as ex:
        replay(ReplayOptions(log=log, config=load_config(_config(tmp_path, target, desired="first")),
                             out=tmp_path / "turn3.uvs.mcap", jobs=1, force=True))
    assert re.search(r"\(face right lost from \d\.\d{3} s back to the desired frame: take", str(ex.value)), ex.value


def test_a_frame_of_another_size_is_a_bad_image_not_a_lost_face(scene, tmp_path):
    """One frame of a faces log at another resolution (another camera's): the desired pre-pass
    leaves it out as the replay does (bad_image there), instead of tracking the faces into it;
    every other frame measures, as in the log without it. desired: last, the faces given in the
    first frame."""
    import cv2

    from uvs_cli.logs.reader import open_log
    from uvs_cli.logs.writer import OutputWriter

    d, log, target, poses = scene
    odd = 7
    path = tmp_path / "odd.mcap"
    with OutputWriter(path, "ros2", compression="zstd") as w:
        for k, fr in enumerate(open_log(log).iter_frames("/camera/image_raw", gray=True)):
            img = cv2.resize(fr.image, (SIZE[0] // 2, SIZE[1] // 2)) if k == odd else fr.image
            sec, nsec = divmod(fr.stamp_ns, 1_000_000_000)
            w.write_message("/camera/image_raw", "sensor_msgs/msg/Image",
                            {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "camera"},
                             "height": img.shape[0], "width": img.shape[1], "encoding": "mono8",
                             "is_bigendian": 0, "step": img.shape[1], "data": img.reshape(-1)}, fr.stamp_ns)
    cfg = load_config(_config(tmp_path, target, desired="last"))
    s = replay(ReplayOptions(log=path, config=cfg, out=tmp_path / "out.mcap", jobs=1))
    assert s.frames == N and s.valid == N - 1, s.invalid_by_status
    states = read_derived(s.out)["/uvs/state"]
    assert states[odd]["status"] == "bad_image" and all(st["valid"] for k, st in enumerate(states) if k != odd)
    err = [e for k, e in enumerate(_errors(s.out, poses)) if k != odd]
    assert max(err) < ROT_TOL_DEG["causal", "best"], np.round(err, 3)
    # the desired frame itself at the other size: refused before any work, naming both sizes
    cfg = load_config(_config(tmp_path, target, desired=odd / 30))
    with pytest.raises(UvsError, match=r"the desired frame \(0\.233 s\) is 320×240 px and the frame the faces "
                                       r"are given in 640×480 px"):
        replay(ReplayOptions(log=path, config=cfg, out=tmp_path / "out2.mcap", jobs=1))
    assert not (tmp_path / "out2.mcap").exists()
