"""`uvs replay`: the main job, with its progress and its summary as printed."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional

import typer

from uvs_cli.commands.format import (Compression, LogFormat, config_with_warnings, dict_table, fmt, jobs_option,
                                     print_json, write_json)
from uvs_cli.commands.shell import EXIT_CHECK_FAILED, app, console, errors, fresh_process, one_line
from uvs_cli.errors import LogError, UvsError
from uvs_cli.files import refuse_existing


# what the replay summary's numbers are, in the table (the JSON keeps the bare numbers)
_REPLAY_UNITS = {
    "time_to_convergence": "s after the first frame",
    "final_e_norm": "‖e‖ of the last valid frame; e = (u − u*, v − v*, −ln α): pixels and ln α",
    "final_qv_norm": "‖q̄_v‖ of the last valid frame", "seconds": "s this run took", "fps": "frames/s this run",
    "rotation_below_noise": "valid frames with q̄_v = 0", "desired_frame": "counted from 0",
}


def _replay_shown(data: dict[str, Any], n_warn: int) -> dict[str, Any]:
    """The replay summary as its table shows it: numbers with what they are, in the summary's
    order, the notes and the warnings' count last."""
    shown: dict[str, Any] = {}
    for k, v in data.items():
        if k in ("warnings", "notes") or (k == "input_damaged" and not v):
            continue
        if k == "input_damaged":
            shown[k] = "yes: damage cost messages of the log (the warnings say where); the run covers what was read"
            continue
        unit = _REPLAY_UNITS.get(k)
        if unit and k in ("final_e_norm", "final_qv_norm") and data.get("desired_frame") is not None:
            # the desired image, a frame of the log, is at the goal trivially: left out of both
            unit = unit.replace("the last valid frame", "the last valid frame other than the desired one")
        if k == "final_qv_norm" and v == 0.0 and unit:
            # exactly 0: that frame's rotation was below R̄'s noise level, not at the goal
            unit += ": 0 means its rotation was below the noise level of R̄, not that it is at the goal"
        shown[k] = f"{fmt(v)} ({unit})" if unit and v is not None else v
    if data.get("desired_frame") is None:
        shown["desired_frame"] = "- (the desired image is not a frame of this log)"
    shown["notes"] = data.get("notes")
    shown["warnings"] = f"{n_warn}, printed below" if n_warn else []
    return shown


