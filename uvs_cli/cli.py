"""The ``uvs`` command line (SPEC §6). Thin: every command parses its options, calls one entry
point of the library and prints the result; no mathematics here.

Exit codes: 0 success; 1 a check failed (``diff``, ``calibrate-bounds --check``, ``replay`` or
``batch`` below ``--min-valid``); 2 bad usage or
bad input (a ``UvsError``: one line ``uvs: <file>: <key>: <problem>`` on stderr, no traceback);
3 an unexpected exception, i.e. a bug in uvs (one line naming it; ``--debug`` shows the traceback),
or a pool worker killed (WorkerDied, one line saying so);
130 interrupted (Ctrl-C), 143 terminated (SIGTERM); either way no partial output is left. 141 when
the reader of stdout left early (``uvs ... | head``).

Library modules are imported inside the commands, so that e.g. ``uvs calibrate-bounds`` starts
fast and never needs OpenCV or the log readers.
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
import sys
import time
import traceback
from enum import Enum
from pathlib import Path
from typing import Any, Callable, NoReturn, Optional

import typer
from rich.console import Console
from rich.table import Table

from uvs_cli.version import __version__
from uvs_cli.errors import LogError, UvsError, WorkerDied
from uvs_cli.workers import WORKER_ENV

# One BLAS thread in every process of the command, before anything imports numpy: uvs's
# parallelism is its processes (workers forked from this one inherit its BLAS), its matrices are
# small, and OpenBLAS's own threads only spin on the cores the workers need (a 900-frame replay
# spent 4 % more CPU with them). A variable the user set is kept.
for _name, _value in WORKER_ENV.items():
    os.environ.setdefault(_name, _value)
from uvs_cli.files import refuse_existing, write_text

EXIT_CHECK_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143  # 128 + SIGTERM, as a shell reports a process the signal killed
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE


class Terminated(KeyboardInterrupt):
    """SIGTERM (a CI job cancelled, `timeout`, `docker stop`), raised in the main thread. A
    KeyboardInterrupt, so that it takes Ctrl-C's path everywhere: pools stopped, temporary
    output deleted, no traceback."""


_SIGTERM_SEEN = False
# Set by run(), the `uvs` console script: this process has run no OpenCV yet, so replay's workers
# may be forked from it (workers.fork_is_safe still checks). Not for the commands called inside a
# process of the caller's own (a test runner, a notebook): OpenCV's threads may have started
# there before uvs_cli.workers took its count of them, and a child forked then hangs in OpenCV.
_FRESH_PROCESS = False


def _on_sigterm(signum: int, frame: Any) -> None:
    global _SIGTERM_SEEN
    _SIGTERM_SEEN = True  # for run(): typer turns an interrupt while it parses into exit 130
    raise Terminated()

app = typer.Typer(
    name="uvs",
    help=(
        "Robust adaptive uncalibrated visual servoing (Hu, MacKunis, Gans, Dixon) replayed "
        "offline over MCAP / ROS 1 / ROS 2 image logs.\n\n"
        "Exit codes: 0 ok, 1 a check failed (diff, --check, a replay or batch with too few valid "
        "frames: --min-valid), 2 bad usage or input, "
        "3 internal error (a bug: rerun with --debug and report the traceback) or a worker killed, "
        "130 interrupted, 141 stdout closed early, 143 terminated."
    ),
    add_completion=False,
    rich_markup_mode=None,  # help texts hold literal brackets ([plot], [default: ...])
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _stdout_gone() -> NoReturn:
    """The reader of our output left (`uvs ... | head`): stop quietly with 141, as a process
    the SIGPIPE killed, not rich's 1, which would read as "a check failed"."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())  # so that the interpreter's final flush fails no more
    raise SystemExit(EXIT_BROKEN_PIPE)


class _Console(Console):
    def on_broken_pipe(self) -> None:
        self.quiet = True
        _stdout_gone()


def _console(stderr: bool = False) -> Console:
    # A fixed width off a terminal keeps tables readable in CI logs and pipes.
    stream = sys.stderr if stderr else sys.stdout
    return _Console(file=stream, width=None if stream.isatty() else 120, soft_wrap=True)


# Set by the app callback, which runs first on every invocation (also under CliRunner).
_STATE = {"debug": False}


def _debug() -> bool:
    return bool(_STATE["debug"])


REPORT_SUFFIXES = frozenset({".png", ".pdf", ".svg", ".jpg", ".jpeg"})   # what matplotlib writes


def _one_line(text: str) -> str:
    """One line, the files under the working folder named from it: a config's path as the user
    gave it and the files it names (held absolute inside) then read alike."""
    line = " ".join(str(text).split())
    here = os.getcwd().rstrip(os.sep) + os.sep
    if len(here) > 1:
        line = re.sub(r"(^|[\s(\[\"'])" + re.escape(here), r"\1", line)
    return line


def _fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    typer.echo(f"uvs: {_one_line(message)}", err=True)
    return typer.Exit(code)


def _is_a(exc: BaseException, name: str) -> bool:
    """Whether ``exc`` is one of click's ``name`` exceptions: by name, since typer may bring
    click's classes with it (a vendored copy) or use click's own."""
    return any(c.__name__ == name for c in type(exc).__mro__)


def _usage_line(exc: Any) -> None:
    """A usage error (a bad option value, a missing argument, an unknown command) in one line,
    as any other bad input is told: what is wrong, and where the help is."""
    ctx = getattr(exc, "ctx", None)
    sub = f"{ctx.info_name}: " if ctx is not None and ctx.parent is not None else ""
    msg = str(exc.format_message()).strip().rstrip(".")
    msg = msg[:1].lower() + msg[1:]
    where = f"{ctx.command_path} -h" if ctx is not None else "uvs -h"
    typer.echo(f"uvs: {sub}{_one_line(msg)} (see {where})", err=True)


def _invoke() -> int:
    """The command line parsed and run; its exit code. The parser's own errors are told here,
    a usage error in one line (exit 2)."""
    try:
        code = app(standalone_mode=False, prog_name="uvs")
    except Exception as exc:  # noqa: BLE001 - click's, by name (see _is_a)
        if _is_a(exc, "NoArgsIsHelpError"):      # `uvs` or `uvs rig` alone: the help
            exc.show()         # type: ignore[attr-defined]
            return int(getattr(exc, "exit_code", EXIT_BAD_INPUT))
        if _is_a(exc, "UsageError"):
            _usage_line(exc)
            return int(getattr(exc, "exit_code", EXIT_BAD_INPUT))
        if _is_a(exc, "ClickException"):
            exc.show()         # type: ignore[attr-defined]
            return int(getattr(exc, "exit_code", 1))
        if _is_a(exc, "Abort"):
            typer.echo("Aborted!", err=True)
            return 1
        raise
    return code if isinstance(code, int) else 0


def _traceback() -> None:
    """Under --debug, the traceback of the exception being handled, on stderr."""
    if _debug():
        traceback.print_exc(file=sys.stderr)


