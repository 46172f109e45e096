"""How the replay runs, apart from what it computes: an ordered, bounded parallel map over any
function (worker processes, their warm-up) and the writer thread.

Why: decoding, detection and reconstruction of a frame (or of a segment of frames) depend on
nothing else, and are the expensive part, so they run in a pool of worker processes; the rest
is sequential and consumes their results strictly in order. At most ``window`` tasks are in
flight and the writer's queue is bounded, so memory is bounded by those, not by the log.

Knows nothing of images: the tasks are plain picklable functions. (Start methods, signals and
the stopping of workers: uvs_cli.workers.)
"""

from __future__ import annotations

import gc
import queue
import signal
import threading
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator, Protocol, Sequence

from uvs_cli.errors import WorkerDied
from uvs_cli.workers import fork_context, fork_is_safe, forkserver_context, stop_pool, watch_pool

__all__ = ["Task", "ordered_map", "PRIMED", "HeldCopies", "worker_pool", "no_pool", "WarmUp", "WriterThread", "writer_thread",
           "STOP_GRACE_S"]

STOP_GRACE_S = 5.0  # after Ctrl-C, how long workers may take to finish their current task
FORK_READY_S = 1.0  # how long the main process waits for its first forked worker to answer
DISCARD_JOIN_S = 5.0  # after an exception, how long the writer thread may take to notice


class Ready(Protocol):
    @property
    def ready(self) -> bool: ...


# ---------------------------------------------------------------- the ordered map

@dataclass(frozen=True)
class Task:
    """One call: ``remote(*args)`` in a worker (picklable), or ``local(*args)`` in this
    process; both give the same value. ``here``: run it in this process whatever the pool
    holds (a task the consumer waits on next, which the pool would queue behind others).
    ``weight``: what it counts for against ordered_map's bounds (a task of three segments holds
    three segments' frames in flight)."""
    remote: Callable[..., Any]
    local: Callable[..., Any]
    args: tuple[Any, ...]
    here: bool = False
    weight: int = 1
    # run here, but once the tasks after it are in the pool (as many as its bounds let in): a
    # value the consumer wants first, whose workers would otherwise wait while it is computed
    after_pool: bool = False


def done(value: Any) -> Future[Any]:
    f: Future[Any] = Future()
    f.set_result(value)
    return f


PRIMED = object()   # what ordered_map(primed=True) hands out once the pool holds what it may


def ordered_map(tasks: Iterable[Task], pool: ProcessPoolExecutor | None, warm: Ready,
                window: int, max_in_pool: int | None = None, primed: bool = False) -> Iterator[Any]:
    """The tasks' values, in task order. A task goes to the pool once it is up (``warm.ready``)
    while the tasks there not yet done weigh less than ``max_in_pool`` (None: no limit);
    otherwise this process runs it at once, so no core idles while work is queued (at
    start-up, while the workers are still starting, above all). A task ``after_pool`` is run
    here too, but only once the tasks read after it are handed to the pool: when its value is
    the next to hand out, or before this process runs another task itself. Done values are
    handed out as soon as the ones before them are; the tasks held weigh less than ``window``,
    whatever their sizes (Task.weight). ``tasks`` is read lazily, one task after each value
    handed out at most, so a task may depend on what the consumer saw so far. With ``primed``,
    PRIMED is handed out once, the first time this would wait for a value or run a task itself:
    the pool holds what it may then, and the consumer can do other work before the values."""
    pending: deque[tuple[Future[Any], bool, int]] = deque()
    deferred: list[tuple[Future[Any], Task]] = []
    held = 0
    announced = not primed

    def run_deferred() -> None:
        for f, task in deferred:
            f.set_result(task.local(*task.args))
        deferred.clear()

    def announce() -> Iterator[Any]:
        """PRIMED, the first time this is about to wait or to run a task here (``primed``)."""
        nonlocal announced
        if not announced:
            announced = True
            yield PRIMED

    def head() -> Any:
        f, _, w = pending.popleft()
        nonlocal held
        held -= w
        if deferred and deferred[0][0] is f:
            run_deferred()
        return f.result()

    for task in tasks:
        in_pool = sum(w for f, remote, w in pending if remote and not f.done())
        to_pool = pool is not None and warm.ready and (max_in_pool is None or in_pool < max_in_pool)
        if to_pool and task.after_pool:
            f: Future[Any] = Future()
            deferred.append((f, task))
            pending.append((f, False, task.weight))
        elif to_pool and not task.here:
            pending.append((pool.submit(task.remote, *task.args), True, task.weight))  # type: ignore[union-attr]
        else:
            yield from announce()
            run_deferred()      # the values before this one come first
            pending.append((done(task.local(*task.args)), False, task.weight))
        held += task.weight
        while pending and pending[0][0].done():
            yield head()
        while pending and held >= window:
            yield from announce()
            yield head()
    yield from announce()
    run_deferred()
    while pending:
        yield head()


