"""replay.execution.ordered_map with a real process pool: values in task order, and a task
marked ``here`` run in this process whatever room the pool has (the first segment's
measurement, which the consumer waits on next)."""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor

from uvs_cli.replay.execution import Task, ordered_map


class _Up:
    ready = True


def _pid_of(k: int) -> tuple[int, int]:
    return k, os.getpid()


def test_a_task_marked_here_runs_in_this_process_and_order_is_kept():
    with ProcessPoolExecutor(max_workers=2) as pool:
        tasks = (Task(_pid_of, _pid_of, (k,), here=k == 0) for k in range(8))
        got = list(ordered_map(tasks, pool, _Up(), window=4, max_in_pool=4))
    assert [k for k, _ in got] == list(range(8))
    assert got[0][1] == os.getpid()
    assert all(pid != os.getpid() for _, pid in got[1:])
