"""The committed fixtures/logs/approach.mcap and faults.mcap are what tools/make_fixtures.py
makes today, on any CPU.

Remakes each into tmp_path and checks: the same messages at the same times; every image's
decoded pixels within one grey level of the committed one (rendering on another SIMD path may
round a pixel the other way; JPEG's integer DCT in libjpeg-turbo is bit-exact across its SIMD
paths, so where the decoded pixels are identical the JPEG bytes must be too); the ground truth
to 1e-9; and the simulator's own derived channels equal, within uvs diff's default tolerances,
a `uvs replay` of the remade recording. So the fixture cannot drift from the code that made it,
and what the simulator did is what a replay of its recording does.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from uvs_cli.config import load_config
from uvs_cli.diff import diff_outputs
from uvs_cli.logs.readback import read_derived
from uvs_cli.replay.run import ReplayOptions, replay

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT / "fixtures" / "logs"
CONFIGS = ROOT / "fixtures" / "configs"
# name -> (maker in tools/make_fixtures.py, config, camera frames)
CASES = {"approach": ("make_approach", "approach.yaml", 101), "faults": ("make_faults", "faults.yaml", 93)}


def _make_fixtures():
    spec = importlib.util.spec_from_file_location("make_fixtures", ROOT / "tools" / "make_fixtures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _messages(path: Path) -> list[tuple[str, str, int, bytes]]:
    with open(path, "rb") as f:
        return [(ch.topic, sch.name if sch else "", m.log_time, bytes(m.data))
                for sch, ch, m in make_reader(f).iter_messages(log_time_order=True)]


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CASES))
def test_fixture_is_reproducible(tmp_path, name):
    maker, config, n_frames = CASES[name]
    committed = LOGS / f"{name}.mcap"
    remade, full = tmp_path / f"{name}.mcap", tmp_path / f"{name}.sim.mcap"
    getattr(_make_fixtures(), maker)(remade, full=full)
    a, b = _messages(committed), _messages(remade)
    assert [(t, s, lt) for t, s, lt, _ in a] == [(t, s, lt) for t, s, lt, _ in b]
    images = [(x, y) for x, y in zip(a, b) if x[1].endswith("Image")]
    assert len(images) == n_frames + 1  # camera frames + the desired image
    same_pixels = 0
    for (x, y), pa, pb in zip(images, _images(committed), _images(remade)):
        if pa is None or pb is None:        # the deliberately corrupt frame: corrupt in both
            assert (pa is None) == (pb is None) and x[3] == y[3], f"{x[0]} at {x[2]}: corrupt frame differs"
            continue
        assert pa.shape == pb.shape
        worst = int(np.max(np.abs(pa.astype(int) - pb.astype(int))))
        assert worst <= 1, f"{x[0]} at {x[2]}: decoded pixels differ by {worst} grey levels"
        if worst == 0:
            same_pixels += 1
            assert x[3] == y[3], f"{x[0]} at {x[2]}: identical pixels but different JPEG bytes"
    for topic in ("/sim/camera_pose", "/sim/intrinsics"):
        pa, pb = read_derived(committed)[topic], read_derived(remade)[topic]
        assert len(pa) == len(pb) > 0
        for ma, mb in zip(pa, pb):
            _close(ma, mb, topic)
    # derived channels: the simulator's own, against a replay of its recording; the simulator
    # detects every frame, so the replay does too (tracking moves corners by ~0.02 px)
    cfg = load_config(CONFIGS / config)
    out = tmp_path / "remade.uvs.mcap"
    replay(ReplayOptions(log=remade, config=cfg, out=out, jobs=2, track=False))
    res = diff_outputs(full, out)
    assert res.equal, res.message


def _images(path: Path) -> list[np.ndarray | None]:
    """Decoded grey pixels of every image message (CompressedImage or Image) in log-time order,
    None for an undecodable one."""
    from uvs_cli.logs.readback import decode_message

    out = []
    with open(path, "rb") as f:
        for sch, ch, m in make_reader(f).iter_messages(log_time_order=True):
            if not (sch and sch.name.endswith("Image")):
                continue
            d = decode_message(sch.name, sch.encoding, sch.data, ch.message_encoding, m.data)
            if "format" in d:
                out.append(cv2.imdecode(np.frombuffer(bytes(d["data"]), np.uint8), cv2.IMREAD_UNCHANGED))
            else:
                out.append(np.frombuffer(bytes(d["data"]), np.uint8).reshape(d["height"], -1))
    return out


def _close(a, b, path):
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple, np.ndarray)) and not isinstance(a, (str, bytes)):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-9, atol=1e-12,
                                   err_msg=path)
    elif isinstance(a, float):
        assert np.isclose(a, b, rtol=1e-9, atol=1e-12), (path, a, b)
    else:
        assert a == b, (path, a, b)
