"""The replay's worker pool runs one BLAS thread per worker and leaves the caller's environment
as it was (uvs_cli.workers). In a fresh interpreter: the fork server is one per process, and an
earlier test may have started it already."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from uvs_cli.workers import WORKER_ENV

TARGET = Path(__file__).resolve().parents[1] / "fixtures" / "targets" / "two_face_charuco.yaml"
PROBE = f"""
import json, os
from uvs_cli.replay.frames import frame_pool as _worker_pool
if __name__ == "__main__":
    before = dict(os.environ)
    with _worker_pool(1, {str(TARGET)!r}) as (pool, _):
        seen = {{k: pool.submit(os.getenv, k).result(timeout=60) for k in {sorted(WORKER_ENV)!r}}}
    print(json.dumps({{"seen": seen, "unchanged": dict(os.environ) == before}}))
"""


@pytest.mark.parametrize("user_value", [None, "2"])
def test_workers_get_one_blas_thread_and_the_parent_keeps_its_environment(tmp_path, user_value):
    env = {k: v for k, v in os.environ.items() if k not in WORKER_ENV}
    if user_value is not None:
        env["OMP_NUM_THREADS"] = user_value  # the user's own choice wins
    script = tmp_path / "probe.py"
    script.write_text(PROBE)
    out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True,
                         timeout=120, check=True).stdout
    res = json.loads(out.strip().splitlines()[-1])
    assert res["unchanged"]
    assert res["seen"] == {k: (user_value if user_value and k == "OMP_NUM_THREADS" else v)
                           for k, v in WORKER_ENV.items()}


NICE_PROBE = f"""
import json, os
from uvs_cli.replay.frames import frame_pool as _worker_pool
if __name__ == "__main__":
    with _worker_pool(2, {str(TARGET)!r}) as (pool, _):
        seen = sorted(pool.submit(os.nice, 0).result(timeout=60) for _ in range(4))
    print(json.dumps({{"main": os.nice(0), "workers": seen}}))
"""


def test_the_workers_yield_to_the_main_process_whose_chain_they_wait_on(tmp_path):
    """The replay's workers run WORKER_NICE above the main process (capped at 19, the lowest
    priority), and the main process keeps its own."""
    from uvs_cli.replay.frames import WORKER_NICE

    script = tmp_path / "probe.py"
    script.write_text(NICE_PROBE)
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                         check=True).stdout
    res = json.loads(out.strip().splitlines()[-1])
    assert WORKER_NICE > 0 and res["main"] == os.nice(0)
    assert set(res["workers"]) == {min(19, res["main"] + WORKER_NICE)}


def test_the_pool_starts_no_daemon_thread_that_frees_its_semaphores():
    """Interpreter exit waits for non-daemon threads only. The executor's manager thread holds
    the pool's queues (named semaphores) and frees them as it ends: were it a daemon (it inherits
    the flag of the thread whose submit() starts it: the warm-up's), a run ending right then
    left a semaphore unlinked but not unregistered, and the resource tracker printed two
    'leaked semaphore' warnings after uvs's one-line error (seen in CI on a failed write)."""
    import threading
    import time

    from uvs_cli.replay.frames import frame_pool as _worker_pool

    before = set(threading.enumerate())
    with _worker_pool(1, TARGET) as (_, warm):
        deadline = time.monotonic() + 60
        while not warm.ready and time.monotonic() < deadline:
            time.sleep(0.01)
        assert warm.ready
        started = set(threading.enumerate()) - before
    # mp.Queue's feeder thread is a daemon by design; the manager thread joins it before ending.
    # workers.watch_pool's thread is a daemon by design too: it frees no semaphore (it only
    # signals workers and closes this process's copy of the result pipe's write end)
    daemons = sorted(t.name for t in started
                     if t.daemon and t.name not in ("QueueFeederThread", "uvs-pool-watch"))
    assert started and daemons == []


INTERRUPT_PROBE = f"""
import json, os, time, weakref
from uvs_cli.replay.frames import frame_pool as _worker_pool
from uvs_cli.workers import release_semaphores
if __name__ == "__main__":
    try:
        with _worker_pool(1, {str(TARGET)!r}) as (pool, warm):
            while not warm.ready:
                time.sleep(0.01)
            queues = [pool._call_queue, pool._result_queue]
            names = [lock._semlock.name for q in queues for lock in vars(q).values()
                     if hasattr(lock, "_semlock")]
            refs = [weakref.ref(q) for q in queues]
            manager = weakref.ref(pool._executor_manager_thread)
            del queues
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        pass
    deadline = time.monotonic() + 30
    while manager() is not None and time.monotonic() < deadline:
        time.sleep(0.01)
    kept = [r() is not None for r in refs]
    release_semaphores()
    left = [n for n in names if os.path.exists("/dev/shm/sem." + n.lstrip("/"))]
    print(json.dumps({{"manager_gone": manager() is None, "kept": kept, "n": len(names), "left": left}}), flush=True)
    os._exit(130)  # as the CLI leaves after Ctrl-C
"""


def test_after_ctrl_c_the_main_thread_releases_the_pools_semaphores(tmp_path):
    """After Ctrl-C the CLI leaves with os._exit. The pool's queues must then outlive its manager
    thread, or that thread frees them (unlinking their semaphores) while the main one exits: in
    one run of the suite under load, a semaphore unlinked but never unregistered made the resource
    tracker print 'leaked semaphore' warnings under 'uvs: interrupted'. Kept, they are released
    by release_semaphores, in the main thread: every name unlinked, and the tracker silent."""
    script = tmp_path / "probe.py"
    script.write_text(INTERRUPT_PROBE)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 130, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["manager_gone"] and res["kept"] == [True, True]
    assert res["n"] == 5 and res["left"] == []  # the queues' locks and semaphore, all unlinked
    assert r.stderr == ""