# ---------------------------------------------------------------- the pool

def _mp_context(preload: Sequence[str] = (), family: str | None = None, warmed: bool = False) -> Any:
    """The workers' start method: see uvs_cli.workers (fork when fork_is_safe, else the fork
    server, one BLAS thread, importing ``preload`` once for them all). Forked workers get what
    the main process has imported: unless it has run a task already (``warmed``: what that
    needed is what the workers need), the modules of ``preload`` that a log of ``family`` needs
    are imported here first, once, instead of in every worker on its first task."""
    if not fork_is_safe():
        return forkserver_context(preload)
    import importlib

    skip = {"ros1": "ros2_humble", "ros2": "ros1_noetic"}.get(family or "", "")
    for name in () if warmed else preload:
        if not skip or not name.endswith(skip):
            try:
                importlib.import_module(name)
            except ImportError:
                pass
    # Objects that exist now are shared with the workers page by page; the cyclic collector
    # would otherwise visit (and so write, and so copy) every one of them in each process
    gc.freeze()
    return fork_context()  # type: ignore[no-untyped-call]  # uvs_cli.workers is not typed yet


@contextmanager
def worker_pool(jobs: int, initializer: Callable[..., None], initargs: tuple[Any, ...],
                preload: Sequence[str] = (), family: str | None = None, warmed: bool = False
                ) -> Iterator[tuple[ProcessPoolExecutor, "WarmUp"]]:
    """A process pool that stops promptly on any exception (Ctrl-C and SIGTERM included):
    queued work is cancelled and the tasks already handed to a worker (at most two each) are
    finished. Only a worker still busy STOP_GRACE_S later is killed (stop_pool): one killed while
    sending its result leaves half a message in the result pipe, and the executor's manager
    thread then blocks a normal interpreter exit forever.
    A worker that dies (or fails to start) surfaces as BrokenProcessPool instead of a hang."""
    ctx = _mp_context(preload, family, warmed)
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=initializer,
                               initargs=initargs)
    warm = WarmUp(pool, jobs, forked=ctx.get_start_method() == "fork")
    watch_pool(pool)  # after WarmUp's first submit: a fork pool has forked before this thread
    try:
        yield pool, warm
    except BaseException as exc:
        warm.join(STOP_GRACE_S)  # its submit() may still be starting workers stop_pool must see
        codes = stop_pool(pool, STOP_GRACE_S, interrupted=isinstance(exc, KeyboardInterrupt))
        if isinstance(exc, BrokenProcessPool):
            raise WorkerDied(codes) from None
        raise
    else:
        pool.shutdown(wait=True)
    finally:
        if ctx.get_start_method() == "fork":
            gc.unfreeze()  # what _mp_context froze for the forked workers is collectable again


class NeverReady:
    """The warm-up of no pool: every task runs in this process."""
    ready = False


@contextmanager
def no_pool() -> Iterator[tuple[None, NeverReady]]:
    """jobs=0: no workers. A warm-up that is never ready makes the main process run every task
    itself: the same function, so the same numbers (a batch task, or a Dask worker, whose
    processes may not start children of their own)."""
    yield None, NeverReady()


