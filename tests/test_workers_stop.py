"""workers.stop_pool after a worker was killed: the exit codes it returns say how each ended."""

import multiprocessing as mp
import os
import signal
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import pytest

from uvs_cli.workers import stop_pool


def _nap(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


# forkserver: twelve fork-server pools, the slow half; CI runs it
@pytest.mark.parametrize("method", ["fork", pytest.param("forkserver", marks=pytest.mark.slow)])
def test_a_worker_killed_by_sigkill_is_reported_as_such_every_time(method):
    # The executor's manager thread joins the workers of a broken pool while stop_pool runs.
    # Both reading one worker's status at once left the loser without it (None for a forked
    # worker, 255 for a fork-server one), and "killed by SIGKILL" became "ended abruptly".
    # The race is rare (about 1 in 100 under load), hence the repeats.
    for _ in range(12):
        pool = ProcessPoolExecutor(2, mp_context=mp.get_context(method))
        assert len(set(pool.map(_nap, [0.05] * 4))) >= 1  # both workers up
        running = [pool.submit(_nap, 30) for _ in range(2)]
        time.sleep(0.05)
        victim = sorted(pool._processes)[0]
        os.kill(victim, signal.SIGKILL)
        with pytest.raises(BrokenProcessPool):
            running[0].result(timeout=60)
        codes = stop_pool(pool, 5.0, interrupted=False)
        assert -signal.SIGKILL in codes, codes
        assert all(c is not None for c in codes), codes