def _errors(func: Callable[..., Any]) -> Callable[..., Any]:
    """Map UvsError to exit 2 and anything unexpected to exit 3, one line each; --debug prints
    the traceback first, with the same exit code (a script's checks must not change with it)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except (typer.Exit, typer.Abort, typer.TyperException):
            raise
        except BrokenPipeError:  # typer.echo, where rich's console is not the writer
            _stdout_gone()
        except UvsError as exc:
            _traceback()
            raise _fail(str(exc)) from None
        except KeyboardInterrupt as exc:
            # writers have already removed their temporary files; 130 = killed by SIGINT, not
            # click's "Aborted!" with exit 1, which would read as "a check failed"
            _traceback()
            if isinstance(exc, Terminated):
                raise _fail("terminated", EXIT_TERMINATED) from None
            raise _fail("interrupted", EXIT_INTERRUPTED) from None
        except WorkerDied as exc:  # not a bug of ours to show a traceback of: say what happened
            _traceback()
            raise _fail(str(exc), EXIT_INTERNAL) from None
        except Exception as exc:  # a bug: say so in one line, keep the traceback for --debug
            _traceback()
            raise _fail(
                f"internal error: {type(exc).__name__}: {exc}"
                + ("" if _debug() else " (run with --debug for the traceback)"),
                EXIT_INTERNAL,
            ) from None

    return wrapper


def _version(value: bool) -> None:
    if value:
        typer.echo(f"uvs {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    ctx: typer.Context,
    debug: bool = typer.Option(
        False, "--debug", envvar="UVS_DEBUG", help="Show the traceback before the one-line message (the exit code stays the same)."
    ),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    _STATE["debug"] = debug
    ctx.obj = {"debug": debug}


def _fmt(x: Any) -> str:
    if x is None or x == "":
        return "-"           # an empty cell reads as a rendering fault
    if isinstance(x, float):
        return "nan" if math.isnan(x) else f"{x:.6g}"
    return str(x)


def _dict_table(title: str, d: dict[str, Any]) -> Table:
    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column("key", style="bold")
    table.add_column("value")
    for k, v in d.items():
        if isinstance(v, dict):
            v = ", ".join(f"{kk}: {_fmt(vv)}" for kk, vv in v.items()) or "-"
        elif isinstance(v, (list, tuple)):
            v = "; ".join(_fmt(x) for x in v) or "-"
        table.add_row(str(k), _fmt(v))
    return table


# what the replay summary's numbers are, in the table (the JSON keeps the bare numbers)
_REPLAY_UNITS = {
    "time_to_convergence": "s after the first frame", "final_e_norm": "‖e‖ of the last valid frame",
    "final_qv_norm": "‖q̄_v‖ of the last valid frame", "seconds": "s this run took", "fps": "frames/s this run",
    "rotation_below_noise": "valid frames with q̄_v = 0", "desired_frame": "counted from 0",
}


def _replay_shown(data: dict[str, Any], n_warn: int) -> dict[str, Any]:
    """The replay summary as its table shows it: numbers with what they are, in the summary's
    order, the notes and the warnings' count last."""
    shown: dict[str, Any] = {}
    for k, v in data.items():
        if k in ("warnings", "notes"):
            continue
        unit = _REPLAY_UNITS.get(k)
        shown[k] = f"{_fmt(v)} ({unit})" if unit and v is not None else v
    if data.get("desired_frame") is None:
        shown["desired_frame"] = "- (the desired image is not a frame of this log)"
    shown["notes"] = data.get("notes")
    shown["warnings"] = f"{n_warn}, printed below" if n_warn else []
    return shown


def _out_alias(out: Optional[Path], alias: Optional[Path]) -> Optional[Path]:
    """-o/--out, or the older spelling --output (hidden, still accepted)."""
    if out is not None and alias is not None:
        raise UvsError("give -o/--out once (--output is the same option)")
    return out if out is not None else alias


