"""`uvs report`, `uvs diff` and `uvs compare`: looking at outputs, and at the controller
against calibrated baselines."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from uvs_cli.commands.format import jobs_option, out_alias, print_json
from uvs_cli.commands.shell import EXIT_CHECK_FAILED, app, console, errors
from uvs_cli.errors import UvsError
from uvs_cli.files import refuse_existing

REPORT_SUFFIXES = frozenset({".png", ".pdf", ".svg", ".jpg", ".jpeg"})   # what matplotlib writes


@app.command(short_help="Plot the traces of an output to a PNG.")
@errors
def report(
    out_mcap: Path = typer.Argument(..., metavar="OUT", help="An output of uvs replay (or uvs simulate): .mcap, ROS 1 .bag or ROS 2 bag directory."),
    png: Optional[Path] = typer.Option(None, "-o", "--out", metavar="REPORT.png", help="The PNG to write (required)."),
    output_alias: Optional[Path] = typer.Option(None, "--output", hidden=True),
    force: bool = typer.Option(False, "--force", help="Replace REPORT.png if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print {\"out\": REPORT.png, \"input\": OUT} as JSON."),
) -> None:
    """Plots of the traces of an output (needs the [plot] extra: matplotlib)."""
    from uvs_cli.report import make_report

    png = out_alias(png, output_alias)
    if png is None:
        raise UvsError("report: missing option -o/--out REPORT.png (see uvs report -h)")
    if png.suffix.lower() not in REPORT_SUFFIXES:
        raise UvsError(f"{png}: unknown image suffix {png.suffix or '(none)'!r}: the report is written "
                       f"as {', '.join(sorted(REPORT_SUFFIXES))}")
    refuse_existing(png, force=force)

    make_report(out_mcap, png)
    if as_json:
        print_json({"out": str(png), "input": str(out_mcap)})
        return
    console().print(f"wrote {png}")


@app.command(short_help="Compare the derived channels of two outputs.")
@errors
def diff(
    a: Path = typer.Argument(..., metavar="A", help="An output of uvs replay (.mcap, ROS 1 .bag or ROS 2 bag directory), e.g. the golden file."),
    b: Path = typer.Argument(..., metavar="B", help="The output to compare with it."),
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
@errors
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
    n_jobs = jobs_option(jobs) if jobs is not None or scheduler is None else None
    raise typer.Exit(compare_command(config, out, n_jobs, force=force,
                                     as_json=as_json, scheduler=scheduler))