def _ping() -> None:
    """A no-op task: submitting it starts a worker (and the fork server) ahead of need."""


class WarmUp:
    """Start the fork server and the workers in the background: their imports overlap with the
    main process opening the log and looking for the desired image. Until the first worker
    answers, the main process runs the first tasks itself (same function, same numbers)
    rather than wait with a core idle."""

    def __init__(self, pool: ProcessPoolExecutor, jobs: int, forked: bool) -> None:
        self._pings: list[Future[None]] = []
        self._ready = False
        if forked:
            # forked now, from this thread (a fork from another thread could copy a lock this
            # one holds): the first submit starts every worker, in milliseconds. With SIGINT and
            # SIGTERM blocked: a child inherits this process's handlers, and a Ctrl-C to the
            # process group before its worker_started would raise KeyboardInterrupt in it, a
            # dead worker (exit 3) instead of an interrupted run (130). worker_started unblocks
            # SIGTERM; a signal sent to this process meanwhile waits until the mask is restored.
            mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
            try:
                self._pings = [pool.submit(_ping) for _ in range(jobs)]
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            self._thread = threading.Thread(target=lambda: None, name="uvs-pool-warm-up")
            self._thread.start()
            # a forked worker answers within milliseconds: wait for it, or the main process
            # takes the first segment itself and the workers idle through it (0.16-0.3 s)
            wait(self._pings, timeout=FORK_READY_S, return_when=FIRST_COMPLETED)
            return

        def run() -> None:
            try:
                for _ in range(jobs):
                    self._pings.append(pool.submit(_ping))
            except RuntimeError:  # the pool was shut down first (bad input found meanwhile)
                pass

        # Not a daemon: the executor's manager thread, started by the first submit(), inherits
        # this thread's daemon flag. A daemon manager frees the pool's queues as it dies, and
        # interpreter exit does not wait for that, so a semaphore could be unlinked but never
        # unregistered: the resource tracker's "leaked semaphore" warnings after a failed run.
        self._thread = threading.Thread(target=run, name="uvs-pool-warm-up", daemon=False)
        self._thread.start()

    def join(self, timeout: float) -> None:
        self._thread.join(timeout)

    @property
    def ready(self) -> bool:
        if not self._ready:
            self._ready = any(f.done() for f in list(self._pings))
        return self._ready


# ---------------------------------------------------------------- the writer thread