def _jsonable(x: Any) -> Any:
    """JSON has no NaN or infinity: they become null (a reader's json.loads would choke)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def _print_json(data: Any) -> None:
    typer.echo(json.dumps(_jsonable(data), indent=2, default=str))


def _write_json(path: Path, data: Any) -> None:
    write_text(path, json.dumps(_jsonable(data), indent=2, default=str) + "\n")


# --------------------------------------------------------------------------------------- info


def _size(n: int | None) -> str:
    if n is None:
        return "-"
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n} B" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"


@app.command(short_help="Topics, types, counts, image sizes, duration of a log.")
@_errors
def info(
    log: Path = typer.Argument(..., metavar="LOG", help="A .mcap file, a ROS 1 .bag, or a ROS 2 bag directory."),
    as_json: bool = typer.Option(False, "--json", help="Print the information as JSON."),
) -> None:
    """Topics, message types, counts, image sizes and encodings, duration of LOG."""
    from uvs_cli.logs.info import log_info

    data = log_info(log)
    if not data.get("topics") and data.get("warnings"):
        # nothing could be read, and reading says why: that is the answer, as a bad input
        where = str(data.get("path", log))
        why = [w[len(where) + 2:] if w.startswith(where + ": ") else w for w in map(str, data["warnings"])]
        raise LogError(f"{where}: no message could be read: {'; '.join(why)}")
    if as_json:
        typer.echo(json.dumps(data, indent=2, default=str))
        return
    con = _console()
    dur = data.get("duration_s")
    con.print(f"[bold]{data.get('path', log)}[/bold]  {data.get('format')}, {_size(data.get('size_bytes'))}, "
              f"profile {data.get('profile') or '-'}, message encodings "
              f"{', '.join(data.get('message_encodings') or []) or '-'}")
    con.print(f"{data.get('start') or '-'} to {data.get('end') or '-'} (UTC), duration {_fmt(dur)} s")
    table = Table()
    cols = ("topic", "type", "message_encoding", "count", "frequency_hz", "width", "height", "encoding")
    titles = {"message_encoding": "msg enc", "frequency_hz": "Hz"}  # narrow: topic names stay whole
    for c in cols:
        table.add_column(titles.get(c, c), justify="right" if c in ("count", "frequency_hz", "width", "height") else "left")
    for t in data.get("topics", []):
        table.add_row(*(_fmt(t.get(c)) for c in cols))
    con.print(table)
    for w in data.get("warnings", []) or []:
        typer.echo(f"uvs: warning: {_one_line(w)}", err=True)


# ------------------------------------------------------------------------------------- replay


class OutFormat(str, Enum):
    mcap = "mcap"
    rosbag1 = "rosbag1"
    rosbag2 = "rosbag2"


class Compression(str, Enum):
    auto = "auto"
    zstd = "zstd"
    lz4 = "lz4"
    none = "none"


def _jobs(jobs: int | None) -> int:
    """-j capped at the core count, with a note on stderr when it was cut."""
    from uvs_cli.workers import capped_jobs

    n, note = capped_jobs(jobs)
    if note:
        typer.echo(f"uvs: note: {note}", err=True)
    return n


def _load_config(path: Path, allow_unsafe_gains: bool = False):  # -> Config
    from uvs_cli.config import load_config

    config = load_config(path, allow_unsafe_gains=allow_unsafe_gains)
    for c in config.gains.conditions:
        if not c.ok:
            typer.echo(
                f"uvs: warning: {config.path.name}: gains.rotation.{c.name} = {c.value:.6g} violates "
                f"(31) (needs > {c.lower_bound:.6g}); running anyway (--allow-unsafe-gains)",
                err=True,
            )
    return config


@app.command(short_help="Run the controller over a log; write OUT (MCAP, ROS 1 or ROS 2 bag).")
@_errors
def replay(
    log: Path = typer.Argument(..., metavar="LOG", help="A .mcap file, a ROS 1 .bag, or a ROS 2 bag directory."),
    config: Path = typer.Option(..., "-c", "--config", metavar="CONFIG", help="Configuration YAML (see docs/reference.md)."),
    out: Optional[str] = typer.Option(None, "-o", "--out", metavar="OUT", help="OUT.mcap (MCAP), OUT.bag (ROS 1 bag) or a folder OUT/ (ROS 2 bag, MCAP storage) [default: <LOG stem>.uvs.mcap beside LOG]."),
    out_format: Optional[OutFormat] = typer.Option(None, "--out-format", help="Output format, instead of the one OUT's name implies."),
    force: bool = typer.Option(False, "--force", help="Replace OUT if it exists."),
    jobs: Optional[int] = typer.Option(None, "-j", "--jobs", min=1, metavar="N", help="Worker processes for detection and measuring, each on one core, beside the main process, which reads, tracks a points, dots or faces target, writes and measures too: N + 1 cores at most [default and most: the number of cores]."),
    compression: Compression = typer.Option(Compression.auto, "--compression", help="MCAP chunk compression of OUT. auto: an intact MCAP's chunks are copied as they are (keeping their compression, none included) when a ChArUco target is tracked (a points, dots or faces target's log is copied message by message), the rest is zstd; zstd, lz4, none: every chunk written anew."),
    track: bool = typer.Option(True, "--track/--no-track", help="Carry corners from frame to frame and verify them, detecting only when a check fails and every 10 frames; --no-track detects every frame."),
    estimator: Optional[str] = typer.Option(None, "--estimator", metavar="E", help="R̄ estimator, overriding the config: best (the default: pinhole for a ChArUco rig, "
                                                    "plane_parallax for a points target), pinhole, rigid, refined, combined, "
                                                    "homography, naive, paper, or rigid/refined/paper_filtered."),
    calibration: Optional[str] = typer.Option(None, "--calibration", metavar="MODE", help="Where the camera matrix that measures R̄ comes from, overriding the config: causal (the default: learned from the desired image and the frames so far), whole-log (one estimate from the whole log, for every frame), per-frame (none: each frame measured alone)."),
    strict_bounds: bool = typer.Option(False, "--strict-bounds", help="Exit 1 when the camera estimate (or its 3σ box) leaves the config's bounds, where the gains' guarantee (31) does not hold for this camera."),
    summary_json: Optional[Path] = typer.Option(None, "--summary-json", metavar="FILE", help="Also write the run summary as JSON to this file (- for stdout, instead of the table)."),
    as_json: bool = typer.Option(False, "--json", help="Print the run summary as JSON instead of the table."),
    allow_unsafe_gains: bool = typer.Option(False, "--allow-unsafe-gains", help="Run even when explicit damping gains violate (31)."),
    min_valid: float = typer.Option(0.5, "--min-valid", min=0.0, max=1.0, metavar="F", help="Exit 1 when fewer than this share of the frames gave a valid measurement (OUT is still written)."),
) -> None:
    """The main job: detect → reconstruct → control for every frame of LOG; writes OUT.

    Exit 1 when fewer than --min-valid of the frames were valid (or none was): OUT is still
    written and the summary says why."""
    if not log.exists():    # the log first: a missing log is the first thing to fix
        raise LogError(f"{log}: no such file or directory")
    cfg = _load_config(config, allow_unsafe_gains)  # config errors next, before heavy imports
    _check_calibration(calibration)
    refuse_existing(None if summary_json == Path("-") else summary_json, force=force)
    from uvs_cli.replay.run import ReplayOptions, replay as run_replay

    if _FRESH_PROCESS:
        from uvs_cli.workers import allow_fork

        allow_fork()  # nothing has run OpenCV in this process: the workers may be forked

    opts = ReplayOptions(
        log=log, config=cfg, out=out, jobs=_jobs(jobs), compression=compression.value, estimator=estimator,
        force=force, out_format=out_format.value if out_format else None,
        min_valid=min_valid,
        track=None if track else False, calibration=calibration,
    )
    to_stdout = as_json or summary_json == Path("-")
    if sys.stdout.isatty() and not to_stdout:  # a bar in a pipe or a CI log would only be noise
        summary = _replay_with_progress(run_replay, opts)
    else:  # a line now and then instead, so that a long run in CI is seen to progress
        summary = run_replay(opts, on_progress=progress_lines(sys.stderr))
    data = summary.to_dict()
    if summary_json is not None and summary_json != Path("-"):
        _write_json(summary_json, data)
    if to_stdout:
        _print_json(data)
    else:  # the warnings follow on stderr, each on its line: the table only counts them
        # the verdict is among the summary's warnings, but printed as the run's own last line
        n_warn = sum(w != summary.verdict for w in data.get("warnings") or [])
        _console().print(_dict_table("uvs replay", _replay_shown(data, n_warn)))
    for w in data.get("warnings", []) or []:
        if w != summary.verdict:
            typer.echo(f"uvs: warning: {_one_line(w)}", err=True)
    if not summary.min_valid_ok:
        typer.echo(f"uvs: {summary.out}: {_one_line(summary.verdict)}", err=True)
        raise typer.Exit(EXIT_CHECK_FAILED)
    if strict_bounds and summary.outside_bounds:
        typer.echo(f"uvs: {summary.out}: --strict-bounds: the camera estimate leaves the config's bounds", err=True)
        raise typer.Exit(EXIT_CHECK_FAILED)


def _check_calibration(mode: Optional[str]) -> None:
    """--calibration: one of the config's choices (one line and exit 2 otherwise)."""
    from uvs_cli.config import CALIBRATION_MODES

    if mode is not None and mode not in CALIBRATION_MODES:
        raise UvsError(f"--calibration: must be one of {', '.join(CALIBRATION_MODES)}, got {mode!r}")


PROGRESS_EVERY_S = 10.0  # without a terminal: one progress line at most this often


def progress_lines(stream: Any, every_s: float = PROGRESS_EVERY_S,
                   clock: Callable[[], float] = time.monotonic) -> Callable[[int, int | None], None]:
    """An ``on_progress(done, total)`` that writes one line to ``stream`` when ``every_s``
    seconds have passed since the start or the last line: "uvs: replay: 1200 of 3600 frames
    (33 %), 40 s". A run shorter than that prints nothing."""
    start = last = clock()

    def on_progress(done: int, total: int | None) -> None:
        nonlocal last
        now = clock()
        if now - last < every_s:
            return
        last = now
        of = f" of {total} frames ({100 * done / total:.0f} %)" if total else " frames"
        stream.write(f"uvs: replay: {done}{of}, {now - start:.0f} s\n")
        stream.flush()

    return on_progress


