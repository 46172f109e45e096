"""The thin commands end to end on a tiny simulated log: simulate → info → replay → diff → report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from uvs_cli.cli import app

pytest.importorskip("uvs_cli.replay.run")
pytest.importorskip("uvs_cli.sim.simulator")

ROOT = Path(__file__).resolve().parents[2]
APPROACH = ROOT / "fixtures" / "configs" / "approach.yaml"

runner = CliRunner()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> dict[str, Path]:
    """A 6-frame closed-loop log of the approach scene and its config."""
    d = tmp_path_factory.mktemp("cli")
    doc = yaml.safe_load(APPROACH.read_text())
    doc["target"] = str((APPROACH.parent / doc["target"]).resolve())
    doc["simulation"].update(rate=5, duration=1)
    doc["topic"] = "/camera/image_raw"  # raw images: simulate names the topic by what it holds
    cfg = d / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(doc, sort_keys=False))
    log = d / "tiny.mcap"
    r = runner.invoke(app, ["simulate", "-c", str(cfg), "-o", str(log), "--seed", "3"])
    assert r.exit_code == 0, r.output
    assert "uvs simulate" in r.stdout
    return {"dir": d, "cfg": cfg, "log": log, "doc": doc}


def test_info_json_lists_the_camera_topic(tiny):
    r = runner.invoke(app, ["info", str(tiny["log"]), "--json"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    topics = {t["topic"]: t for t in info["topics"]}
    cam = topics[tiny["doc"]["topic"]]
    assert cam["count"] == 6 and (cam["width"], cam["height"]) == (640, 480)
    r = runner.invoke(app, ["info", str(tiny["log"])])
    assert r.exit_code == 0 and tiny["doc"]["topic"] in r.stdout


# replay, diff and report end to end through the CLI: CI's slow set (each alone is in the default run)
@pytest.mark.slow
def test_replay_summary_diff_report(tiny):
    out = tiny["dir"] / "a.uvs.mcap"
    summary = tiny["dir"] / "summary.json"
    r = runner.invoke(app, ["replay", str(tiny["log"]), "-c", str(tiny["cfg"]), "-o", str(out),
                            "--jobs", "1", "--summary-json", str(summary)])  # fmt: skip
    assert r.exit_code == 0, r.output
    s = json.loads(summary.read_text())
    assert s["frames"] == 6 and s["valid"] + sum(s["invalid_by_status"].values()) == 6
    assert Path(s["out"]) == out and out.is_file()
    assert "uvs replay" in r.stdout and "final_e_norm" in r.stdout

    r = runner.invoke(app, ["diff", str(out), str(out)])
    assert r.exit_code == 0 and r.stdout.strip()

    # other translation gains give other commands: diff must say so with exit 1
    doc = dict(tiny["doc"])
    doc["gains"] = {**doc["gains"], "translation": {"kv": [0.004, 0.004, 2.0]}}
    cfg2 = tiny["dir"] / "other.yaml"
    cfg2.write_text(yaml.safe_dump(doc, sort_keys=False))
    out2 = tiny["dir"] / "b.uvs.mcap"
    assert runner.invoke(app, ["replay", str(tiny["log"]), "-c", str(cfg2), "-o", str(out2), "--jobs", "1"]).exit_code == 0
    r = runner.invoke(app, ["diff", str(out), str(out2)])
    assert r.exit_code == 1 and "/uvs/" in r.stdout

    pytest.importorskip("matplotlib")
    png = tiny["dir"] / "report.png"
    r = runner.invoke(app, ["report", str(out), "-o", str(png)])
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_replay_never_overwrites_its_input(tiny):
    before = tiny["log"].read_bytes()
    r = runner.invoke(app, ["replay", str(tiny["log"]), "-c", str(tiny["cfg"]), "-o", str(tiny["log"])])
    assert r.exit_code == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.output
    assert tiny["log"].read_bytes() == before


def test_bad_log_is_exit_2(tiny):
    junk = tiny["dir"] / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    for args in (["info", str(junk)], ["replay", str(junk), "-c", str(tiny["cfg"])]):
        r = runner.invoke(app, args)
        assert r.exit_code == 2, (args, r.output)
        assert r.stderr.startswith("uvs: ") and str(junk.name) in r.stderr and r.stderr.count("\n") == 1


def _uvs_exe() -> str:
    import shutil
    import sys

    here = Path(sys.executable).parent / "uvs"
    return str(here) if here.exists() else str(shutil.which("uvs"))


def test_progress_bar_only_on_a_terminal(tiny):
    import os
    import pty
    import subprocess

    args = [_uvs_exe(), "replay", str(tiny["log"]), "-c", str(tiny["cfg"]), "--jobs", "1"]
    piped = subprocess.run([*args, "-o", str(tiny["dir"] / "piped.uvs.mcap")],
                           capture_output=True, text=True, timeout=300)  # fmt: skip
    assert piped.returncode == 0, piped.stderr
    assert "━" not in piped.stdout and "6/6" not in piped.stdout

    master, slave = pty.openpty()
    p = subprocess.Popen([*args, "-o", str(tiny["dir"] / "tty.uvs.mcap")], stdout=slave,
                         stderr=subprocess.PIPE, env={**os.environ, "COLUMNS": "120"})  # fmt: skip
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert p.wait(timeout=300) == 0, p.stderr.read()
    screen = b"".join(chunks).decode("utf-8", "replace")
    assert "━" in screen and "/6" in screen  # the bar and its done/total counter
    assert "final_e_norm" in screen  # then the summary


def test_the_tables_final_norms_say_what_e_is_and_which_frame_they_are_of():
    """The summary table's final ‖e‖ says e's parts and units, and both final norms say they
    leave out the desired image when it is a frame of the log (at the goal trivially)."""
    from uvs_cli.commands.replay import _replay_shown

    base = {"final_e_norm": 0.5, "final_qv_norm": 0.01, "warnings": [], "notes": None}
    outside = _replay_shown(dict(base, desired_frame=None), 0)
    inside = _replay_shown(dict(base, desired_frame=89), 0)
    assert "pixels and ln α" in outside["final_e_norm"] and "(u − u*, v − v*, −ln α)" in outside["final_e_norm"]
    for k in ("final_e_norm", "final_qv_norm"):
        assert "the last valid frame other than the desired one" in inside[k]
        assert "other than the desired one" not in outside[k]


def test_a_final_qv_norm_of_exactly_zero_says_it_was_below_the_noise_level():
    """‖q̄_v‖ = 0 exactly on the last valid frame means its rotation fell below R̄'s noise level
    (no rotation command), which is not the goal: the table says so beside the 0."""
    from uvs_cli.commands.replay import _replay_shown

    zero = _replay_shown({"final_e_norm": 0.5, "final_qv_norm": 0.0, "warnings": [], "notes": None,
                          "desired_frame": None}, 0)
    assert "below the noise level of R̄, not that it is at the goal" in zero["final_qv_norm"]
    some = _replay_shown({"final_e_norm": 0.5, "final_qv_norm": 0.01, "warnings": [], "notes": None,
                          "desired_frame": None}, 0)
    assert "noise level" not in some["final_qv_norm"]
