"""A pool worker killed while it sends a result (workers.watch_pool): the pool breaks, every
pending future fails, and the executor's manager thread ends, instead of all three waiting
forever on the half-written message."""

import multiprocessing as mp
import os
import signal
import struct
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import pytest

from uvs_cli.workers import WEDGE_S, stop_pool, watch_pool


def _nap(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


def _die_mid_result() -> None:
    """What a worker killed while sending a result over 16 kB leaves behind: the result pipe's
    write lock taken, the message's length and a first piece of it written, and no more."""
    results = sys._getframe(1).f_locals["result_queue"]  # the caller is the executor's worker loop
    results._wlock.acquire()
    results._writer._send(struct.pack("!i", 1 << 20) + b"\0" * 4096)
    os.kill(os.getpid(), signal.SIGKILL)


def _started_pool(method: str) -> ProcessPoolExecutor:
    pool = ProcessPoolExecutor(2, mp_context=mp.get_context(method))
    pids = set()
    deadline = time.monotonic() + 60
    while len(pids) < 2 and time.monotonic() < deadline:  # both workers up and idle
        pids |= set(pool.map(_nap, [0.05] * 4))
    assert len(pids) == 2
    return pool


@pytest.mark.parametrize("method", ["fork", "forkserver"])
def test_a_worker_killed_mid_result_breaks_the_pool(method):
    pool = _started_pool(method)
    watch_pool(pool)
    manager = pool._executor_manager_thread
    other = pool.submit(_nap, 30)  # the other worker is busy: then blocked on the lock
    time.sleep(0.1)
    victim = pool.submit(_die_mid_result)
    t0 = time.monotonic()
    for fut in (victim, other):
        with pytest.raises(BrokenProcessPool):
            fut.result(timeout=30)
    assert time.monotonic() - t0 < 3 * WEDGE_S + 5
    codes = stop_pool(pool, 5.0, interrupted=False)
    assert -signal.SIGKILL in codes, codes
    assert all(c is not None for c in codes), codes
    manager.join(5)
    assert not manager.is_alive()  # interpreter exit joins it


UNWATCHED = """
import sys, time
sys.path.insert(0, sys.argv[1])
import multiprocessing as mp
from concurrent.futures import TimeoutError as FutureTimeout
import test_workers_killed as t
pool = t._started_pool("fork")
fut = pool.submit(t._die_mid_result)
try:
    fut.result(timeout=5)
except FutureTimeout:
    print("hung", pool._executor_manager_thread.is_alive(), flush=True)
else:
    print("no")
for proc in pool._processes.values():  # the other worker would outlive us, holding stdout
    proc.kill()
import os
os._exit(0)
"""


@pytest.mark.slow   # 5 s: the stdlib hang the watch exists for, shown; CI runs it
def test_without_the_watch_the_executor_waits_forever():
    """The cause, on this Python: unwatched, the future neither ends nor fails, and the manager
    thread (which interpreter exit joins) is still waiting on the pipe."""
    out = subprocess.run([sys.executable, "-c", UNWATCHED, os.path.dirname(__file__)],
                         capture_output=True, text=True, timeout=120)
    if out.stdout.split() == ["no"]:
        pytest.skip("this Python's executor no longer waits forever on a half-sent result")
    assert out.stdout.split() == ["hung", "True"], out.stderr
