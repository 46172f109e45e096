"""One log of a batch, as a worker runs it: replay into the batch's staging folder, then the
checks (--min-valid, the golden file). Everything it needs travels in a LogTask and everything
it found comes back in a LogResult, so the same function runs in a local pool worker and on a
Dask worker. Bad input (a corrupt log) is a result, not an exception: it would fail the same way
on every retry. Anything else is raised (TaskCrashed), for the engine to retry.
"""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
import time
import uuid
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterator

from uvs_cli import __version__
from uvs_cli.batch.inputs import LogInput
from uvs_cli.errors import UvsError
from uvs_cli.status import BatchStatus

WORKER_FILE = "worker"  # in each attempt folder: host:pid of the process running the attempt
DEFAULT_MIN_VALID = 0.5  # SPEC §6, as replay's --min-valid

OK, BELOW_MIN_VALID, DIFFERS, NO_GOLDEN, FAILED = (BatchStatus.OK, BatchStatus.BELOW_MIN_VALID, BatchStatus.DIFFERS,
                                                   BatchStatus.NO_GOLDEN, BatchStatus.FAILED)
DAMAGED_INPUT = BatchStatus.DAMAGED_INPUT


class TaskCrashed(RuntimeError):
    """An unexpected error in a task (a bug, or the worker's machine): one line, picklable."""


@dataclass(frozen=True)
class LogTask:
    index: int
    log: LogInput
    config_path: str  # absolute: workers load it themselves (shared filesystem)
    stage: str  # the batch's staging folder inside OUT_DIR
    min_valid: float = DEFAULT_MIN_VALID
    golden: str | None = None  # the golden file, when --golden found one
    golden_missing: str = ""  # when --golden found none: where it looked
    allow_unsafe_gains: bool = False
    compression: str = "zstd"
    estimator: str | None = None
    calibration: str | None = None
    topic: str | None = None


@dataclass
class LogResult:
    index: int
    log: str
    out: str  # OUT's file name in OUT_DIR ("" when nothing was written)
    status: str
    frames: int | None = None
    valid: int | None = None
    valid_fraction: float | None = None
    invalid_by_status: dict[str, int] = field(default_factory=dict)
    converged: bool | None = None
    time_to_convergence: float | None = None
    final_e_norm: float | None = None
    final_qv_norm: float | None = None
    seconds: float = 0.0
    attempts: int = 1
    golden: str = ""
    golden_diff: str = ""
    error: str = ""
    warnings: list[str] = field(default_factory=list)
    input_damaged: bool = False  # damage cost messages of the log (its warnings say where)
    worker: str = ""  # host:pid of the process that ran the attempt that counted
    uvs_version: str = __version__
    staged: str = ""  # where the attempt wrote OUT (the client renames it into OUT_DIR)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("staged")
        return d


def valid_fraction(summary: Any) -> float:
    """The share of a replay's frames that were valid (0 for a log without frames)."""
    own = getattr(summary, "valid_fraction", None)
    if own is not None:
        return float(own)
    return summary.valid / summary.frames if summary.frames else 0.0


def golden_check(out: Path, golden: Path, shown: str = "") -> tuple[bool, str]:
    """(equal, one-line message) of `uvs diff GOLDEN OUT` (its default tolerances): when they
    differ, how many fields and the first of them, with the command that lists them all (OUT
    named ``shown``, its name in OUT_DIR, not the staging copy diffed here)."""
    from uvs_cli.diff import diff_outputs

    result = diff_outputs(golden, out)
    if result.equal or not result.differences:
        return bool(result.equal), " ".join(str(result.message).split())
    n = len(result.differences)
    first = " ".join(result.differences[0].line().split())
    return False, (f"{n} field(s) differ from {golden}, the first: {first} "
                   f"(uvs diff {golden} {shown or out} lists them all)")


def attempt_folder(stage: str | Path, index: int) -> Path:
    """A new folder for one attempt at log ``index``: a retry never writes where an attempt of a
    killed worker may have left half a file. Fails once the batch removed its staging folder
    (cancelled, or done), so a late attempt writes nothing."""
    folder = Path(stage) / f"{index:06d}-{uuid.uuid4().hex[:12]}"
    folder.mkdir()
    return folder


def attempts_of(stage: str | Path, index: int) -> int:
    """How many attempts at log ``index`` were started (their folders)."""
    return len(list(Path(stage).glob(f"{index:06d}-*")))


