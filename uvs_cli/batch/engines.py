"""Where a batch's tasks run. Both engines hand every log's final LogResult to ``on_result`` in
the main thread, as soon as it is known, whatever happened to the others, and retry a log whose
attempt crashed (TaskCrashed) or whose worker died, up to ``retries`` more times.

- local_pool: the fork-server process pool of uvs_cli.workers, one log per worker process. At
  most ``jobs`` logs are in flight, so a worker that dies (the out-of-memory killer) breaks the
  pool with only those: the log whose worker was killed (found by the attempt folder's worker
  file) is charged an attempt, the ones the pool terminated with it are simply run again.
- dask: one Dask task per log on a cluster (or a LocalCluster). A task whose worker died is
  rescheduled by the scheduler itself (up to its allowed-failures); exceptions are retried by
  Dask (``retries=``); a log the scheduler gave up on (KilledWorker) is resubmitted here while
  it had fewer than 1 + ``retries`` attempts.
"""

from __future__ import annotations

import signal
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Callable

from uvs_cli.batch.task import (FAILED, WORKER_FILE, LogResult, LogTask, TaskCrashed, attempts_of,
                               run_log)
from uvs_cli.workers import forkserver_context, stop_pool, watch_pool, worker_started

OnResult = Callable[[LogResult], None]

def failed(task: LogTask, error: str, attempts: int) -> LogResult:
    return LogResult(index=task.index, log=task.log.shown, out="", status=FAILED, error=error,
                     attempts=attempts)


# ------------------------------------------------------------------------------- local pool

def _killed_pids(procs: dict[int, Any]) -> set[int]:
    """Workers of a broken pool that were killed by a signal, not terminated by the executor."""
    return {pid for pid, p in procs.items()
            if p.exitcode is not None and p.exitcode < 0 and -p.exitcode != signal.SIGTERM}


def _ran_in(stage: str, task: LogTask) -> int | None:
    """The pid of the process running the latest attempt at ``task`` (None: never started)."""
    folders = sorted(Path(stage).glob(f"{task.index:06d}-*"), key=lambda p: p.stat().st_mtime)
    for folder in reversed(folders):
        try:
            return int((folder / WORKER_FILE).read_text().rsplit(":", 1)[1])
        except (OSError, ValueError, IndexError):
            continue
    return None


def local_pool(tasks: list[LogTask], jobs: int, retries: int, on_result: OnResult) -> None:
    from uvs_cli.replay.frames import WORKER_PRELOAD

    ctx = forkserver_context(WORKER_PRELOAD + ("uvs_cli.batch.task", "uvs_cli.diff"))
    todo = deque(tasks)
    charged = {t.index: 0 for t in tasks}  # attempts that failed by the log's own fault
    while todo:
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=worker_started)
        running: dict[Future, LogTask] = {}
        watched = False
        try:
            while todo or running:
                while todo and len(running) < jobs:
                    t = todo.popleft()
                    try:
                        running[pool.submit(run_log, t)] = t
                    except BrokenProcessPool:  # a worker died since the last wait: t never ran
                        todo.appendleft(t)
                        raise
                if not watched:  # the workers exist once something was submitted
                    watch_pool(pool)  # a worker killed mid-result breaks the pool, not hangs it
                    watched = True
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                broken = False
                for f in done:
                    exc = f.exception()
                    if isinstance(exc, BrokenProcessPool):
                        broken = True
                        continue
                    t = running.pop(f)
                    if exc is None:
                        res = f.result()
                        res.attempts = attempts_of(t.stage, t.index)
                        on_result(res)
                    else:  # TaskCrashed, or the attempt could not even start (OUT_DIR gone?)
                        charged[t.index] += 1
                        why = str(exc) if isinstance(exc, TaskCrashed) else f"{t.log.shown}: {type(exc).__name__}: {exc}"
                        _retry_or_fail(t, why, charged, retries, todo, on_result)
                if broken:
                    raise BrokenProcessPool()
            pool.shutdown(wait=True)
        except BrokenProcessPool:
            procs = dict(getattr(pool, "_processes", None) or {})
            stop_pool(pool, 5.0, interrupted=False)  # waits for the exit codes of the rest
            killed = _killed_pids(procs)
            victims = [t for t in running.values() if _ran_in(t.stage, t) in killed]
            if not victims:  # no attempt to blame (killed between logs?): charge them all, so
                victims = list(running.values())  # that a pool that keeps breaking ends
            for t in running.values():
                if t in victims:
                    charged[t.index] += 1
                    why = f"{t.log.shown}: its worker process was killed (out of memory?)"
                    _retry_or_fail(t, why, charged, retries, todo, on_result, front=True)
                else:
                    todo.appendleft(t)  # an innocent neighbour of the killed worker: again
        except BaseException as exc:
            stop_pool(pool, 0.0, interrupted=isinstance(exc, KeyboardInterrupt))
            raise


def _retry_or_fail(t: LogTask, why: str, charged: dict[int, int], retries: int, todo: deque,
                   on_result: OnResult, front: bool = False) -> None:
    if charged[t.index] <= retries:
        (todo.appendleft if front else todo.append)(t)
    else:
        on_result(failed(t, f"{why} (tried {charged[t.index]} times)", attempts_of(t.stage, t.index)))


# ------------------------------------------------------------------------------------- dask

def address_of(client: Any) -> str:
    """The scheduler's address as the client knows it (for a message), or ""."""
    try:
        return f"at {client.scheduler.address}"
    except Exception:  # noqa: BLE001 - a client that lost its scheduler may not say
        return ""


def dask_engine(tasks: list[LogTask], client: Any, token: str, retries: int,
                on_result: OnResult) -> None:
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    from uvs_cli.cluster import ClusterLost, cancel, lost

    def submit(t: LogTask, n: int) -> Any:
        return client.submit(run_log, t, key=f"uvs-batch-{token}-{t.index}-{n}", retries=retries,
                             pure=False)

    resubmits = {t.index: 0 for t in tasks}
    futures = {submit(t, 0): t for t in tasks}
    queue = as_completed(list(futures))
    delivered = 0
    try:
        for f in queue:
            t = futures.pop(f)
            if f.status == "finished":
                res = f.result()
                res.attempts = attempts_of(t.stage, t.index)
                on_result(res)
                delivered += 1
                continue
            try:
                exc = f.exception()
            except Exception as cancelled:  # noqa: BLE001 - cancelled on the scheduler's side
                exc = cancelled
            if lost(client, exc):
                raise ClusterLost(f"the Dask scheduler {address_of(client)} went away after {delivered} of "
                                  f"{len(tasks)} logs: the others did not run")
            n = attempts_of(t.stage, t.index)
            if isinstance(exc, KilledWorker):
                if n <= retries:
                    resubmits[t.index] += 1
                    nf = submit(t, resubmits[t.index])
                    futures[nf] = t
                    queue.add(nf)
                    continue
                why = f"{t.log.shown}: its worker died on every attempt (killed, or out of memory)"
            else:
                why = str(exc) if isinstance(exc, TaskCrashed) else f"{t.log.shown}: {type(exc).__name__}: {exc}"
            on_result(failed(t, f"{why} (tried {n} times)", n))
            delivered += 1
    except BaseException:
        cancel(client, list(futures))
        raise
