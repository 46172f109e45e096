"""The Python API: `from uvs_cli import replay, ReplayOptions, load_config`, callable from a plain
script with no `if __name__ == "__main__":` guard (the worker processes used to import the script
again, start its replay again, and die: WorkerDied), and from code piped to the interpreter as a
notebook runs it (no __main__ file)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from uvs_testing import ROOT, SHORT_FRAMES, run_spec_check

LOG = ROOT / "fixtures" / "logs" / "approach.mcap"
CFG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"

SCRIPT = textwrap.dedent("""
    from uvs_cli import ReplayOptions, load_config, replay

    print("started")  # printed again by every worker that imports this script
    summary = replay(ReplayOptions(log={log!r}, config=load_config({cfg!r}),
                                   out="out.mcap", jobs=2))
    print("frames", summary.frames, "valid", summary.valid, "out", summary.out)
""")


@pytest.mark.parametrize("how", ["script", "stdin"])
def test_replay_from_a_script_without_a_main_guard(tmp_path, short_logs, how):
    log = short_logs()  # the first SHORT_FRAMES frames of LOG
    script = SCRIPT.format(log=str(log), cfg=str(CFG))
    if how == "script":
        (tmp_path / "run.py").write_text(script)
        r = subprocess.run([sys.executable, "run.py"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    else:
        r = subprocess.run([sys.executable, "-"], input=script, cwd=tmp_path, capture_output=True, text=True,
                           timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.splitlines() == ["started", f"frames {SHORT_FRAMES} valid {SHORT_FRAMES} out out.mcap"], r.stdout
    assert r.stderr == ""
    check = run_spec_check(tmp_path / "out.mcap", log)
    assert check.returncode == 0, check.stdout + check.stderr


def test_import_uvs_cli_stays_light():
    code = "import sys, uvs_cli; assert 'uvs_cli.replay.run' not in sys.modules and 'cv2' not in sys.modules"
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0
    import uvs_cli

    import importlib

    assert uvs_cli.replay is importlib.import_module("uvs_cli.replay") and callable(uvs_cli.replay)
    assert uvs_cli.ServoStep is importlib.import_module("uvs_cli.replay.step").ServoStep
    assert set(uvs_cli.__all__) <= set(dir(uvs_cli))
    with pytest.raises(AttributeError):
        uvs_cli.no_such_name  # noqa: B018


def test_the_documented_example_runs(tmp_path):
    """docs/python-api.md's example, as written (its fixture paths made absolute), from a script."""
    text = (ROOT / "docs" / "python-api.md").read_text()
    code = text.split("```python\n", 1)[1].split("```", 1)[0]
    code = code.replace('"fixtures/', f'"{ROOT}/fixtures/')
    (tmp_path / "example.py").write_text(code)
    r = subprocess.run([sys.executable, "example.py"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith("101 of 101 frames valid; converged after ")
    assert (tmp_path / "approach.api.uvs.mcap").is_file()


def test_an_existing_output_is_refused_in_words_a_script_can_act_on(tmp_path):
    """The API refuses an existing OUT as the CLI does, and says how to replace it from Python
    (its option is force=True, not --force); with force=True it is replaced."""
    from uvs_cli import ReplayOptions, load_config, replay
    from uvs_cli.errors import UvsError

    out = tmp_path / "out.mcap"
    out.write_bytes(b"mine")
    opts = ReplayOptions(log=LOG, config=load_config(CFG), out=out, jobs=1)
    with pytest.raises(UvsError, match=r"already exists \(pass force=True to replace it\)"):
        replay(opts)
    assert out.read_bytes() == b"mine"
    import dataclasses

    replay(dataclasses.replace(opts, force=True))
    assert out.read_bytes()[:8] != b"mine"


def test_options_take_a_config_path_and_the_summary_says_when_the_log_was_damaged(tmp_path):
    """ReplayOptions(config=PATH) loads it, as ServoStep does (a str once gave a bare
    AttributeError); a log cut in half replays what it holds, and the summary says damage cost
    messages of it (input_damaged), which an intact log's does not."""
    from uvs_cli import ReplayOptions, replay

    whole = LOG.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[:len(whole) // 2])
    damaged = replay(ReplayOptions(log=cut, config=str(CFG), out=tmp_path / "a.mcap", jobs=1))
    assert damaged.input_damaged and 0 < damaged.frames < 101
    assert damaged.to_dict()["input_damaged"] is True
    intact = replay(ReplayOptions(log=LOG, config=CFG, out=tmp_path / "b.mcap", jobs=1))
    assert not intact.input_damaged and intact.frames == 101