@contextmanager
def local_log(log: LogInput) -> Iterator[Path]:
    """The log as a local path: itself, or an fsspec URL copied to this machine for the replay."""
    if not log.is_url:
        yield Path(log.source)
        return
    import fsspec

    fs, path = fsspec.core.url_to_fs(log.source)
    tmp = Path(tempfile.mkdtemp(prefix="uvs-batch-"))
    try:
        local = tmp / path.rstrip("/").rsplit("/", 1)[-1]
        try:
            if fs.isdir(path):
                fs.get(path.rstrip("/") + "/", str(local), recursive=True)
            else:
                fs.get(path, str(local))
        except Exception as exc:  # noqa: BLE001 - any backend's error: the log is unreadable
            raise UvsError(f"{log.shown}: cannot read ({type(exc).__name__}: {exc})") from None
        yield local
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run_log(task: LogTask) -> LogResult:
    """Replay one log into a new attempt folder of the staging folder and check it."""
    t0 = time.perf_counter()
    res = LogResult(index=task.index, log=task.log.shown, out="", status=FAILED,
                    worker=f"{socket.gethostname()}:{os.getpid()}")
    folder = attempt_folder(task.stage, task.index)
    (folder / WORKER_FILE).write_text(res.worker)
    try:
        import cv2

        from uvs_cli.config import load_config
        from uvs_cli.replay.run import ReplayOptions, replay

        cv2.setNumThreads(1)  # one log per process: the processes are the parallelism
        cfg = load_config(Path(task.config_path), allow_unsafe_gains=task.allow_unsafe_gains)
        with local_log(task.log) as log:
            summary = replay(ReplayOptions(log=log, config=cfg, out=folder / task.log.name, jobs=0,
                                           compression=task.compression, estimator=task.estimator,
                                           calibration=task.calibration, topic=task.topic))
        _fill(res, summary, task)
        res.staged = str(folder / task.log.name)
        res.out = task.log.name
        _check(res, task)
    except UvsError as exc:
        res.status, res.error = FAILED, " ".join(str(exc).split())
    except Exception as exc:  # noqa: BLE001 - retried by the engine, reported if every try fails
        raise TaskCrashed(f"{task.log.shown}: internal error: {type(exc).__name__}: {exc}") from None
    res.seconds = time.perf_counter() - t0
    return res


def _fill(res: LogResult, summary: Any, task: LogTask) -> None:
    res.frames, res.valid = int(summary.frames), int(summary.valid)
    res.valid_fraction = valid_fraction(summary)
    res.invalid_by_status = dict(summary.invalid_by_status)
    res.time_to_convergence = summary.time_to_convergence
    res.converged = summary.time_to_convergence is not None
    res.final_e_norm, res.final_qv_norm = summary.final_e_norm, summary.final_qv_norm
    res.warnings = [" ".join(str(w).split()) for w in summary.warnings]
    res.input_damaged = bool(getattr(summary, "input_damaged", False))


def _check(res: LogResult, task: LogTask) -> None:
    """The status: below --min-valid first (fewer valid frames than that share, or none; the
    output is still written, as replay does), then the golden file, then whether damage cost
    messages of the log (a check passed on part of a recording is no pass: a CI job must not
    go green on a log that lost half its frames)."""
    res.status = DAMAGED_INPUT if res.input_damaged else OK
    if res.input_damaged and not res.error:     # batch.csv's error column says what it lost
        from uvs_cli.logs.mcap_stream import says_messages_lost

        lost = [w for w in res.warnings if says_messages_lost(w)]
        res.error = lost[0] if lost else "damage cost messages of the log"
    if task.golden is not None:
        res.golden = task.golden
        try:
            shown = str(Path(task.stage).parent / res.out) if res.out else ""
            equal, message = golden_check(Path(res.staged), Path(task.golden), shown)
        except UvsError as exc:
            equal, message = False, " ".join(str(exc).split())
        res.golden_diff = message
        if not equal:
            res.status = DIFFERS
    elif task.golden_missing:
        res.status, res.golden_diff = NO_GOLDEN, task.golden_missing
    if (res.valid_fraction or 0.0) < task.min_valid or not res.valid:  # replay's rule: or none
        res.status = BELOW_MIN_VALID
