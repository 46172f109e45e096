"""SPEC §6 --min-valid: a replay whose frames are mostly (or all) refused still writes OUT, says
why, claims no convergence and exits 1."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from uvs_cli.cli import app
from uvs_cli.logs.reader import open_log
from uvs_cli.logs.writer import OutputWriter

ROOT = Path(__file__).resolve().parents[2]
LOG = ROOT / "fixtures" / "logs" / "approach.mcap"
CONFIG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
CAMERA = "/camera/image_raw/compressed"
runner = CliRunner()


def _blanked(path: Path, keep_every: int | None) -> Path:
    """approach.mcap with the camera images replaced by a blank grey frame (the desired image on
    /sim/desired_image is kept), except every ``keep_every``-th one (None: all blank)."""
    ok, jpeg = cv2.imencode(".jpg", np.full((480, 640), 128, np.uint8))
    reader = open_log(LOG)
    k = 0
    with OutputWriter(path, reader.family, log=LOG) as w:
        for raw in reader.iter_raw():
            if raw.topic != CAMERA:
                w.copy(raw)
                continue
            keep = keep_every is not None and k % keep_every == 0
            k += 1
            if keep:
                w.copy(raw)
                continue
            sec, nsec = divmod(int(raw.log_time), 1_000_000_000)
            w.write_message(CAMERA, "sensor_msgs/msg/CompressedImage",
                            {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "cam"},
                             "format": "jpeg", "data": jpeg.tobytes()}, int(raw.log_time))
    return path


def _replay(log: Path, out: Path, *extra: str):
    js = out.with_suffix(".json")
    r = runner.invoke(app, ["replay", str(log), "-c", str(CONFIG), "-o", str(out), "-j", "1",
                            "--summary-json", str(js), *extra])
    return r, json.loads(js.read_text()) if js.exists() else None


def test_a_log_where_the_target_is_never_found_exits_1_and_claims_nothing(tmp_path):
    log = _blanked(tmp_path / "blank.mcap", None)
    r, s = _replay(log, tmp_path / "out.mcap")
    assert r.exit_code == 1, r.output
    assert (tmp_path / "out.mcap").exists()
    assert s["valid"] == 0 and s["frames"] == 101 and s["valid_fraction"] == 0.0
    assert s["min_valid_ok"] is False and s["converged"] is False
    assert s["time_to_convergence"] is None and s["final_e_norm"] is None
    assert "no frame gave a valid measurement" in s["verdict"] and "no_target" in s["verdict"]
    assert "board" in s["verdict"]          # and why: no board's corners were found
    assert s["invalid_by_status"] == {"no_target": 101}


def test_mostly_refused_frames_fail_the_min_valid_check_but_a_lower_threshold_passes(tmp_path):
    log = _blanked(tmp_path / "sparse.mcap", 4)          # 26 of 101 frames keep the target
    r, s = _replay(log, tmp_path / "out.mcap")
    assert r.exit_code == 1, r.output
    assert s["valid"] == 26 and s["valid_fraction"] == pytest.approx(26 / 101)
    assert "fewer than --min-valid 0.5" in s["verdict"] and "no_target 75" in s["verdict"]
    assert s["converged"] is False
    r, s = _replay(log, tmp_path / "out2.mcap", "--min-valid", "0.25")
    assert r.exit_code == 0, r.output
    assert s["min_valid_ok"] is True and s["verdict"] == "ok" and s["min_valid"] == 0.25
