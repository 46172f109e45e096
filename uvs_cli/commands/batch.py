"""`uvs batch`: many logs, on this machine or a Dask cluster, with a line or a bar per log."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Callable, Optional

import typer

from uvs_cli.commands.format import Compression, config_with_warnings, fmt
from uvs_cli.commands.replay import check_calibration
from uvs_cli.commands.shell import app, console, errors, one_line


@app.command(short_help="Replay many logs (locally or on a Dask cluster); batch.csv/json; --golden.")
@errors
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
    topic: Optional[str] = typer.Option(None, "--topic", metavar="TOPIC", help="The image topic of every log, overriding the config's topic:."),
    calibration: Optional[str] = typer.Option(None, "--calibration", metavar="MODE", help="causal, whole-log or per-frame, overriding the config (as uvs replay)."),
    allow_unsafe_gains: bool = typer.Option(False, "--allow-unsafe-gains", help="Run even when explicit damping gains violate (31)."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary (batch.json) on stdout instead of the table."),
) -> None:
    """Replay every LOG with CONFIG, one task per log, into OUT_DIR; a log that fails never stops the others. Exit 0 when every log is ok; 1 when any failed, fell below --min-valid, differs from its golden file or has none (no_golden), or lost messages to damage (damaged_input); 2 for bad usage; 3 when a worker or the Dask scheduler was lost."""
    config_with_warnings(config, allow_unsafe_gains)  # config errors first, once, before any task
    check_calibration(calibration)
    from uvs_cli.batch.command import BatchOptions, run_batch

    opts = BatchOptions(logs=list(logs), config=config, out_dir=out_dir, scheduler=scheduler, jobs=jobs,
                        golden=golden, min_valid=min_valid, retries=retries, force=force,
                        allow_unsafe_gains=allow_unsafe_gains, compression=compression.value,
                        estimator=estimator, calibration=calibration, topic=topic)
    note = lambda text: typer.echo(f"uvs: {one_line(text)}", err=True)  # noqa: E731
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
        what = (res.error or res.golden_diff) if res.status not in ("ok", "below_min_valid", "damaged_input") \
            else f"{res.valid}/{res.frames} valid" + (", of a damaged log" if res.status == "damaged_input" else "")
        typer.echo(f"uvs batch: {done}/{total} done, ~{_fmt_s(left)} left: {res.log}: {res.status}"
                   f" ({one_line(what)})", err=True)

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
        console=console(stderr=True), transient=True,
    ) as progress:  # fmt: skip
        task = progress.add_task("", total=None)

        def on_progress(done: int, total: int, res: Any) -> None:
            bad = "" if res.status == "ok" else f"last: {res.log} {res.status}"
            progress.update(task, completed=done, total=total, description=bad)

        return run_batch(opts, on_progress=on_progress, on_note=note)


def _print_batch(outcome: Any) -> None:
    con = console()
    from rich.table import Table

    table = Table(title=f"uvs batch ({outcome.engine}, {outcome.seconds:.1f} s)", title_justify="left")
    for c in ("log", "status", "frames", "valid", "converged", "seconds", "tries"):
        table.add_column(c, justify="left" if c in ("log", "status", "converged") else "right",
                         overflow="fold" if c == "log" else "ellipsis")
    for r in outcome.results:
        table.add_row(r.log, r.status if r.status == "ok" else f"[bold red]{r.status}[/bold red]",
                      fmt(r.frames), fmt(r.valid), fmt(None if r.converged is None else ("yes" if r.converged else "no")),
                      f"{r.seconds:.1f}", str(r.attempts))
    con.print(table)
    for r in outcome.results:  # whole, unwrapped: what a CI log reader greps for
        if r.status != "ok":
            detail = one_line(r.error or r.golden_diff or f"{r.valid}/{r.frames} frames valid, below --min-valid")
            if r.status == "below_min_valid":
                detail = (f"{r.valid}/{r.frames} frames valid, below --min-valid" if r.frames
                          else "no frame could be read on the image topic" + _said(r.warnings))
            elif r.status == "damaged_input":
                detail = _damage(r.warnings, r.log)
            detail = _as_given(_without_name(detail, r.log), r.log)
            line = f"{r.status}: {detail}" if detail.startswith(r.log) else f"{r.status}: {r.log}: {detail}"
            con.print(line, markup=False, highlight=False)
    counts = ", ".join(f"{n} {k}" for k, n in outcome.summary["counts"].items())
    n = len(outcome.results)
    con.print(f"{n} log{'s' if n != 1 else ''}: {counts}; wrote {outcome.summary['out_dir']}/batch.csv, batch.json")


def _without_name(detail: str, log: str) -> str:
    """``detail`` without a leading "<the log's file, as the worker had it>: " (the line names
    the log as given, once)."""
    name, sep, rest = detail.partition(": ")
    return rest if sep and Path(name).name == Path(log).name and name != log else detail


def _said(warnings: list[str]) -> str:
    """The first of a log's warnings, to say why nothing could be read ("" without one)."""
    return f" ({one_line(warnings[0])})" if warnings else ""


def _damage(warnings: list[str], log: str) -> str:
    """What damage cost a log, from its replay's warnings (the reader's words, without the
    file's name as the worker had it: the line names the log as given), for the line of a
    damaged_input log."""
    from uvs_cli.logs.mcap_stream import says_messages_lost

    lost = [w for w in warnings if says_messages_lost(w)]
    said = _without_name(one_line(lost[0]) if lost else "damage cost messages of the log", log)
    return said + (f" (and {len(lost) - 1} more such warning(s) in batch.json)" if len(lost) > 1 else "")


def _as_given(detail: str, log: str) -> str:
    """``detail`` with the log named as it was given when the message names it by its full path
    (a log outside the working folder: '../logs/a.mcap', not that and its full path after it)."""
    if "://" in log:
        return detail
    full = str(Path(log).expanduser().resolve())
    return log + detail[len(full):] if detail.startswith(full + ":") else detail
