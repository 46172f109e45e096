"""`uvs batch LOG... -c CONFIG -o OUT_DIR`: what happens around the tasks.

Before anything runs, every problem of usage is found (no log, a missing file, an OUT that
exists, an unusable OUT_DIR or golden folder): exit 2. Then each log is a task (batch.task). The
tasks write into a hidden staging folder inside OUT_DIR, one new folder per attempt; each
finished log's OUT is moved from there into OUT_DIR by this process alone, once, the moment its
result arrives. So OUT_DIR only ever holds complete outputs, a retried or duplicated attempt
cannot leave a second copy, and the staging folder (with whatever a killed worker left half
written) is removed at the end, also after Ctrl-C.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from uvs_cli import __version__
from uvs_cli.batch.inputs import OUT_SUFFIX, LogInput, expand_logs
from uvs_cli.batch.task import DEFAULT_MIN_VALID, FAILED, OK, LogResult, LogTask
from uvs_cli.errors import UvsError, io_failed
from uvs_cli.files import write_text

SUMMARY_FILES = ("batch.csv", "batch.json")
CSV_COLUMNS = ("log", "out", "status", "frames", "valid", "valid_fraction", "invalid_by_status",
               "converged", "time_to_convergence", "final_e_norm", "final_qv_norm", "seconds",
               "attempts", "golden_diff", "error")
STAGE_PREFIX = ".uvs-batch-"
DEFAULT_RETRIES = 2


@dataclass
class BatchOptions:
    logs: list[str]
    config: Path
    out_dir: Path
    scheduler: str | None = None  # None: this machine's pool; 'local': a LocalCluster; else an address
    jobs: int | None = None  # local processes / LocalCluster workers [default: CPU count]
    golden: Path | None = None
    min_valid: float = DEFAULT_MIN_VALID
    retries: int = DEFAULT_RETRIES
    force: bool = False
    allow_unsafe_gains: bool = False
    compression: str = "zstd"
    estimator: str | None = None
    calibration: str | None = None  # overrides the config's calibration:
    topic: str | None = None  # overrides the config's topic:


@dataclass
class BatchOutcome:
    results: list[LogResult]  # input order
    notes: list[str]
    seconds: float
    engine: str
    summary: dict = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        return 0 if all(r.status == OK for r in self.results) else 1


Progress = Callable[[int, int, LogResult], None]


def check_options(opts: BatchOptions) -> None:
    if not (0.0 <= opts.min_valid <= 1.0):
        raise UvsError(f"--min-valid: must be in [0, 1], got {opts.min_valid:g}")
    if opts.retries < 0:
        raise UvsError(f"--retries: must be >= 0, got {opts.retries}")
    if opts.jobs is not None and opts.scheduler not in (None, "local"):
        raise UvsError("-j sets the processes of a run on this machine; with --scheduler ADDRESS "
                       "the cluster's workers do the work")
    if opts.scheduler is not None:
        from uvs_cli.cluster import check_address, require_dask

        check_address(opts.scheduler)
        require_dask()


def _out_dir(path: Path) -> Path:
    if path.exists() and not path.is_dir():
        raise UvsError(f"{path}: OUT_DIR is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise io_failed(path, "cannot create the output folder", exc) from None
    return path.resolve()


def _check_outputs(logs: list[LogInput], out_dir: Path, force: bool) -> None:
    from uvs_cli.logs.writer import check_output_path

    for log in logs:
        out = out_dir / log.name
        if not log.is_url:
            check_output_path(out, Path(log.source))
        if out.is_dir():
            raise UvsError(f"{out}: OUT is a directory")
        if out.exists() and not force:
            raise UvsError(f"{out}: exists (the output of {log.shown}); use --force to replace it")
    for name in SUMMARY_FILES:
        if (out_dir / name).exists() and not force:
            raise UvsError(f"{out_dir / name}: exists; use --force to replace it")


def golden_files(golden_dir: Path, name: str) -> list[Path]:
    """Where a log's golden file is looked for, by name: OUT's own name, then
    `<stem>.golden.mcap` (as tools/make_golden.py names them)."""
    stem = name[: -len(OUT_SUFFIX)] if name.endswith(OUT_SUFFIX) else name
    return [golden_dir / name, golden_dir / f"{stem}.golden.mcap"]


def _golden_of(golden_dir: Path | None, name: str) -> tuple[str | None, str]:
    if golden_dir is None:
        return None, ""
    candidates = golden_files(golden_dir, name)
    for c in candidates:
        if c.is_file():
            return str(c), ""
    return None, "no golden file: looked for " + " and ".join(c.name for c in candidates) + f" in {golden_dir}"


def plan(opts: BatchOptions) -> tuple[list[LogTask], Path, Path, list[str]]:
    """(tasks, OUT_DIR, staging folder, notes). Every usage error is raised here, before the
    staging folder is made."""
    check_options(opts)
    logs, notes = expand_logs(list(opts.logs))
    golden_dir = None
    if opts.golden is not None:
        if not Path(opts.golden).exists():
            raise UvsError(f"{opts.golden}: --golden: no such folder")
        if not Path(opts.golden).is_dir():
            raise UvsError(f"{opts.golden}: --golden must be a folder of golden outputs, not a file")
        golden_dir = Path(opts.golden).resolve()
    out_dir = _out_dir(Path(opts.out_dir))
    _check_outputs(logs, out_dir, opts.force)
    stage = out_dir / f"{STAGE_PREFIX}{uuid.uuid4().hex[:12]}"
    tasks = []
    for i, log in enumerate(logs):
        golden, missing = _golden_of(golden_dir, log.name)
        tasks.append(LogTask(index=i, log=log, config_path=str(Path(opts.config).resolve()),
                             stage=str(stage), min_valid=opts.min_valid, golden=golden,
                             golden_missing=missing, allow_unsafe_gains=opts.allow_unsafe_gains,
                             compression=opts.compression, estimator=opts.estimator,
                             calibration=opts.calibration, topic=opts.topic))
    return tasks, out_dir, stage, notes


def _move_into_place(res: LogResult, out_dir: Path, force: bool) -> None:
    """The staged OUT into OUT_DIR: a rename within one filesystem, so OUT_DIR never holds half
    a file; without --force a link that fails if the name appeared meanwhile."""
    if not res.staged:
        return
    staged, final = Path(res.staged), out_dir / res.out
    try:
        if force:
            os.replace(staged, final)
        else:
            try:
                os.link(staged, final)
            except FileExistsError:
                res.status, res.error = FAILED, f"{final}: appeared during the batch; not replaced"
                res.out = ""
                return
            except OSError:  # a filesystem without hard links
                if final.exists():
                    raise FileExistsError(final) from None
                os.replace(staged, final)
            staged.unlink(missing_ok=True)
    except OSError as exc:
        res.status, res.error, res.out = FAILED, str(io_failed(final, "cannot write", exc)), ""
    res.staged = ""


def run_batch(opts: BatchOptions, on_progress: Progress | None = None,
              on_note: Callable[[str], None] | None = None) -> BatchOutcome:
    """Run every log of the batch; write batch.csv and batch.json. Raises UvsError before any
    work on bad usage; KeyboardInterrupt after cancelling the tasks and removing the staging
    folder (the outputs already moved into OUT_DIR stay: each is complete)."""
    t0 = time.perf_counter()
    existed = Path(opts.out_dir).exists()
    tasks, out_dir, stage, notes = plan(opts)
    for n in notes:
        if on_note:
            on_note(n)
    results: dict[int, LogResult] = {}

    def on_result(res: LogResult) -> None:
        _move_into_place(res, out_dir, opts.force)
        results[res.index] = res
        if on_progress:
            on_progress(len(results), len(tasks), res)

    jobs = max(1, int(opts.jobs or os.cpu_count() or 1))
    try:
        stage.mkdir()
    except OSError as exc:
        raise io_failed(out_dir, "cannot write", exc) from None
    try:
        engine = _run(tasks, opts, jobs, stage, on_result)
    except UvsError:            # bad input found before any log ran (an unreachable scheduler)
        shutil.rmtree(stage, ignore_errors=True)
        if not existed and not results and not any(out_dir.iterdir()):
            out_dir.rmdir()     # the folder this batch made, and nothing in it
        raise
    except BaseException:
        if on_note and tasks:
            written = sum(1 for r in results.values() if r.out)
            on_note(f"{written} of {len(tasks)} outputs were written to {out_dir} before the stop; "
                    f"no summary")
        raise
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    ordered = [results[t.index] for t in tasks]
    # a log run again because its worker ended mid-run (killed, out of memory): said, not silent
    again = [f"{r.log}: run {r.attempts} times (an earlier attempt's worker ended before it "
             f"finished); its OUT is the last attempt's" for r in ordered if r.attempts > 1 and r.out]
    for n in again:
        if on_note:
            on_note(n)
    notes = notes + again
    outcome = BatchOutcome(ordered, notes, time.perf_counter() - t0, engine)
    outcome.summary = summary_dict(outcome, opts, out_dir)
    write_text(out_dir / "batch.json", json.dumps(outcome.summary, indent=2, default=str) + "\n")
    write_text(out_dir / "batch.csv", csv_text(ordered, out_dir))
    return outcome


def _run(tasks: list[LogTask], opts: BatchOptions, jobs: int, stage: Path,
         on_result: Callable[[LogResult], None]) -> str:
    if opts.scheduler is None:
        from uvs_cli.batch.engines import local_pool

        local_pool(tasks, min(jobs, len(tasks)), opts.retries, on_result)
        n = min(jobs, len(tasks))
        return f"local pool, {n} process{'es' if n != 1 else ''}"
    from uvs_cli.batch.engines import dask_engine
    from uvs_cli.cluster import LOCAL, dask_client

    local = opts.scheduler == LOCAL
    with dask_client(opts.scheduler, local_workers=min(jobs, len(tasks)) if local else None,
                     allowed_failures=opts.retries if local else None) as client:
        dask_engine(tasks, client, stage.name[len(STAGE_PREFIX):], opts.retries, on_result)
    n = min(jobs, len(tasks))
    return f"Dask LocalCluster, {n} worker{'s' if n != 1 else ''}" if local else f"Dask at {opts.scheduler}"


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, dict):
        return ";".join(f"{k}:{n}" for k, n in sorted(v.items()))
    return str(v)


def csv_text(results: list[LogResult], out_dir: Path) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in results:
        d = r.to_dict()
        d["out"] = str(out_dir / r.out) if r.out else ""
        w.writerow([_cell(d[c]) for c in CSV_COLUMNS])
    return buf.getvalue()


def counts(results: list[LogResult]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in results:
        out[r.status] = out.get(r.status, 0) + 1
    return out


def summary_dict(outcome: BatchOutcome, opts: BatchOptions, out_dir: Path) -> dict:
    logs = []
    for r in outcome.results:
        d = r.to_dict()
        d["out"] = str(out_dir / r.out) if r.out else None
        logs.append(d)
    return {
        "uvs_version": __version__, "config": str(Path(opts.config).resolve()),
        "out_dir": str(out_dir), "engine": outcome.engine, "min_valid": opts.min_valid,
        "golden": str(Path(opts.golden).resolve()) if opts.golden else None,
        "retries": opts.retries, "seconds": outcome.seconds, "logs": len(outcome.results),
        "counts": counts(outcome.results), "exit_code": outcome.exit_code, "notes": outcome.notes,
        "results": logs,
    }


def eta_s(done: int, total: int, elapsed_s: float) -> float | None:
    """Seconds left at the mean pace so far (None before the first log is done)."""
    if done <= 0:
        return None
    return elapsed_s / done * (total - done)
