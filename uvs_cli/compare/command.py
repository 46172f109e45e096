"""`uvs compare -c COMPARE.yaml -o results/ [--jobs N]`: run the study, write CSV, summary, plots.

cli.py only has to call :func:`compare_command`; UvsError (bad input) propagates to its exit-2 path.
"""

from __future__ import annotations

import csv
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import UvsError, WorkerDied, io_failed
from ..files import refuse_existing, replacing, write_text
from ..workers import capped_jobs, forkserver_context, stop_pool, watch_pool, worker_started
from .study import CSV_COLUMNS, Case, RunResult, Study, cases, load_study, run_case

__all__ = ["run_study", "write_csv", "summarize", "compare_command"]


def _run(args: tuple[Study, Case]) -> RunResult:
    return run_case(*args)


def run_study(study: Study, jobs: int | None = None,
              on_progress: Callable[[int, int], None] | None = None,
              scheduler: str | None = None) -> list[RunResult]:
    """Every case of the study, in CSV order (independent of ``jobs``, and of ``scheduler``:
    the Dask cluster that runs them instead of this machine's pool)."""
    if scheduler is not None:
        from .on_cluster import run_study_on_cluster

        return run_study_on_cluster(study, scheduler, jobs, on_progress=on_progress)
    todo = cases(study)
    jobs, _ = capped_jobs(jobs)
    results: list[RunResult] = []
    if jobs == 1:
        import cv2

        cv2.setNumThreads(1)  # one OpenCV thread, as in a worker: load = jobs
        for c in todo:
            results.append(run_case(study, c))
            if on_progress:
                on_progress(len(results), len(todo))
        return results
    ctx = forkserver_context()  # not fork: the parent's OpenCV threads would hang the children
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=worker_started)
    try:
        mapped = pool.map(_run, [(study, c) for c in todo], chunksize=max(1, len(todo) // (8 * jobs)))
        watch_pool(pool)  # a worker killed mid-result breaks the pool instead of hanging it
        for r in mapped:
            results.append(r)
            if on_progress:
                on_progress(len(results), len(todo))
    except KeyboardInterrupt:
        # no grace: a chunk of cases takes seconds and the study is dropped anyway
        stop_pool(pool, 0.0, interrupted=True)
        raise
    except BrokenProcessPool:
        # wait (at most 5 s) for the fork server to report how each worker ended: the executor can
        # notice first (a result cut short), and the other workers it is terminating already
        raise WorkerDied(stop_pool(pool, 5.0, interrupted=False)) from None
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return results


def _fmt(v) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def write_csv(results: list[RunResult], path: Path) -> None:
    with replacing(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(CSV_COLUMNS)
        for r in results:
            w.writerow([_fmt(r.row[k]) for k in CSV_COLUMNS])


def summarize(study: Study, results: list[RunResult]) -> list[dict]:
    """One line per (controller, calibration level): convergence rate and medians over starts × seeds."""
    out = []
    for spec in study.controllers:
        for err in study.calibration_errors:
            rows = [r.row for r in results if r.row["controller"] == spec.name and r.row["calibration"] == err.name]
            t1 = [x["time_to_1pct_s"] for x in rows if not math.isnan(x["time_to_1pct_s"])]
            out.append({
                "controller": spec.name, "calibration": err.name, "runs": len(rows),
                "converged": sum(x["converged"] == "yes" for x in rows),
                "diverged": sum(x["diverged"] == "yes" for x in rows),
                "left_image": sum(x["left_image"] == "yes" for x in rows),
                "median_final_rot_deg": float(np.median([x["final_rot_deg"] for x in rows])),
                "max_final_rot_deg": float(np.max([x["final_rot_deg"] for x in rows])),
                "median_final_trans_mm": float(np.median([x["final_trans_mm"] for x in rows])),
                "max_final_trans_mm": float(np.max([x["final_trans_mm"] for x in rows])),
                "median_time_to_1pct_s": float(np.median(t1)) if t1 else float("nan"),
                "median_excursion_px": float(np.median([x["max_excursion_px"] for x in rows])),
            })
    return out


_SUMMARY_HEAD = ("controller", "calibration", "converged", "median rot °", "max rot °", "median trans mm",
                 "max trans mm", "median t(1%) s", "median excursion px", "left image", "diverged")


def _summary_cells(s: dict) -> list[str]:
    def f(v: float, d: int) -> str:
        return "–" if math.isnan(v) else f"{v:.{d}f}"

    return [s["controller"], s["calibration"], f"{s['converged']}/{s['runs']}",
            f(s["median_final_rot_deg"], 3), f(s["max_final_rot_deg"], 3),
            f(s["median_final_trans_mm"], 2), f(s["max_final_trans_mm"], 2),
            f(s["median_time_to_1pct_s"], 2), f(s["median_excursion_px"], 1),
            str(s["left_image"]), str(s["diverged"])]


_SUMMARY_NOTE = ("Medians and maxima over starts × seeds; t(1%): median over the runs whose pose error "
                 "stayed below 1 % of its initial value from some time on (– if none did).")


def summary_markdown(summary: list[dict]) -> str:
    lines = ["| " + " | ".join(_SUMMARY_HEAD) + " |", "|" + "---|" * len(_SUMMARY_HEAD)]
    lines += ["| " + " | ".join(_summary_cells(s)) + " |" for s in summary]
    return "\n".join(lines) + "\n\n" + _SUMMARY_NOTE + "\n"


def print_summary(summary: list[dict], study: Study) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{study.path.name}: {study.features} features, "
                        f"converged = final error ≤ {study.rotation_tol_deg:g}° and {study.translation_tol_mm:g} mm",
                  caption=_SUMMARY_NOTE)
    for h in _SUMMARY_HEAD:
        table.add_column(h, justify="left" if h in ("controller", "calibration") else "right")
    for s in summary:
        table.add_row(*_summary_cells(s))
    console = Console()
    if not console.is_terminal:
        console = Console(width=170)  # a pipe or file gets the whole table, not 80 columns
    console.print(table)


RESULT_FILES = ("runs.csv", "summary.md", "final_error.png", "trajectories.png")


def compare_command(config_path: Path, out_dir: Path, jobs: int | None = None, force: bool = False,
                    as_json: bool = False, scheduler: str | None = None) -> int:
    """`uvs compare`: runs.csv, summary.md, final_error.png, trajectories.png in ``out_dir``; returns 0.
    Results already in ``out_dir`` are refused unless ``force``. ``as_json``: the summary is
    printed as JSON (``{"out", "runs", "files", "summary"}``) instead of the table.
    ``scheduler``: a Dask scheduler address; the study's runs go to that cluster."""
    from .plots import plot_final_error, plot_trajectories

    if scheduler is not None:  # bad usage before the study is even read
        from ..cluster import check_address, require_dask

        check_address(scheduler)
        # a wrong command line is wrong with or without the cluster extra: said first
        if jobs is not None and scheduler != "local":
            raise UvsError("-j sets the processes of a run on this machine; with --scheduler "
                           "ADDRESS the cluster's workers do the work")
        require_dask()
    study = load_study(Path(config_path))
    out_dir = Path(out_dir)
    refuse_existing(*(out_dir / name for name in RESULT_FILES), force=force, folders_exist=False)  # made below
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise io_failed(out_dir, "cannot create the output folder", exc) from None
    if sys.stdout.isatty() and not as_json:
        results = _run_with_progress(study, jobs, scheduler)
    else:
        results = run_study(study, jobs, scheduler=scheduler)
    write_csv(results, out_dir / "runs.csv")
    summary = summarize(study, results)
    write_text(out_dir / "summary.md", summary_markdown(summary))
    if not as_json:
        print_summary(summary, study)
    plot_final_error(study, results, out_dir / "final_error.png")
    plot_trajectories(study, results, out_dir / "trajectories.png")
    if as_json:
        import json

        doc = {"out": str(out_dir), "runs": len(results), "files": [str(out_dir / n) for n in RESULT_FILES],
               "summary": [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in s.items()}
                           for s in summary]}
        print(json.dumps(doc, indent=2))
        return 0
    print(f"wrote {out_dir / 'runs.csv'} ({len(results)} runs), summary.md, final_error.png, trajectories.png")
    return 0


def _run_with_progress(study: Study, jobs: int | None, scheduler: str | None = None) -> list[RunResult]:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("compare"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), transient=True) as progress:
        task = progress.add_task("compare", total=None)
        return run_study(study, jobs, lambda done, total: progress.update(task, completed=done, total=total),
                         scheduler)