def _replay_with_progress(run_replay: Callable[..., Any], opts: Any) -> Any:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("replay"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        console=_console(), transient=True,
    ) as progress:  # fmt: skip
        task = progress.add_task("replay", total=None)

        def on_progress(done: int, total: int | None) -> None:
            progress.update(task, completed=done, total=total)

        return run_replay(opts, on_progress=on_progress)


# --------------------------------------------------------------------------- calibrate-bounds


def _check_gain_option(name: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise UvsError(f"--{name}: must be > 0, got {value:g}")


def _conditions_table(title: str, gains: Any, conditions: list[Any]) -> Table:
    table = Table(title=title, title_justify="left")
    for c in ("gain", "value", "lower bound (31)", "formula", "ok"):
        table.add_column(c, justify="right" if c in ("value", "lower bound (31)") else "left")
    for c in conditions:
        table.add_row(
            c.name,
            f"{c.value:.10g}", f"{c.lower_bound:.10g}", c.formula,
            "[green]yes[/green]" if c.ok else "[bold red]NO[/bold red]",
        )  # fmt: skip
    return table


def _print_gain_report(source: Any, preconditioned: bool, bounds: Any, title: str,
                       gains: Any, conditions: list[Any]) -> Console:
    """The report both calibrate-bounds and --check print: the bounds used, (31) line by line, the gains."""
    con = _console()
    pre = ", of T·A with preconditioning" if preconditioned else ""
    con.print(f"bounds ({source}{pre}): {_bounds_line(bounds)}")
    con.print(_conditions_table(title, gains, conditions))
    for line in _gains_lines(gains):
        con.print(line)
    return con


def _gain_report(source: Any, preconditioned: bool, bounds: Any, gains: Any, conditions: list[Any],
                 **extra: Any) -> dict:
    """What --json prints for calibrate-bounds and --check: the same numbers as the tables."""
    return {
        "source": str(source), "preconditioned": bool(preconditioned),
        "bounds": {"a11": list(bounds.a11), "a22": list(bounds.a22), "a12_max": bounds.a12_max,
                   "a13_max": bounds.a13_max, "a23_max": bounds.a23_max},
        "conditions": [{"gain": c.name, "value": c.value, "lower_bound": c.lower_bound,
                        "formula": c.formula, "ok": bool(c.ok)} for c in conditions],
        "gains": {k: float(getattr(gains, k)) for k in ("k11", "k22", "k33", "k21", "k31", "k32", "k1", "k2", "k3")},
        **extra,
    }


def _gains_lines(g: Any) -> list[str]:
    return [
        f"k11 = {g.k11:.10g}, k22 = {g.k22:.10g}, k33 = {g.k33:.10g}",
        f"k1 = k11 + 2 = {g.k1:.10g}",
        f"k2 = k21 + k22 + 1 = {g.k2:.10g}",
        f"k3 = k31 + k32 + k33 = {g.k3:.10g}",
    ]


def _bounds_line(b: Any) -> str:
    return (
        f"a11 ∈ ({b.a11[0]:.10g}, {b.a11[1]:.10g}), a22 ∈ ({b.a22[0]:.10g}, {b.a22[1]:.10g}), "
        f"|a12| < {b.a12_max:.10g}, |a13| < {b.a13_max:.10g}, |a23| < {b.a23_max:.10g}"
    )


def _dots_one_plane(log: Path, topic: str, index: int, gray: Any, target: Path) -> str:
    """vision.one_plane's warning for a dots template of frame ``index`` (gray): its dots
    followed through frames spread over the log (vision.one_plane.from_frame)."""
    from uvs_cli.logs.choose import spread_grays
    from uvs_cli.logs.reader import open_log
    from uvs_cli.vision.detect import to_gray
    from uvs_cli.vision.one_plane import from_frame, note_one_plane

    with open_log(log) as reader:
        frames = [(k, to_gray(g)) for k, g in spread_grays(reader, topic, 60)]
    return note_one_plane(target, from_frame(frames, index, gray))


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def _write_gains_yaml(path: Path, gains: Any, source: Path, margin: float) -> None:
    import yaml

    doc = {
        "gains": {
            "rotation": {
                k: float(getattr(gains, k))
                for k in ("k11", "k22", "k33", "k21", "k31", "k32", "k1", "k2", "k3")
            }
        }
    }
    text = (
        f"# uvs calibrate-bounds {__version__}: damping gains = {margin:g} × their (31) lower bounds\n"
        f"# for the bounds of {source}. Merge into a config (k1, k2, k3 are derived, (30)).\n"
        + yaml.safe_dump(doc, sort_keys=False)
    )
    write_text(path, text)


@app.command("calibrate-bounds", short_help="Damping gains from the bounds of A, (31); --check.")
@_errors
def calibrate_bounds(
    bounds_file: Optional[Path] = typer.Argument(None, metavar="[BOUNDS.yaml]", help="YAML holding a `bounds:` mapping, as in a config."),
    config: Optional[Path] = typer.Option(None, "-c", "--config", metavar="CONFIG", help="Take bounds (and k11, k22, k33, margin) from this config instead; only its bounds and gains are read."),
    k11: Optional[float] = typer.Option(None, "--k11", metavar="K", help="kω11 [default: the config's, else 1]."),
    k22: Optional[float] = typer.Option(None, "--k22", metavar="K", help="kω22 [default: the config's, else 1]."),
    k33: Optional[float] = typer.Option(None, "--k33", metavar="K", help="kω33 [default: the config's, else 1]."),
    margin: Optional[float] = typer.Option(None, "--margin", metavar="M", help="Each damping gain = margin × its (31) lower bound, margin > 1 [default: the config's, else 1.1]."),
    output: Optional[Path] = typer.Option(None, "-o", "--out", metavar="GAINS.yaml", help="Write gains: {rotation: {k11, k22, k33, k21, k31, k32, k1, k2, k3}} here."),
    output_alias: Optional[Path] = typer.Option(None, "--output", hidden=True),
    force: bool = typer.Option(False, "--force", help="Replace GAINS.yaml if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the bounds, each (31) inequality and the gains as JSON."),
    check: Optional[Path] = typer.Option(None, "--check", metavar="CONFIG", help="Check the gains of CONFIG against (31) instead: exit 1 on a violation."),
) -> None:
    """Damping gains kω21, kω31, kω32 satisfying (31) for the bounds of Assumption 1, or, with --check, whether a config's gains do; every inequality is printed with its numbers."""
    from uvs_cli import config as cfgmod
    from uvs_cli.control.gains import check_gains, damping_gains_from_bounds

    output = _out_alias(output, output_alias)

    if check is not None:
        if output is not None or any(v is not None for v in (k11, k22, k33, margin)):
            raise UvsError("--check takes its gains from CONFIG: do not combine it with -o, --k11, --k22, --k33 or --margin")
        _check(check, bounds_file or config, cfgmod, as_json)
        return
    if (bounds_file is None) == (config is None):
        raise UvsError("give exactly one of BOUNDS.yaml or -c CONFIG (see uvs calibrate-bounds --help)")

    source = bounds_file if bounds_file is not None else config
    spec = None
    pre = None
    if config is not None:
        inputs = cfgmod.load_gain_inputs(config)
        bounds, spec, pre = cfgmod.effective_bounds(inputs), inputs.rotation, inputs.preconditioning
    else:
        bounds = cfgmod.load_bounds_file(bounds_file)
    defaults = cfgmod.DEFAULT_ROTATION
    k11 = k11 if k11 is not None else (spec.k11 if spec else defaults["k11"])
    k22 = k22 if k22 is not None else (spec.k22 if spec else defaults["k22"])
    k33 = k33 if k33 is not None else (spec.k33 if spec else defaults["k33"])
    if margin is None:
        margin = spec.margin if spec is not None and spec.margin is not None else defaults["margin"]
    for name, value in (("k11", k11), ("k22", k22), ("k33", k33)):
        _check_gain_option(name, value)
    if not (math.isfinite(margin) and margin > 1):
        raise UvsError(f"--margin: must be > 1, got {margin:g}")
    for path in (bounds_file, config):
        if output is not None and path is not None and _same_file(output, path):
            raise UvsError(f"{output}: -o would overwrite the input file")
    refuse_existing(output, force=force)

    gains = damping_gains_from_bounds(bounds, k11, k22, k33, margin=margin)
    conditions = check_gains(bounds, gains)
    if as_json:
        con = _console(stderr=True)  # stdout holds the JSON only
    else:
        con = _print_gain_report(source, bool(pre), bounds, f"(31) with margin {margin:g}", gains, conditions)
    bad = [c for c in conditions if not c.ok]
    if bad:
        c = bad[0]
        raise UvsError(
            f"{source}: bounds: the (31) lower bound of {c.name} is {c.lower_bound:.6g}, so margin × it "
            f"= {c.value:.6g} is not > it (a zero bound gives a zero gain); use non-zero bounds"
        )
    if output is not None:
        _write_gains_yaml(output, gains, source, margin)
        if not as_json:
            con.print(f"wrote {output}")
    if as_json:
        _print_json(_gain_report(source, bool(pre), bounds, gains, conditions, margin=margin,
                                 out=str(output) if output is not None else None))


def _check(check: Path, bounds_source: Path | None, cfgmod: Any, as_json: bool = False) -> None:
    """--check: the gains of CONFIG against (31) for its bounds (or those of BOUNDS/-c)."""
    from uvs_cli.control.gains import preconditioned_bounds

    inputs = cfgmod.load_gain_inputs(check)
    where = bounds_source or check
    bounds = cfgmod.load_gain_inputs(bounds_source).bounds if bounds_source else inputs.bounds
    if inputs.preconditioning is not None:
        bounds = preconditioned_bounds(bounds, inputs.preconditioning.matrix())
    spec = inputs.rotation or cfgmod.RotationSpec(
        k11=cfgmod.DEFAULT_ROTATION["k11"], k22=cfgmod.DEFAULT_ROTATION["k22"],
        k33=cfgmod.DEFAULT_ROTATION["k33"], margin=cfgmod.DEFAULT_ROTATION["margin"],
    )  # fmt: skip
    gains, conditions = cfgmod.resolve_rotation_gains(spec, bounds)
    how = "explicit k21, k31, k32" if spec.explicit else f"damping gains from margin {spec.margin:g}"
    bad = [c for c in conditions if not c.ok]
    if as_json:
        _print_json(_gain_report(where, inputs.preconditioning is not None, bounds, gains, conditions,
                                 check=str(check), gains_from=how, ok=not bad))
        if bad:
            raise typer.Exit(EXIT_CHECK_FAILED)
        return
    con = _print_gain_report(where, inputs.preconditioning is not None, bounds,
                             f"(31) for the gains of {check} ({how})", gains, conditions)
    bad = [c for c in conditions if not c.ok]
    if bad:
        con.print(
            f"[bold red]FAIL[/bold red]: {check}: "
            + "; ".join(
                f"gains.rotation.{c.name} = {c.value:.6g} violates (31), needs > {c.lower_bound:.6g}"
                for c in bad
            )
        )
        raise typer.Exit(EXIT_CHECK_FAILED)
    con.print(f"[green]ok[/green]: the gains of {check} satisfy (31)")


# ----------------------------------------------------------------------------------- simulate


class SimFormat(str, Enum):
    mcap = "mcap"
    rosbag1 = "rosbag1"
    rosbag2 = "rosbag2"


@app.command(short_help="Write a closed-loop synthetic log with ground truth.")
@_errors
def simulate(
    config: Path = typer.Option(..., "-c", "--config", metavar="CONFIG", help="Configuration YAML with a `simulation:` section."),
    out: str = typer.Option(..., "-o", "--out", metavar="LOG", help="The synthetic log to write: LOG.mcap, LOG.bag (ROS 1) or a folder LOG/ (ROS 2 bag, MCAP storage)."),
    fmt: Optional[SimFormat] = typer.Option(None, "--out-format", "--format", help="Log format of LOG [default: the one LOG's name implies]."),
    force: bool = typer.Option(False, "--force", help="Replace LOG if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON instead of the table."),
    seed: Optional[int] = typer.Option(None, "--seed", metavar="N", help="Random seed of the image noise [default: simulation.seed, else 0]."),
    compressed: bool = typer.Option(False, "--compressed", help="Write sensor_msgs/CompressedImage instead of raw images."),
    allow_unsafe_gains: bool = typer.Option(False, "--allow-unsafe-gains", help="Run even when explicit damping gains violate (31)."),
) -> None:
    """A closed-loop synthetic log: rendered images, the commands, and ground truth on /sim/camera_pose."""
    cfg = _load_config(config, allow_unsafe_gains)
    sim = cfg.require_simulation()
    from uvs_cli.sim.simulator import simulate as run_simulate

    if seed is None:
        seed = sim.seed if sim.seed is not None else 0
    from uvs_cli.logs.outputs import output_format

    fmt_name = output_format(out, fmt.value if fmt else None)
    summary = run_simulate(cfg, Path(out), fmt=fmt_name, seed=seed, compressed=compressed, force=force)
    data = summary.to_dict() if hasattr(summary, "to_dict") else dict(summary)
    if as_json:
        _print_json(data)
        return
    _console().print(_dict_table("uvs simulate", data))
    if cfg.topic and data.get("topic") and data["topic"] != cfg.topic:
        kind, other = (("compressed", "raw images (`uvs simulate` without --compressed)") if compressed
                       else ("raw", "compressed images (`uvs simulate --compressed`)"))
        typer.echo(
            f"uvs: note: {config.name}'s topic {cfg.topic} is for {other}; these are {kind} images, "
            f"so they are on {data['topic']}. To replay {out}, use a config with "
            f"`topic: {data['topic']}`, such as the one `uvs init {out}` writes",
            err=True,
        )


# ------------------------------------------------------------------------------ report, diff


@app.command(short_help="Plot the traces of an output to a PNG.")
@_errors
def report(
    out_mcap: Path = typer.Argument(..., metavar="OUT.mcap", help="An output of uvs replay (or uvs simulate)."),
    png: Optional[Path] = typer.Option(None, "-o", "--out", metavar="REPORT.png", help="The PNG to write (required)."),
    output_alias: Optional[Path] = typer.Option(None, "--output", hidden=True),
    force: bool = typer.Option(False, "--force", help="Replace REPORT.png if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print {\"out\": REPORT.png} as JSON."),
) -> None:
    """Plots of the traces of an output (needs the [plot] extra: matplotlib)."""
    from uvs_cli.report import make_report

    png = _out_alias(png, output_alias)
    if png is None:
        raise UvsError("report: missing option -o/--out REPORT.png (see uvs report -h)")
    if png.suffix.lower() not in REPORT_SUFFIXES:
        raise UvsError(f"{png}: unknown image suffix {png.suffix or '(none)'!r}: the report is written "
                       f"as {', '.join(sorted(REPORT_SUFFIXES))}")
    refuse_existing(png, force=force)

    make_report(out_mcap, png)
    if as_json:
        _print_json({"out": str(png), "input": str(out_mcap)})
        return
    _console().print(f"wrote {png}")


@app.command(short_help="Compare the derived channels of two outputs.")
@_errors
def diff(
    a: Path = typer.Argument(..., metavar="A.mcap"),
    b: Path = typer.Argument(..., metavar="B.mcap"),
    tolerances: Optional[Path] = typer.Option(None, "--tolerances", metavar="FILE.yaml", help="Per-field tolerances overriding the defaults (docs/golden-ci.md)."),
    json_out: bool = typer.Option(False, "--json", help="The report as JSON on stdout."),
    rtol: Optional[float] = typer.Option(None, "--rtol", metavar="R", help="Instead of the per-field tolerances: one relative tolerance for every number."),
    atol: Optional[float] = typer.Option(None, "--atol", metavar="A", help="Instead of the per-field tolerances: one absolute tolerance for every number."),
) -> None:
    """Compare the derived channels (/uvs/*) of two outputs with physical per-field tolerances;
    list every differing field (messages, largest difference, frame and time): exit 1 on a
    difference, 2 when a file is not a uvs output."""
    from uvs_cli.diff import diff_outputs

    if (rtol is not None and not rtol >= 0) or (atol is not None and not atol >= 0):
        raise UvsError(f"--rtol/--atol: must be >= 0, got {rtol}, {atol}")
    if tolerances is not None and (rtol is not None or atol is not None):
        raise UvsError("--tolerances and --rtol/--atol: give one or the other")
    if rtol is not None or atol is not None:
        result = diff_outputs(a, b, rtol=rtol or 0.0, atol=atol or 0.0)
    else:
        result = diff_outputs(a, b, tolerances)
    typer.echo(result.to_json() if json_out else result.message)
    if not result.equal:
        raise typer.Exit(EXIT_CHECK_FAILED)


@app.command(short_help="Compare the uncalibrated controller with calibrated baselines under calibration error.")
@_errors
def compare(
    config: Path = typer.Option(..., "-c", "--config", metavar="COMPARE.yaml", help="Study configuration (e.g. fixtures/compare/study.yaml)."),
    out: Path = typer.Option(Path("results"), "-o", "--out", metavar="DIR", help="Writes runs.csv, summary.md, final_error.png, trajectories.png."),
    jobs: Optional[int] = typer.Option(None, "-j", "--jobs", min=1, metavar="N", help="Worker processes, one run each [default and most: the number of cores]."),
    force: bool = typer.Option(False, "--force", help="Replace the results already in DIR."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON instead of the table."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", metavar="ADDRESS", help="Run the closed loops on the Dask cluster at tcp://HOST:PORT ('local': a LocalCluster of -j workers); the same results. Needs the [cluster] extra."),
) -> None:
    """One closed-loop simulation per (controller, calibration error, start, seed); CSV, table and plots."""
    from uvs_cli.compare.command import compare_command

    # on a cluster, -j is only for a 'local' one, and absent means the cluster's own workers
    n_jobs = _jobs(jobs) if jobs is not None or scheduler is None else None
    raise typer.Exit(compare_command(config, out, n_jobs, force=force,
                                     as_json=as_json, scheduler=scheduler))


# -------------------------------------------------------------------------------------- batch


@app.command(short_help="Replay many logs (locally or on a Dask cluster); batch.csv/json; --golden.")
@_errors
def batch(
    logs: list[str] = typer.Argument(..., metavar="LOG...", help="Logs, quoted globs ('corpus/**/*.mcap'), @list.txt (one a line), or fsspec URLs."),
    config: Path = typer.Option(..., "-c", "--config", metavar="CONFIG", help="Configuration YAML, the same for every log."),
    out_dir: Path = typer.Option(..., "-o", "--out-dir", metavar="OUT_DIR", help="Folder for every <LOG stem>.uvs.mcap, batch.csv and batch.json."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", metavar="ADDRESS", help="Run the tasks on the Dask cluster at tcp://HOST:PORT ('local': a LocalCluster here) [default: this machine's process pool]. Needs the [cluster] extra."),
    jobs: Optional[int] = typer.Option(None, "-j", "--jobs", min=1, metavar="N", help="Logs replayed at once on this machine [default: CPU count]."),
    golden: Optional[Path] = typer.Option(None, "--golden", metavar="DIR", help="Compare each output with its golden file in DIR (same name, or <stem>.golden.mcap), by the uvs diff rules; a difference or a missing golden file exits 1."),
    min_valid: float = typer.Option(0.5, "--min-valid", metavar="F", help="A log with fewer valid frames than this share exits 1 (its OUT is still written)."),
    retries: int = typer.Option(2, "--retries", min=0, metavar="N", help="Tries more for a log whose worker died or crashed (a bad log is not retried)."),
    force: bool = typer.Option(False, "--force", help="Replace outputs (and batch.csv/json) that exist in OUT_DIR."),
    compression: Compression = typer.Option(Compression.zstd, "--compression", help="MCAP chunk compression of each OUT (auto: as replay's auto)."),
    estimator: Optional[str] = typer.Option(None, "--estimator", metavar="E", help="R̄ estimator, overriding the config."),
    calibration: Optional[str] = typer.Option(None, "--calibration", metavar="MODE", help="causal, whole-log or per-frame, overriding the config (as uvs replay)."),
    allow_unsafe_gains: bool = typer.Option(False, "--allow-unsafe-gains", help="Run even when explicit damping gains violate (31)."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary (batch.json) on stdout instead of the table."),
) -> None:
    """Replay every LOG with CONFIG, one task per log, into OUT_DIR; a log that fails never stops the others. Exit 0 when every log is ok; 1 when any failed, fell below --min-valid, or differs from its golden file; 2 for bad usage."""
    _load_config(config, allow_unsafe_gains)  # config errors first, once, before any task
    _check_calibration(calibration)
    from uvs_cli.batch.command import BatchOptions, run_batch

    opts = BatchOptions(logs=list(logs), config=config, out_dir=out_dir, scheduler=scheduler, jobs=jobs,
                        golden=golden, min_valid=min_valid, retries=retries, force=force,
                        allow_unsafe_gains=allow_unsafe_gains, compression=compression.value,
                        estimator=estimator, calibration=calibration)
    note = lambda text: typer.echo(f"uvs: {_one_line(text)}", err=True)  # noqa: E731
    if sys.stderr.isatty():
        outcome = _batch_with_progress(run_batch, opts, note)
    else:
        outcome = run_batch(opts, on_progress=_batch_lines(), on_note=note)
    if as_json:
        typer.echo(json.dumps(outcome.summary, indent=2, default=str))
    else:
        _print_batch(outcome)
    raise typer.Exit(outcome.exit_code)


def _batch_lines() -> Callable[..., None]:
    """Off a terminal (CI logs): one line per finished log on stderr, with the time left."""
    import time

    from uvs_cli.batch.command import eta_s

    t0 = time.perf_counter()

    def on_progress(done: int, total: int, res: Any) -> None:
        left = eta_s(done, total, time.perf_counter() - t0)
        what = (res.error or res.golden_diff) if res.status not in ("ok", "below_min_valid") \
            else f"{res.valid}/{res.frames} valid"
        typer.echo(f"uvs batch: {done}/{total} done, ~{_fmt_s(left)} left: {res.log}: {res.status}"
                   f" ({_one_line(what)})", err=True)

    return on_progress


def _fmt_s(s: float | None) -> str:
    if s is None:
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def _batch_with_progress(run_batch: Callable[..., Any], opts: Any, note: Callable[[str], None]) -> Any:
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                               TimeElapsedColumn, TimeRemainingColumn)

    with Progress(
        TextColumn("batch"), BarColumn(), MofNCompleteColumn(), TextColumn("logs"),
        TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(), TextColumn("{task.description}"),
        console=_console(stderr=True), transient=True,
    ) as progress:  # fmt: skip
        task = progress.add_task("", total=None)

        def on_progress(done: int, total: int, res: Any) -> None:
            bad = "" if res.status == "ok" else f"last: {res.log} {res.status}"
            progress.update(task, completed=done, total=total, description=bad)

        return run_batch(opts, on_progress=on_progress, on_note=note)


def _print_batch(outcome: Any) -> None:
    con = _console()
    table = Table(title=f"uvs batch ({outcome.engine}, {outcome.seconds:.1f} s)", title_justify="left")
    for c in ("log", "status", "frames", "valid", "converged", "seconds", "tries"):
        table.add_column(c, justify="left" if c in ("log", "status", "converged") else "right",
                         overflow="fold" if c == "log" else "ellipsis")
    for r in outcome.results:
        table.add_row(r.log, r.status if r.status == "ok" else f"[bold red]{r.status}[/bold red]",
                      _fmt(r.frames), _fmt(r.valid), _fmt(None if r.converged is None else ("yes" if r.converged else "no")),
                      f"{r.seconds:.1f}", str(r.attempts))
    con.print(table)
    for r in outcome.results:  # whole, unwrapped: what a CI log reader greps for
        if r.status != "ok":
            detail = _one_line(r.error or r.golden_diff or f"{r.valid}/{r.frames} frames valid, below --min-valid")
            if r.status == "below_min_valid":
                detail = f"{r.valid}/{r.frames} frames valid, below --min-valid"
            line = f"{r.status}: {detail}" if detail.startswith(r.log) else f"{r.status}: {r.log}: {detail}"
            con.print(line, markup=False, highlight=False)
    counts = ", ".join(f"{n} {k}" for k, n in outcome.summary["counts"].items())
    n = len(outcome.results)
    con.print(f"{n} log{'s' if n != 1 else ''}: {counts}; wrote {outcome.summary['out_dir']}/batch.csv, batch.json")


# ----------------------------------------------------------------------------------- annotate


@app.command(short_help="Start a points, dots or faces target from one frame (proposed or clicked).")
@_errors
def annotate(
    log: Path = typer.Argument(..., metavar="LOG", help="A .mcap file, a ROS 1 .bag, or a ROS 2 bag directory."),
    frame: str = typer.Option("first", "--frame", metavar="first|last|SECONDS", help="The frame: first, last, or the first at or after SECONDS from the log start."),
    out: Path = typer.Option(..., "-o", "--out", metavar="TARGET.yaml", help="Target YAML to write; the numbered points are drawn on TARGET.png beside it."),
    topic: Optional[str] = typer.Option(None, "--topic", help="Image topic [default: the camera stream, guessed and explained]."),
    kind: str = typer.Option("points", "--kind", metavar="points|dots|faces", help="What to propose: corners (kind: points), dots, blobs found to a fraction of a pixel (kind: dots), or faces, four corners of each flat side of the object (kind: faces; you fill in their sizes)."),
    max_corners: int = typer.Option(40, "--max-corners", min=1, metavar="N", help="How many corners (or dots) to propose."),
    max_faces: int = typer.Option(3, "--max-faces", min=1, metavar="N", help="How many faces to propose (--kind faces)."),
    polarity: Optional[str] = typer.Option(None, "--polarity", metavar="dark|bright", help="Dots darker or brighter than the ground around them (--kind dots) [default: the one giving more dots of one size; with --points, the one finding more of the clicks]."),
    roi: Optional[str] = typer.Option(None, "--roi", metavar="X,Y,W,H", help="Propose only inside this region (pixels); the ones nearest its centre are kept."),
    points: Optional[Path] = typer.Option(None, "--points", metavar="POINTS.csv", help="Name your own points instead: rows name,u,v (pixels, e.g. read off any image viewer); each is refined to the corner (or dot) nearby."),
    force: bool = typer.Option(False, "--force", help="Replace TARGET.yaml and TARGET.png if they exist."),
    as_json: bool = typer.Option(False, "--json", help="Print the files written, the points and the frame as JSON."),
) -> None:
    """Write a starting target (kind: points, dots or faces, from one frame) and a PNG with
    the points numbered and a legend; fill in what the YAML's comments say is missing."""
    from uvs_cli.logs.choose import guess_image_topic, pick_frame
    from uvs_cli.logs.reader import open_log
    from uvs_cli.vision.detect import to_gray
    from uvs_cli.vision.annotate import annotate as run_annotate
    from uvs_cli.vision.annotate_kinds import SIZE_NOTE, annotate_dots, annotate_faces

    if kind not in ("points", "dots", "faces"):
        raise UvsError(f"--kind: must be points, dots or faces, got {kind!r}")
    if polarity not in (None, "dark", "bright"):
        raise UvsError(f"--polarity: must be dark or bright, got {polarity!r}")
    if kind == "faces" and points is not None:
        raise UvsError("--points: names corners or dots; a face's four corners are proposed (--kind faces)")
    # the input itself is refused below, with the message that says so
    refuse_existing(*(p for p in (out, Path(out).with_suffix(".png")) if not _same_file(p, log)), force=force)
    with open_log(log) as reader:
        choice = guess_image_topic(reader, topic)
        picked = pick_frame(reader, choice.topic, frame, gray=True)
    label = frame if frame in ("first", "last") else f"{picked.seconds:.3f} s"
    gray = to_gray(picked.image)
    plane = ""
    if kind == "dots":
        res = annotate_dots(gray, out, frame_seconds=picked.seconds, frame_label=label, max_dots=max_corners,
                            roi=roi, polarity=polarity, points_csv=points, source=str(log))
        plane = _dots_one_plane(log, choice.topic, picked.index, gray, res.yaml)
    elif kind == "faces":
        res = annotate_faces(gray, out, frame_seconds=picked.seconds, frame_label=label, max_faces=max_faces,
                             roi=roi, source=str(log))
    else:
        res = run_annotate(gray, out, frame_seconds=picked.seconds, frame_label=label,
                           max_corners=max_corners, roi=roi, points_csv=points, source=str(log))
    if res.hint:
        typer.echo(f"uvs: hint: {res.hint}", err=True)
    if plane:
        typer.echo(f"uvs: warning: {plane} (add them with --points)", err=True)
    if as_json:
        _print_json({"out": str(res.yaml), "png": str(res.png), "kind": kind, "points": res.n_points,
                     "not_refined": res.n_failed, "topic": choice.topic,
                     "topic_reason": None if topic is not None else choice.reason,
                     "frame_index": picked.index, "frame_seconds": picked.seconds})
        return
    con = _console()
    if topic is None:
        con.print(f"topic {choice.topic}: {choice.reason}")
    failed = f", {res.n_failed} not refined (marked in the YAML)" if res.n_failed else ""
    what = {"points": "points", "dots": "dots", "faces": "faces"}[kind]
    con.print(f"wrote {res.yaml} ({res.n_points} {what}{failed}, frame {picked.index} at "
              f"{picked.seconds:.3f} s of {choice.topic}) and {res.png}")
    if kind == "faces":
        con.print(f"then {SIZE_NOTE} in {res.yaml}: it does not load until they are there")


# --------------------------------------------------------------------------------------- init


@app.command(short_help="A starting config (and target) from a log, every guess explained.")
@_errors
def init(
    log: Path = typer.Argument(..., metavar="LOG", help="A .mcap file, a ROS 1 .bag, or a ROS 2 bag directory."),
    out: Path = typer.Option(Path("uvs.yaml"), "-o", "--out", metavar="CONFIG", help="The config to write; the target goes beside it as <CONFIG stem>.target.yaml."),
    topic: Optional[str] = typer.Option(None, "--topic", help="Image topic [default: the camera stream, guessed and explained]."),
    desired: str = typer.Option("last", "--desired", metavar="D", help="The desired image: first, last, seconds, an image file or a topic."),
    target: Optional[Path] = typer.Option(None, "--target", metavar="TARGET.yaml", help="Use this target instead of recognising one."),
    margin: float = typer.Option(0.2, "--margin", metavar="M", help="Bounds of A are camera_info's K ± this fraction."),
    roi: Optional[str] = typer.Option(None, "--roi", metavar="X,Y,W,H", help="Where the object is in the first frame (pixels), when no ChArUco rig is found [default: what stays nearest the image centre over the log]."),
    force: bool = typer.Option(False, "--force", help="Replace CONFIG and its target if they exist."),
    as_json: bool = typer.Option(False, "--json", help="Print the guesses and the files written as JSON."),
) -> None:
    """Guess the camera topic, the bounds of A (from camera_info when there is one), the desired
    image and the target (a ChArUco rig, else a points template to complete), print every guess
    with its reason, and write CONFIG for `uvs replay LOG -c CONFIG`."""
    from uvs_cli.init_config import init_config

    res = init_config(log, out, topic=topic, desired=desired, target=target, margin=margin, force=force,
                      roi=roi)
    if as_json:
        typer.echo(json.dumps({"config": str(res.config), "target": str(res.target), "topic": res.topic,
                               "guesses": [{"guess": w, "reason": r} for w, r in res.guesses],
                               "missing": res.missing, "warnings": res.warnings}, indent=2))
        return
    con = _console()
    for what, why in res.guesses:
        con.print(f"[bold]{what}[/bold]\n  {why}", highlight=False)
    con.print(f"wrote {res.config}" + ("" if target is not None else f" and {res.target}"))
    if res.missing:
        con.print(f"[bold]still missing[/bold]: {res.missing}", highlight=False)
        con.print(f"then: uvs replay {log} -c {res.config}")
    else:
        con.print(f"next: uvs replay {log} -c {res.config}")
    for w in res.warnings:
        typer.echo(f"uvs: warning: {_one_line(w)}", err=True)


# ---------------------------------------------------------------------------------------- rig

rig_app = typer.Typer(help="The ChArUco rig of a target file.", no_args_is_help=True, rich_markup_mode=None)
app.add_typer(rig_app, name="rig", short_help="The ChArUco rig of a target: print it at true scale.")


@rig_app.command("print", short_help="Printable boards at true scale (PDF or PNG).")
@_errors
def rig_print(
    target: Path = typer.Argument(..., metavar="TARGET", help="A ChArUco target YAML."),
    out: Path = typer.Option(..., "-o", "--out", metavar="RIG.pdf|RIG.png", help="A PDF (one page per board; needs the plot extra) or PNG (one file per board)."),
    dpi: float = typer.Option(300.0, "--dpi", metavar="DPI", help="Resolution of the drawing."),
    force: bool = typer.Option(False, "--force", help="Replace the files if they exist."),
    as_json: bool = typer.Option(False, "--json", help="Print the files written and their sizes as JSON."),
) -> None:
    """Every board of TARGET at true scale, with the sizes to measure after printing."""
    from uvs_cli.vision.rig_print import output_paths, print_rig
    from uvs_cli.vision.target import load_target

    rig = load_target(target)
    refuse_existing(*output_paths(rig, out), force=force)
    boards = print_rig(rig, out, dpi)
    if as_json:
        typer.echo(json.dumps([{"board": b.name, "path": str(b.path), "page_mm": [round(b.width_mm, 2), round(b.height_mm, 2)],
                                "measure": list(b.lines)} for b in boards], indent=2))
        return
    con = _console()
    for b in boards:
        con.print(f"wrote {b.path}: board {b.name}, page {b.width_mm:.1f} x {b.height_mm:.1f} mm "
                  "(print at 100 %, not fit to page)", highlight=False)
        for line in b.lines[1:]:
            con.print(f"  {line}", highlight=False)


def run() -> None:
    """The `uvs` console script. SIGTERM is handled as Ctrl-C is (exit 143). After either (the
    work already cleaned up) it leaves with os._exit: a normal interpreter exit joins the worker
    pool's threads, which a worker terminated mid-result can wedge forever."""
    import signal

    global _FRESH_PROCESS
    _FRESH_PROCESS = True
    signal.signal(signal.SIGTERM, _on_sigterm)
    # --debug is the command's, but users type it after the subcommand too (`uvs replay ...
    # --debug`), where the parser would refuse it: it is taken wherever it stands
    if "--debug" in sys.argv[2:]:
        sys.argv = [sys.argv[0], "--debug"] + [a for a in sys.argv[1:] if a != "--debug"]
    try:
        raise SystemExit(_invoke())
    except SystemExit as exc:
        if exc.code in (EXIT_INTERRUPTED, EXIT_TERMINATED):
            from uvs_cli.workers import release_semaphores

            release_semaphores()
            if _SIGTERM_SEEN and exc.code == EXIT_INTERRUPTED:
                print("uvs: terminated", file=sys.stderr)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(EXIT_TERMINATED if _SIGTERM_SEEN else exc.code)
        raise
