"""Exit codes and one-line errors of the real `uvs` console script (subprocess) and the typer app."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import typer
import yaml
from typer.testing import CliRunner

from uvs_cli.cli import app
from uvs_cli.commands.shell import errors
from uvs_cli.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
SAFE = ROOT / "fixtures" / "configs" / "safe.yaml"
UNSAFE = ROOT / "fixtures" / "configs" / "unsafe_gains.yaml"
BOUNDS = ROOT / "fixtures" / "bounds" / "bounds.yaml"

runner = CliRunner()


def uvs_exe() -> str:
    # the console script installed beside this interpreter (the venv's bin/), else on PATH
    here = Path(sys.executable).parent / "uvs"
    exe = str(here) if here.exists() else shutil.which("uvs")
    assert exe, "the uvs console script is not installed"
    return exe


def run(*args: str, cwd: Path | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    env = env or {k: v for k, v in os.environ.items() if k != "UVS_DEBUG"}
    return subprocess.run([uvs_exe(), *args], capture_output=True, text=True, cwd=cwd, env=env, timeout=120)


def test_console_script_exit_codes(tmp_path):
    bad = tmp_path / "bounds.yaml"
    bad.write_text("bounds: {a11: [900, 600], a22: [600, 1000], a12_max: 10, a13_max: 400, a23_max: 300}\n")
    p = run("calibrate-bounds", str(bad))
    assert p.returncode == 2
    assert p.stdout == ""
    assert p.stderr == f"uvs: {bad}: bounds.a11: lower bound must be < upper bound, got [900, 600]\n"

    assert run("calibrate-bounds", "--check", str(SAFE)).returncode == 0
    p = run("calibrate-bounds", "--check", str(UNSAFE))
    assert p.returncode == 1 and "gains.rotation.k21" in p.stdout and "Traceback" not in p.stderr

    out = tmp_path / "gains.yaml"
    p = run("calibrate-bounds", str(BOUNDS), "-o", str(out))
    assert p.returncode == 0 and yaml.safe_load(out.read_text())["gains"]["rotation"]["k1"] == 3.0

    # --debug gives the traceback too, with the same exit code (a script's check must not
    # change with it); so does UVS_DEBUG, for a missing input as well
    p = run("--debug", "calibrate-bounds", str(bad))
    assert p.returncode == 2 and "Traceback" in p.stderr and "ConfigError" in p.stderr
    p = run("calibrate-bounds", str(bad), "--debug")       # typed after the subcommand: the same
    assert p.returncode == 2 and "Traceback" in p.stderr and "ConfigError" in p.stderr
    p = run("info", str(tmp_path / "nosuch.mcap"), env={**os.environ, "UVS_DEBUG": "1"})
    assert p.returncode == 2 and "Traceback" in p.stderr and "nosuch.mcap" in p.stderr.splitlines()[-1]


def test_a_missing_log_is_named_before_the_config_is_read(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("target: not_made_yet.yaml\n")
    p = run("replay", str(tmp_path / "nosuch.mcap"), "-c", str(cfg))
    assert p.returncode == 2 and p.stderr == f"uvs: {tmp_path / 'nosuch.mcap'}: no such file or directory\n"


def test_python_m_uvs_cli():
    p = subprocess.run([sys.executable, "-m", "uvs_cli", "--help"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0
    for cmd in ("info", "replay", "calibrate-bounds", "simulate", "report", "diff"):
        assert cmd in p.stdout
    p = subprocess.run([sys.executable, "-m", "uvs_cli", "--version"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.startswith("uvs ")


def copy_config(tmp_path: Path, src: Path) -> Path:
    """src beside a stand-in target file (the loader only checks that the target exists)."""
    (tmp_path / "target.yaml").write_text("dictionary: DICT_5X5_100\n")
    dst = tmp_path / src.name
    dst.write_text(src.read_text().replace("../targets/two_face_charuco.yaml", "target.yaml"))
    return dst


def test_replay_refuses_unsafe_gains_before_reading_the_log(tmp_path):
    unsafe = copy_config(tmp_path, UNSAFE)
    (tmp_path / "never-read.mcap").write_bytes(b"")     # not a log: reading it would fail
    r = runner.invoke(app, ["replay", str(tmp_path / "never-read.mcap"), "-c", str(unsafe)])
    assert r.exit_code == 2
    assert r.stderr.startswith(f"uvs: {unsafe}: gains.rotation.k21: ")
    assert "violates (31)" in r.stderr and r.stderr.count("\n") == 1


def test_missing_config_is_exit_2():
    log = str(ROOT / "fixtures" / "logs" / "approach.mcap")
    for cmd in (["replay", log, "-c", "no-config.yaml"], ["simulate", "-c", "no-config.yaml", "-o", "x.mcap"]):
        r = runner.invoke(app, cmd)
        assert r.exit_code == 2 and r.stderr == "uvs: no-config.yaml: no such file\n"


def test_simulate_needs_a_simulation_section(tmp_path):
    safe = copy_config(tmp_path, SAFE)
    out = tmp_path / "never-written.mcap"
    r = runner.invoke(app, ["simulate", "-c", str(safe), "-o", str(out)])
    assert r.exit_code == 2
    assert r.stderr == f"uvs: {safe}: simulation: missing (uvs simulate needs it)\n"
    assert not out.exists()


def test_usage_errors_are_exit_2():
    r = runner.invoke(app, ["replay"])
    assert r.exit_code == 2
    r = runner.invoke(app, ["replay", "x.mcap", "-c", str(SAFE), "--compression", "gzip"])
    assert r.exit_code == 2


def _toy_app() -> typer.Typer:
    # the real error wrapper and callback of uvs around two failing commands
    toy = typer.Typer()
    toy.callback()(app.registered_callback.callback)

    @toy.command()
    @errors
    def bug() -> None:
        raise ZeroDivisionError("division by zero in the toy command")

    @toy.command()
    @errors
    def bad() -> None:
        raise ConfigError("c.yaml: gains.rotation.k11: must be > 0, got -1")

    @toy.command()
    @errors
    def interrupted() -> None:
        raise KeyboardInterrupt

    return toy


def test_unexpected_exception_is_exit_3_one_line():
    toy = _toy_app()
    r = runner.invoke(toy, ["bug"])
    assert r.exit_code == 3
    assert r.stderr == (
        "uvs: internal error: ZeroDivisionError: division by zero in the toy command "
        "(run with --debug for the traceback)\n"
    )
    r = runner.invoke(toy, ["bad"])
    assert r.exit_code == 2 and r.stderr == "uvs: c.yaml: gains.rotation.k11: must be > 0, got -1\n"
    r = runner.invoke(toy, ["--debug", "bug"])
    assert r.exit_code == 3                              # the traceback, then the same line and code
    assert "Traceback" in r.stderr and "ZeroDivisionError" in r.stderr
    assert r.stderr.splitlines()[-1] == "uvs: internal error: ZeroDivisionError: division by zero in the toy command"


def test_interrupt_is_exit_130_one_line():
    r = runner.invoke(_toy_app(), ["interrupted"])
    assert r.exit_code == 130 and r.stderr == "uvs: interrupted\n"


def test_usage_errors_are_one_line_with_where_the_help_is(tmp_path):
    """A bad option value, a missing argument, an unknown option or command: exit 2 and one
    line, as every other bad input (click's own is a usage block and an 'Error:' line)."""
    cases = [(("replay", "x.mcap", "-c", str(SAFE), "--min-valid", "2"), "uvs: replay: invalid value for '--min-valid'"),
             (("replay",), "uvs: replay: missing argument 'LOG'"),
             (("replay", "x.mcap", "--bogus"), "uvs: replay: no such option: --bogus"),
             (("frobnicate",), "uvs: no such command 'frobnicate'")]
    for args, head in cases:
        r = run(*args, cwd=tmp_path)
        assert r.returncode == 2, (args, r.stderr)
        assert r.stderr.count("\n") == 1 and r.stderr.startswith(head), (args, r.stderr)
        assert r.stderr.rstrip().endswith("-h)"), r.stderr
    # with no command at all, the help as before
    r = run(cwd=tmp_path)
    assert "Usage: uvs" in r.stdout + r.stderr and "Commands" in r.stdout + r.stderr


def test_files_under_the_working_folder_are_named_from_it(tmp_path):
    """The config is named as given, and the target it names (resolved against the config's
    folder) alike: not one relative and one absolute."""
    (tmp_path / "bad.target.yaml").write_text("kind: charuco\nboards: 3\n")
    cfg = yaml.safe_load(SAFE.read_text())
    cfg["target"] = "bad.target.yaml"
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    r = run("replay", str(ROOT / "fixtures" / "logs" / "approach.mcap"), "-c", "c.yaml", "-o", "o.mcap",
            cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.startswith("uvs: bad.target.yaml: boards:"), r.stderr


def test_outputs_named_wrong_are_one_line(tmp_path):
    """A report with a suffix no image format has, an output inside a file: exit 2, one line."""
    (tmp_path / "afile").write_text("")
    golden = ROOT / "fixtures" / "golden" / "approach.golden.mcap"
    for args, words in ((("report", str(golden), "-o", "r.jpgx"), "unknown image suffix '.jpgx'"),
                        (("report", str(golden)), "missing option -o/--out"),
                        (("init", str(ROOT / "fixtures" / "logs" / "approach.mcap"), "-o", "afile/i.yaml"),
                         "afile is a file, not a folder"),
                        (("init", str(ROOT / "fixtures" / "logs" / "approach.mcap"), "-o", "r.txt"),
                         "r.txt: a config is a YAML file")):
        r = run(*args, cwd=tmp_path)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and words in r.stderr, (args, r.stderr)


def test_an_empty_log_is_one_line_saying_so(tmp_path):
    """A log written with no message at all (an image glob that matched nothing, converted):
    `uvs info` says so in one line, exit 2, rather than showing an empty table."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(tmp_path / "empty_bag", version=9, storage_plugin=StoragePlugin.MCAP):
        pass
    r = runner.invoke(app, ["info", str(tmp_path / "empty_bag")])
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].endswith("empty_bag: the log holds no messages at all"), r.stderr


def test_an_interrupt_before_out_is_opened_names_out_all_the_same(tmp_path, monkeypatch):
    """Ctrl-C while the replay opens the log (before OUT is opened): the same one line as later
    in the run, naming the OUT it did not write, exit 130, and no OUT."""
    import uvs_cli.replay.run as run_mod

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(run_mod, "open_log", interrupted)
    out = tmp_path / "o.mcap"
    r = runner.invoke(app, ["replay", str(ROOT / "fixtures" / "logs" / "approach.mcap"), "-c",
                            str(ROOT / "fixtures" / "configs" / "replay_approach.yaml"), "-o", str(out)])
    assert r.exit_code == 130 and r.stderr == f"uvs: interrupted: {out} not written\n", r.stderr
    assert not out.exists()


def test_bad_values_of_other_commands_are_bad_usage_not_internal_errors(tmp_path):
    """Values a user types that uvs cannot use: exit 2 and one line each, not exit 3 (an
    internal error) from deep inside numpy, OpenCV or fsspec; and a compare study's unsafe
    gains are not told to use an option compare does not have."""
    cfg = ROOT / "fixtures" / "configs" / "approach.yaml"
    r = run("simulate", "-c", str(cfg), "-o", str(tmp_path / "s.mcap"), "--seed", "-1")
    assert r.returncode == 2 and "--seed" in r.stderr and r.stderr.count("\n") == 1, r.stderr
    r = run("rig", "print", str(ROOT / "fixtures" / "targets" / "two_face_charuco.yaml"), "-o",
            str(tmp_path / "r.png"), "--dpi", "1e6")
    assert r.returncode == 2 and r.stderr.startswith("uvs: --dpi: at most 4800"), r.stderr
    assert not (tmp_path / "r.png").exists()
    r = run("batch", "nosuchproto://bucket/run.mcap", "-c", str(ROOT / "fixtures" / "configs" / "replay_approach.yaml"),
            "-o", str(tmp_path / "b"))
    assert r.returncode == 2 and r.stderr.startswith("uvs: nosuchproto://bucket/run.mcap: "), r.stderr
    study = yaml.safe_load((ROOT / "fixtures" / "compare" / "tiny.yaml").read_text())
    text = yaml.safe_dump(study)
    assert "margin: 1.1" in text
    unsafe = tmp_path / "unsafe.yaml"
    unsafe.write_text(text.replace("margin: 1.1", "k21: 0.0001\n      k31: 1.0\n      k32: 1.0", 1))
    r = run("compare", "-c", str(unsafe), "-o", str(tmp_path / "cmp"))
    assert r.returncode == 2 and "violates (31)" in r.stderr and "--allow-unsafe-gains" not in r.stderr, r.stderr


def test_an_interrupt_python_wrapped_while_a_class_was_built_is_an_interrupt(tmp_path, monkeypatch):
    """SIGTERM landing while a dataclass is created (a module imported inside the command):
    Python raises it as RuntimeError("Error calling __set_name__ ...") from the interrupt, which
    had read as an internal error (exit 3); it is the interrupt (130), in one line."""
    import uvs_cli.replay.run as run_mod
    from uvs_cli.errors import interrupt_in

    class Breaks:
        def __set_name__(self, owner, name):
            raise KeyboardInterrupt

    def building(*_a, **_k):
        type("Config", (), {"desired": Breaks()})   # what a class statement does, interrupted

    try:
        building()
    except RuntimeError as err:
        assert isinstance(interrupt_in(err), KeyboardInterrupt) and interrupt_in(ValueError("x")) is None
    else:
        raise AssertionError("Python no longer wraps an error of __set_name__")
    monkeypatch.setattr(run_mod, "open_log", building)
    out = tmp_path / "o.mcap"
    r = runner.invoke(app, ["replay", str(ROOT / "fixtures" / "logs" / "approach.mcap"), "-c",
                            str(ROOT / "fixtures" / "configs" / "replay_approach.yaml"), "-o", str(out)])
    assert r.exit_code == 130 and r.stderr == f"uvs: interrupted: {out} not written\n", (r.exit_code, r.stderr)
    assert not out.exists()
