"""The fork server every process pool of uvs starts from (replay's detection workers, compare's
runs): one per process, started with one BLAS thread. What each worker does first
(worker_started). And how the pools stop on an error, Ctrl-C or SIGTERM: promptly, with their
named semaphores released by the main thread (no resource tracker warning after the one line).

forkserver, not fork: a fork after OpenCV has started its thread pool hangs the child, and the
main process runs OpenCV long before (and while) it needs workers. One BLAS thread: the pools are
the parallelism, numpy's matrices here are 3×3 to 9×9, and OpenBLAS's own threads only spin —
importing numpy with them cost the fork server ~0.2 s more CPU, on a core the main process needs.
The variables must be in the server's environment when it starts: OpenBLAS reads them once, when
numpy is imported, so setting them in a worker afterwards does nothing.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
from multiprocessing import forkserver, resource_tracker, spawn
from typing import TYPE_CHECKING, Any, Sequence

if TYPE_CHECKING:
    from concurrent.futures import ProcessPoolExecutor

WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def core_count() -> int:
    """The cores this process may run on (its CPU affinity, as a container or taskset limits
    it), else the machine's."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def capped_jobs(jobs: int | None) -> tuple[int, str | None]:
    """(worker count, note or None): ``jobs`` (default: one per core) capped at the core count.
    More processes than cores only share them and multiply the start-up and memory cost (-j 1000
    once started ~80 workers and ran 5× slower); the note says when the request was cut."""
    cores = core_count()
    if jobs is None:
        return cores, None
    jobs = max(1, int(jobs))
    if jobs > cores:
        return cores, f"-j {jobs}: capped at {cores}, the number of cores"
    return jobs, None


_WORKER_PREFIX = "UvsWorker"


class UvsWorker(mp.get_context("forkserver").Process):  # type: ignore[misc,name-defined]
    """A pool worker of uvs: a forkserver process that does not run the caller's ``__main__``.
    Python's non-fork start methods import the main script again in every child, as
    ``__mp_main__``; a script that calls uvs without an ``if __name__ == "__main__":`` guard
    would then start its replay again in each worker, which dies (WorkerDied). Our workers only
    run uvs_cli functions, so they never need that script: see _preparation_data."""


def _preparation_data(name: str) -> dict:
    """multiprocessing.spawn.get_preparation_data, less the main module for uvs workers."""
    data = _STDLIB_PREPARATION_DATA(name)
    if str(name).startswith(_WORKER_PREFIX):
        data.pop("init_main_from_path", None)
        data.pop("init_main_from_name", None)
    return data


_STDLIB_PREPARATION_DATA = spawn.get_preparation_data
spawn.get_preparation_data = _preparation_data  # only processes named UvsWorker-N are changed


class _UvsForkServerContext(type(mp.get_context("forkserver"))):  # type: ignore[misc]
    Process = UvsWorker


_CONTEXT = _UvsForkServerContext()


def forkserver_context(preload: Sequence[str] = ()):
    """The forkserver context, its server running (started now if need be, with WORKER_ENV
    where the user set none of it, and ``preload`` imported once there for every worker). The
    caller's environment is left as it was. Its processes (UvsWorker) never import the caller's
    ``__main__``, so a script or a notebook calling uvs needs no ``if __name__ == "__main__":``
    guard."""
    ctx = _CONTEXT
    if preload:
        ctx.set_forkserver_preload(list(preload))
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update({k: v for k, v in WORKER_ENV.items() if saved[k] is None})
    resource_tracker.ensure_running()  # first: starting it unblocks both signals in this thread
    # The server inherits SIGINT and SIGTERM blocked (its workers too, until worker_started):
    # Ctrl-C or docker stop reach every process of the run, and would otherwise kill the server
    # while it imports the preload or starts a worker, a traceback instead of the main
    # process's one line. A signal sent meanwhile to this process waits.
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        forkserver.ensure_running()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
    return ctx


def _native_threads() -> int:
    """Threads of this process that Python did not start (OpenBLAS's, OpenCV's pool, ...)."""
    try:
        return len(os.listdir("/proc/self/task")) - threading.active_count()
    except OSError:
        return -1


# Taken when this module is first imported, after numpy and OpenCV are (pipeline imports them
# first): OpenBLAS's threads exist from numpy's import on, and its fork handler parks them.
# OpenCV starts its pool only with its first parallel call, and has no fork handler.
_NATIVE_AT_IMPORT = _native_threads()


