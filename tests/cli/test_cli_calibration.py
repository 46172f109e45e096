"""--calibration and --strict-bounds of `uvs replay`: the modes, their one-line errors, and the
check of the camera estimate against the config's bounds (where (31) guarantees the gains)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from uvs_cli.cli import app
from uvs_cli.logs.readback import channel_metadata, read_derived

ROOT = Path(__file__).resolve().parents[2]
LOG = ROOT / "fixtures" / "logs" / "approach.mcap"
CONFIG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
runner = CliRunner()


def _config(tmp_path: Path, **changes) -> Path:
    doc = yaml.safe_load(CONFIG.read_text())
    doc["target"] = str((CONFIG.parent / doc["target"]).resolve())
    doc.update(changes)
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_an_unknown_mode_is_one_line_and_exit_2(tmp_path):
    r = runner.invoke(app, ["replay", str(LOG), "-c", str(CONFIG), "-o", str(tmp_path / "o.mcap"),
                            "--calibration", "sometimes"])
    assert r.exit_code == 2
    assert "--calibration: must be one of causal, whole-log, per-frame" in r.output
    bad = _config(tmp_path, calibration="always")
    r = runner.invoke(app, ["replay", str(LOG), "-c", str(bad), "-o", str(tmp_path / "o.mcap")])
    assert r.exit_code == 2 and "calibration: must be one of" in r.output
    assert "Traceback" not in r.output


def test_strict_bounds_with_no_camera_estimate_says_it_checked_nothing(tmp_path):
    """--strict-bounds under --calibration per-frame: there is no camera estimate to compare
    with the bounds (even bounds that exclude the true fx = 800 pass): the summary says the
    check did nothing, instead of a silent ok."""
    cfg = _config(tmp_path, bounds={"a11": [850, 1000], "a22": [600, 1000], "a12_max": 10,
                                    "a13_max": 400, "a23_max": 300})
    r = runner.invoke(app, ["replay", str(LOG), "-c", str(cfg), "-o", str(tmp_path / "o.mcap"), "-j", "2",
                            "--strict-bounds", "--calibration", "per-frame", "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout[r.stdout.index("{"):r.stdout.rindex("}") + 1])
    said = [w for w in summary["warnings"] if w.startswith("--strict-bounds checked nothing")]
    assert said == ["--strict-bounds checked nothing: no camera estimate was made (calibration: per-frame "
                    "learns none), so the camera was not compared with the bounds"], summary["warnings"]


def test_a_camera_outside_the_bounds_is_named_and_fails_strict_bounds(tmp_path):
    """The log was rendered with fx = 800 (tools/make_golden.py A_TRUE); bounds a11 in
    [850, 1000] exclude it: the summary names fx, its estimate and the bound; the quality
    record says it; --strict-bounds exits 1 (OUT still written)."""
    cfg = _config(tmp_path, bounds={"a11": [850, 1000], "a22": [600, 1000], "a12_max": 10,
                                    "a13_max": 400, "a23_max": 300})
    out = tmp_path / "o.mcap"
    r = runner.invoke(app, ["replay", str(LOG), "-c", str(cfg), "-o", str(out), "-j", "2",
                            "--strict-bounds", "--json"])
    assert r.exit_code == 1, r.output
    summary = json.loads(r.stdout[r.stdout.index("{"):r.stdout.rindex("}") + 1])
    assert summary["outside_bounds"].startswith("fx = 80")
    assert "a11 in [850, 1000]" in summary["outside_bounds"]
    # the summary's verdict is the exit code's: a script reading either agrees
    assert summary["verdict"].startswith("strict bounds: the camera estimate leaves the config's bounds (fx = 80")
    assert summary["min_valid_ok"] is True
    assert any("(31) does not hold" in w for w in summary["warnings"])
    assert out.exists()
    last = {v["key"]: v["value"] for v in read_derived(out)["/uvs/quality"][-1]["values"]}
    assert "fx = 80" in last["camera_outside_bounds"]
    # fx ≈ 800 lies more than 3σ below the bounds: that Â measures no frame, the estimator does
    qs = [{v["key"]: v["value"] for v in q["values"]} for q in read_derived(out)["/uvs/quality"]]
    assert all(q.get("camera_used") == "0" for q in qs)
    n = sum(q.get("camera_contradicts_bounds") == "1" for q in qs)
    said = [w for w in summary["warnings"] if w.startswith(f"{n} frames (")]
    assert n > 0 and len(said) == 1 and "were measured each on its own" in said[0], summary["warnings"]
    # the times of those frames, and of the estimate the bounds warning is about
    assert re.search(r"\((at|from) [\d.]+ s( to [\d.]+ s)?\)", said[0]), said[0]
    assert any("the estimate at" in w for w in summary["warnings"]), summary["warnings"]


def test_whole_log_measures_every_frame_with_one_camera(tmp_path):
    out = tmp_path / "o.mcap"
    r = runner.invoke(app, ["replay", str(LOG), "-c", str(CONFIG), "-o", str(out), "-j", "2",
                            "--calibration", "whole-log", "--strict-bounds"])
    assert r.exit_code == 0, r.output          # inside the bounds: no warning, no failure
    assert "bounds" not in r.stderr
    qs = [{v["key"]: v["value"] for v in q["values"]} for q in read_derived(out)["/uvs/quality"]]
    assert all(q["camera_used"] == "1" for q in qs)
    assert len({(q["camera_fx"], q["camera_cy"]) for q in qs}) == 1
    # the estimate is the renderer's camera (A_TRUE: 800, 780, 4, 330, 235) within a few px
    assert abs(float(qs[0]["camera_fx"]) - 800) < 5 and abs(float(qs[0]["camera_fy"]) - 780) < 5
    # the option, not the config's causal, is what the output says made it
    assert channel_metadata(out, "/uvs/state")["calibration"] == "whole-log"


# a replay through the console script: CI's slow set
@pytest.mark.slow
def test_the_table_counts_the_warnings_and_stderr_gives_each_once(tmp_path):
    """In a terminal the summary table and stderr are both shown: the table says how many
    warnings there are, and each is printed once, on its own line of stderr."""
    import subprocess

    from uvs_testing import uvs_cmd
    cfg = _config(tmp_path, bounds={"a11": [850, 1000], "a22": [600, 1000], "a12_max": 10,
                                    "a13_max": 400, "a23_max": 300})
    r = subprocess.run(uvs_cmd() + ["replay", str(LOG), "-c", str(cfg), "-o", str(tmp_path / "o.mcap"),
                                    "-j", "1"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("uvs: warning: ")]
    assert len(lines) >= 2 and any("(31) does not hold" in ln for ln in lines)
    assert len(set(lines)) == len(lines)
    row = next(ln for ln in r.stdout.splitlines() if " warnings " in ln)
    assert f"{len(lines)}, printed below" in row, r.stdout
    assert "(31) does not hold" not in r.stdout


def test_a_run_with_unsafe_gains_allowed_says_so_in_its_summary(tmp_path):
    """--allow-unsafe-gains: the violated inequalities of (31) are in the summary's warnings
    (what batch.json and a CI job keep), not only in the line on stderr."""
    cfg = ROOT / "fixtures" / "configs" / "unsafe_gains.yaml"
    r = runner.invoke(app, ["replay", str(LOG), "-c", str(cfg), "-o", str(tmp_path / "o.mcap"), "-j", "2",
                            "--allow-unsafe-gains", "--json"])
    assert r.exit_code in (0, 1), r.output
    summary = json.loads(r.stdout[r.stdout.index("{"):r.stdout.rindex("}") + 1])
    said = [w for w in summary["warnings"] if "the gains violate (31)" in w]
    assert len(said) == 1 and "k21 = 0.0005 needs > " in said[0] and "--allow-unsafe-gains" in said[0], summary["warnings"]