class WriterThread:
    """Calls on a writer run in one thread, in call order, so the chunk compression (zstd/lz4
    release the GIL) and message encoding overlap with the servo loop instead of adding to it.
    What may wait is bounded, however long the log: at most ``heavy`` copies of input messages
    (a raw image each) and ``light`` other calls (the derived messages, a few kB each). The
    derived messages get their own, larger bound so that the servo loop never stops for the
    writer while the writer copies the input or syncs the file: it would stop handing out work
    to the workers meanwhile. Once the workers have done the rest of a long log the servo loop
    outruns the writer, so what waits is kept small: the annotations and the quality record are
    encoded before they are queued, where the writer can (a few kB a frame, not ~40 kB of
    dicts), and at most 1024 derived messages (256 frames) wait. The writer's ``sync_some()``
    runs after every call."""

    def __init__(self, writer: Any, heavy: int = 16, light: int = 1024) -> None:
        self._w = writer
        self._q: queue.Queue[tuple[Callable[..., Any], tuple[Any, ...], bool] | None] = queue.Queue()
        self._room = {True: threading.BoundedSemaphore(heavy), False: threading.BoundedSemaphore(light)}
        self._error: BaseException | None = None
        self._discard = False
        self._thread = threading.Thread(target=self._run, name="uvs-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                # polled, not a bare get(): a Ctrl-C landing inside the main thread's put() can
                # lose the wake-up, and then a blocking get() never returns (caught in a stack
                # dump: main joining this thread, this thread waiting on an empty-looking queue)
                item = self._q.get(timeout=0.1)
            except queue.Empty:
                if self._discard:
                    return
                continue
            if item is None:
                return
            fn, args, heavy = item
            self._room[heavy].release()
            if self._error is not None or self._discard:
                continue
            try:
                fn(*args)
                self._w.sync_some()     # put the file on disk as it grows (OutputWriter)
            except BaseException as ex:  # noqa: BLE001 - re-raised in the main thread
                self._error = ex

    def _call(self, fn: Callable[..., Any], *args: Any, heavy: bool = False) -> None:
        room = self._room[heavy]
        while True:
            if self._error is not None:
                raise self._error
            # polled, as in _run: the writer may fail (and stop taking calls) meanwhile
            if room.acquire(timeout=0.1):
                break
        self._q.put((fn, args, heavy))

    def copy(self, raw: Any) -> None:
        """The writer's ``copy(raw)``: an input message, counted against the ``heavy`` bound."""
        self._call(self._w.copy, raw, heavy=True)

    def call(self, fn: Callable[..., Any], *args: Any) -> None:
        """Any call on the writer, in order with the others (the input copied as it is)."""
        self._call(fn, *args)

    def write_cmd(self, *args: Any) -> None:
        self._call(self._w.write_cmd, *args)

    def write_state(self, *args: Any) -> None:
        self._call(self._w.write_state, *args)

    def write_annotations(self, stamp_ns: int, log_time_ns: int, ann: Any) -> None:
        # encoded here where the writer can (a few kB wait, not ~30 kB of dicts): the servo
        # loop runs ahead of the writer at the end of a long log
        made = getattr(self._w, "annotations_message", None)
        self._call(self._w.write_annotations, stamp_ns, log_time_ns, made(ann) if made else ann)

    def write_quality(self, log_time_ns: int, status: Any) -> None:
        made = getattr(self._w, "quality_message", None)
        self._call(self._w.write_quality, log_time_ns, made(status) if made else status)

    def write_camera_info(self, *args: Any) -> None:
        self._call(self._w.write_camera_info, *args)

    def finish(self, discard: bool = False) -> None:
        """Wait until every queued call ran (or, with ``discard``, drop what is left)."""
        self._discard = discard
        if discard:  # after an exception: never wait on the writer
            # and never touch the queue: a Ctrl-C that landed inside the main thread's put()
            # can leave the queue's lock held for good, and a put here then blocks forever
            # (caught in a stack dump: this put and the writer's get both waiting on that lock).
            # The writer polls _discard, so it stops by itself unless that lock holds it too
            # (a daemon thread: it does not keep the process alive)
            self._thread.join(DISCARD_JOIN_S)
            return
        self._q.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error


class HeldCopies:
    """The input's messages, read ahead of the frames, handed to the writer in step with them:
    before a frame's derived messages, those read up to its image (``release_frame``), and the
    rest at the end (``release_all``). How far ahead the reading runs depends on the pool's
    timing; what OUT holds between two frames, and so its bytes, does not (any -j, any load).
    Held are only the messages of the frames in flight and those between them."""

    def __init__(self, writer: WriterThread, topic: str) -> None:
        self._writer, self._topic = writer, topic
        self._held: deque[Any] = deque()

    def add(self, raw: Any) -> None:
        """A message as it is read (the reader's order)."""
        self._held.append(raw)

    def release_frame(self) -> None:
        """The messages up to the next image of the topic, that image included."""
        while self._held:
            raw = self._held.popleft()
            self._writer.copy(raw)
            if raw.topic == self._topic:
                return

    def release_all(self) -> None:
        while self._held:
            self._writer.copy(self._held.popleft())


@contextmanager
def writer_thread(writer: Any) -> Iterator[WriterThread]:
    wt = WriterThread(writer)
    try:
        yield wt
    except BaseException:
        wt.finish(discard=True)  # before OutputWriter deletes the file under the thread
        raise
    wt.finish()
