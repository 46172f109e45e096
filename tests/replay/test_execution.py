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


def _slow(k: int) -> int:
    import time

    time.sleep(0.02)
    return k


def test_the_window_bounds_the_tasks_held_by_weight():
    """Tasks of three segments count three against the window: no more segments are held in
    flight than with one a task (the replay's memory does not grow with its grouping). The
    tasks are read lazily: how many were read, less the values handed out, is what is held."""
    read: list[int] = []

    def tasks(weight: int):
        for k in range(12):
            read.append(k)
            yield Task(_slow, _slow, (k,), weight=weight)

    with ProcessPoolExecutor(max_workers=2) as pool:
        for weight, most in ((1, 6), (3, 2)):
            read.clear()
            held = [len(read) - n for n, value in enumerate(ordered_map(tasks(weight), pool, _Up(), window=6))]
            assert max(held) == most, (weight, held)


def _slow_pid(k: int) -> tuple[int, int]:
    import time

    time.sleep(0.3)     # not done before the next task is read: the pool stays full
    return _pid_of(k)


def test_a_task_after_pool_runs_here_once_the_tasks_after_it_are_in_the_pool():
    """The log's first frame is stepped here while the workers already track what follows: a
    task ``after_pool`` runs in this process, after the tasks read behind it were submitted
    (as many as the pool may hold), and before this process runs any other task itself; its
    value is still handed out first. With no pool it runs at once."""
    submitted: list[int] = []

    class Pool(ProcessPoolExecutor):
        def submit(self, fn, /, *args, **kwargs):  # type: ignore[override]
            submitted.append(args[0])
            return super().submit(fn, *args, **kwargs)

    seen_at: list[list[int]] = []

    def first(k: int) -> tuple[int, int]:
        seen_at.append(list(submitted))
        return k, os.getpid()

    with Pool(max_workers=2) as pool:
        tasks = [Task(_pid_of, first, (0,), after_pool=True)] + [Task(_slow_pid, _pid_of, (k,)) for k in range(1, 8)]
        got = list(ordered_map(iter(tasks), pool, _Up(), window=10, max_in_pool=3))
    assert [k for k, _ in got] == list(range(8))
    assert got[0][1] == os.getpid()
    # the three the pool may hold went first; task 4 found it full, so this process ran 0, then 4
    assert seen_at == [[1, 2, 3]], seen_at
    assert [k for k, pid in got if pid == os.getpid()][:2] == [0, 4]
    submitted.clear()
    got = list(ordered_map(iter(tasks), None, _Up(), window=10))
    assert [k for k, _ in got] == list(range(8)) and submitted == []


def test_primed_hands_out_primed_once_the_pool_is_filled_and_before_waiting():
    """``primed``: the consumer gets PRIMED as soon as the tasks that fit are in the pool, before
    any value is waited for or any task run here (the replay detects the desired image then);
    the values follow in order. With no pool, PRIMED comes before the first task is run."""
    from uvs_cli.replay.execution import PRIMED

    with ProcessPoolExecutor(max_workers=2) as pool:
        tasks = (Task(_slow_pid, _pid_of, (k,)) for k in range(6))
        it = ordered_map(tasks, pool, _Up(), window=10, max_in_pool=4)
        got = list(ordered_map((Task(_slow_pid, _pid_of, (k,)) for k in range(6)), pool, _Up(), window=10,
                               max_in_pool=4, primed=True))
        assert got[0] is PRIMED and [k for k, _ in got[1:]] == list(range(6))
        # the four the pool may hold went there; the other two ran here, after PRIMED
        assert [k for k, pid in got[1:] if pid == os.getpid()] == [4, 5]
        assert [k for k, _ in it] == list(range(6))
    ran: list[int] = []

    def local(k: int) -> int:
        ran.append(k)
        return k
    it = ordered_map((Task(local, local, (k,)) for k in range(3)), None, _Up(), window=10, primed=True)
    assert next(it) is PRIMED and ran == []
    assert list(it) == [0, 1, 2]