_FORK_ALLOWED = False


def allow_fork() -> None:
    """The process says it has not run OpenCV (a fresh ``uvs`` command): replay's pool may be
    forked from it when fork_is_safe. A library caller gets the fork server unless it says so."""
    global _FORK_ALLOWED
    _FORK_ALLOWED = True


def fork_is_safe() -> bool:
    """May this process fork workers now? Only from the main thread, with no other Python thread
    running (a lock one of them holds would stay held in the child forever), and no native
    thread started since import (OpenCV's pool above all: a child calling into OpenCV after a
    fork from a process whose pool runs hangs). Otherwise the fork server, which never ran
    OpenCV. ``UVS_FORKSERVER=1`` always takes the fork server."""
    if not _FORK_ALLOWED or os.environ.get("UVS_FORKSERVER", "").strip() not in ("", "0"):
        return False
    if threading.current_thread() is not threading.main_thread() or threading.active_count() != 1:
        return False
    return _NATIVE_AT_IMPORT >= 0 and _native_threads() == _NATIVE_AT_IMPORT


def fork_context():
    """The fork context: workers that start in milliseconds with everything imported (the fork
    server costs ~0.3 s of a core importing the preload, a fifth of a 90-frame replay)."""
    return mp.get_context("fork")


def worker_started() -> None:
    """What every pool worker does first. Ctrl-C is the main process's business: it stops the
    pool itself (stop_pool), and a Ctrl-C at a terminal, which reaches every process of the run,
    would otherwise kill the workers, turning an interrupt into BrokenProcessPool. A watch thread ends the worker when the main process ends, however it ends (os._exit after
    Ctrl-C, a kill, a crash): a pool worker would otherwise wait forever on its call queue,
    whose write end it holds itself, and keep the fork server alive with it (orphans were found
    after Ctrl-C runs). One OpenCV thread: the pool is the parallelism."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # SIGTERM must still end a worker: the executor terminate()s the others when one dies, then
    # joins them (forever, were they to ignore it). Unblocked: the fork server passes it blocked.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
    parent = mp.parent_process()
    if parent is not None:
        threading.Thread(target=_exit_with, args=(parent.sentinel,), name="uvs-parent-watch",
                         daemon=True).start()
    import cv2

    cv2.setNumThreads(1)


def _exit_with(parent_sentinel: int) -> None:
    from multiprocessing.connection import wait

    wait([parent_sentinel])
    os._exit(0)


_KEPT: list = []


def keep_until_exit(*objs: object) -> None:
    """Hold ``objs`` (a stopped pool's queues) until the process ends, so that their named
    semaphores are released in this thread, by release_semaphores or at exit. Otherwise the
    pool's manager thread frees them as it ends, and an os._exit meanwhile can catch it between
    unlinking a semaphore and unregistering it: the resource tracker then warns of a leak."""
    _KEPT.extend(o for o in objs if o is not None)


def release_semaphores() -> None:
    """Unlink and unregister the named semaphores of this process's pools now, as a normal
    exit would. For leaving with os._exit (after Ctrl-C), which skips multiprocessing's exit
    finalizers: the resource tracker would unlink them itself, but print 'leaked semaphore'
    warnings under the one-line message. Only finalizers of priority ≥ 0 run, as at exit;
    the ones that join threads (priority < 0) are what os._exit is there to skip."""
    from multiprocessing import util

    try:
        util._run_finalizers(0)
    except Exception:  # a private function: if it ever changes, the warnings are the worst case
        pass


WEDGE_S = 1.0  # how long the executor may take to notice a dead worker before watch_pool steps in


def watch_pool(pool: "ProcessPoolExecutor") -> None:
    """Make sure a worker that dies mid-run breaks ``pool`` (a ProcessPoolExecutor) instead of
    hanging it. Call once its workers are started (a fork pool: after its first submit, so that
    no thread of ours exists while it forks).

    Why: a worker sends each result to the executor's manager thread through one pipe, a
    result over 16 kB as two writes (its length, then the bytes, in pieces when over the pipe's
    64 kB). A worker killed in between (the out-of-memory killer, kill -9) leaves a truncated
    message there, and the manager thread, which reads a ready pipe before it looks at the
    workers' sentinels, waits in recv() for the rest forever: the main process and the other
    worker still hold the pipe's write end, so no end of file ever comes. Then no future ever
    fails (the replay waits in Future.result()), the other worker waits on the pipe's write lock
    the dead one held, and interpreter exit joins the manager thread forever. So a daemon
    thread waits on the workers' sentinels: once one has ended and the manager thread is still
    running WEDGE_S later, it ends the other workers (SIGTERM, then SIGKILL) and closes this
    process's copy of the pipe's write end. The manager's recv() then gets end of file, and the
    executor breaks the pool as for any dead worker (BrokenProcessPool for every pending future).
    A healthy manager has ended by then: the thread only ever signals workers and closes that
    copy, never reaps a worker (stop_pool reads their exit codes)."""
    threading.Thread(target=_watch, args=(pool,), name="uvs-pool-watch", daemon=True).start()


def _watch(executor: "ProcessPoolExecutor") -> None:
    from multiprocessing.connection import wait

    pool: Any = executor          # its private fields, which typeshed gets wrong
    procs = pool._processes       # the dict the manager thread holds; shutdown() drops the pool's
    results = pool._result_queue  # references to both, so they are taken now
    manager = None
    ended_at = None
    while True:
        manager = manager or pool._executor_manager_thread
        if manager is not None and not manager.is_alive():
            return
        if manager is None and pool._shutdown_thread:
            return  # shut down before any work was submitted
        if ended_at is None:
            if _ended(wait, list(procs.values()), 0.1):
                ended_at = time.monotonic()
        elif time.monotonic() - ended_at < WEDGE_S or manager is None:
            time.sleep(0.05)
        else:  # the manager thread has not dealt with a dead worker in WEDGE_S: it is wedged
            _end_all(wait, list(procs.values()))
            if manager.is_alive():
                results._writer.close()
            return


def _ended(wait, procs: list, timeout: float) -> list:
    """The sentinels of ``procs`` that are ready (their worker has ended), waiting up to
    ``timeout`` for one."""
    try:
        if procs:
            return wait([p.sentinel for p in procs], timeout)
    except (OSError, ValueError):  # a sentinel closed meanwhile: the pool is being cleaned up
        pass
    time.sleep(timeout)
    return []


def _end_all(wait, procs: list) -> None:
    """SIGTERM the workers still running (as the executor does to a broken pool's), SIGKILL those
    still there WEDGE_S later, and wait (WEDGE_S more at most) for them to end."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        ready = set(_ended(wait, procs, 0))
        running = [p for p in procs if p.sentinel not in ready]
        for p in running:
            try:
                os.kill(p.pid, sig)  # not yet ended, so not yet reaped: the pid is still its own
            except (ProcessLookupError, TypeError):
                pass
        deadline = time.monotonic() + WEDGE_S
        while running and time.monotonic() < deadline:
            ready = set(_ended(wait, running, deadline - time.monotonic()))
            running = [p for p in running if p.sentinel not in ready]
        if not running:
            return


def stop_pool(pool, grace_s: float, interrupted: bool) -> list[int | None]:
    """Stop a ProcessPoolExecutor after an exception without ever hanging: cancel its queue,
    give the workers ``grace_s`` to finish the task they hold, then kill the rest. (Under load
    a Ctrl-C could leave ``shutdown(wait=True)`` waiting forever on the executor's manager
    thread; the CLI then leaves with os._exit, so a manager thread wedged by a killed worker is
    harmless.) After Ctrl-C or SIGTERM (``interrupted``) the pool's queues are kept:
    keep_until_exit. Returns the workers' exit codes."""
    if interrupted:
        keep_until_exit(getattr(pool, "_call_queue", None), getattr(pool, "_result_queue", None))
    procs = list((getattr(pool, "_processes", None) or {}).values())
    # The executor's manager thread joins the workers itself once the pool is broken or shut
    # down. Joining them here at the same time races it: two threads reading one worker's exit
    # status, the loser reads nothing (a fork-server worker then reports 255, a forked one
    # None), and a worker killed by SIGKILL would be reported as having "ended abruptly". So
    # wait for that thread first, and join the workers here only if it is wedged.
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    deadline = time.monotonic() + grace_s
    if manager is not None:
        manager.join(max(0.0, deadline - time.monotonic()))
    for proc in procs:
        if proc.is_alive():
            proc.kill()
    if manager is not None:
        manager.join(1.0)
    if manager is None or not manager.is_alive():
        return [proc.exitcode for proc in procs]
    for proc in procs:
        proc.join(max(0.0, deadline - time.monotonic()) + 1.0)
    return [proc.exitcode for proc in procs]