@app.command(short_help="Run the controller over a log; write OUT (MCAP, ROS 1 or ROS 2 bag).")
@errors
def replay(
    log: Path = typer.Argument(..., metavar="LOG", help="A .mcap file, a ROS 1 .bag, or a ROS 2 bag directory."),
    config: Path = typer.Option(..., "-c", "--config", metavar="CONFIG", help="Configuration YAML (see docs/reference.md)."),
    out: Optional[str] = typer.Option(None, "-o", "--out", metavar="OUT", help="OUT.mcap (MCAP), OUT.bag (ROS 1 bag) or a folder OUT/ (ROS 2 bag, MCAP storage) [default: <LOG stem>.uvs.mcap beside LOG]."),
    out_format: Optional[LogFormat] = typer.Option(None, "--out-format", help="Output format, instead of the one OUT's name implies."),
    force: bool = typer.Option(False, "--force", help="Replace OUT if it exists."),
    jobs: Optional[int] = typer.Option(None, "-j", "--jobs", min=1, metavar="N", help="Worker processes for tracking and measuring, one core each. The main process works beside them (it reads, writes, runs the camera estimate and the controller, and tracks a points, dots or faces target), so up to N + 1 cores are busy. Default: one per core; more are cut to that."),
    topic: Optional[str] = typer.Option(None, "--topic", metavar="TOPIC", help="The image topic, instead of the config's `topic:` key (needed when the log has several image topics and the config names none)."),
    compression: Compression = typer.Option(Compression.auto, "--compression", help="MCAP chunk compression of OUT. auto: an intact MCAP's chunks are copied as they are (keeping their compression, none included) when a ChArUco target is tracked (a points, dots or faces target's log is copied message by message), the rest is zstd; zstd, lz4, none: every chunk written anew."),
    track: bool = typer.Option(True, "--track/--no-track", help="Carry corners from frame to frame and verify them, detecting only when a check fails and every 20 frames (the first time after 10); --no-track detects every frame."),
    estimator: Optional[str] = typer.Option(None, "--estimator", metavar="E", help="R̄ estimator, overriding the config: best (the default: pinhole for a ChArUco rig, "
                                                    "plane_parallax for a points target), pinhole, rigid, refined, combined, "
                                                    "homography, naive, paper, or rigid/refined/paper_filtered. Under the default causal calibration it "
                                                    "measures the frames before the camera estimate is determined, and the estimate the rest: "
                                                    "with --calibration per-frame, or for a points target, it measures every frame."),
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
    cfg = config_with_warnings(config, allow_unsafe_gains)  # config errors next, before heavy imports
    check_calibration(calibration)
    refuse_existing(None if summary_json == Path("-") else summary_json, force=force)
    from uvs_cli.replay.run import ReplayOptions, replay as run_replay

    if fresh_process():
        from uvs_cli.workers import allow_fork

        allow_fork()  # nothing has run OpenCV in this process: the workers may be forked

    opts = ReplayOptions(
        log=log, config=cfg, out=out, jobs=jobs_option(jobs), compression=compression.value, estimator=estimator,
        force=force, out_format=out_format.value if out_format else None,
        min_valid=min_valid,
        track=None if track else False, calibration=calibration, topic=topic, strict_bounds=strict_bounds,
    )
    to_stdout = as_json or summary_json == Path("-")
    if sys.stdout.isatty() and not to_stdout:  # a bar in a pipe or a CI log would only be noise
        summary = _replay_with_progress(run_replay, opts)
    else:  # a line now and then instead, so that a long run in CI is seen to progress
        summary = run_replay(opts, on_progress=_warming_summary(progress_lines(sys.stderr)))
    data = summary.to_dict()
    if summary_json is not None and summary_json != Path("-"):
        write_json(summary_json, data)
    if to_stdout:
        print_json(data)
    else:  # the warnings follow on stderr, each on its line: the table only counts them
        # the verdict is among the summary's warnings, but printed as the run's own last line
        n_warn = sum(w != summary.verdict for w in data.get("warnings") or [])
        console().print(dict_table("uvs replay", _replay_shown(data, n_warn)))
    for w in data.get("warnings", []) or []:
        if w != summary.verdict:
            typer.echo(f"uvs: warning: {one_line(w)}", err=True)
    if summary.verdict != "ok":     # --min-valid's, or --strict-bounds'
        typer.echo(f"uvs: {summary.out}: {one_line(summary.verdict)}", err=True)
        raise typer.Exit(EXIT_CHECK_FAILED)


def check_calibration(mode: Optional[str]) -> None:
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


def _warming_summary(on_progress: Callable[[int, int | None], None]) -> Callable[[int, int | None], None]:
    """``on_progress`` that, on the first frame, renders a summary table in a thread of its own,
    to nowhere: rich's table and console modules are then imported while the replay runs
    (0.02-0.03 s that the printed summary would add to the end of the run). Not before the
    first frame: the workers are forked once this process has found the desired image, and
    fork only while no other thread runs."""
    started = False

    def warm() -> None:
        import io

        from rich.console import Console

        Console(file=io.StringIO(), width=100).print(dict_table("uvs replay", {"frames": 1, "notes": "-"}))

    def progress(done: int, total: int | None) -> None:
        nonlocal started
        if not started:
            started = True
            import threading

            threading.Thread(target=warm, name="uvs-summary-warm-up", daemon=True).start()
        on_progress(done, total)

    return progress


def _replay_with_progress(run_replay: Callable[..., Any], opts: Any) -> Any:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("replay"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        console=console(), transient=True,
    ) as progress:  # fmt: skip
        task = progress.add_task("replay", total=None)

        def on_progress(done: int, total: int | None) -> None:
            progress.update(task, completed=done, total=total)

        return run_replay(opts, on_progress=on_progress)
