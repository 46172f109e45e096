"""A real Dask cluster for the tests: `dask scheduler` and `dask worker` processes on 127.0.0.1,
ephemeral ports, each worker one process with one thread. Skips without the cluster extra,
except in CI (CI=true), where the extra is installed and a skip would hide the tests."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import pytest


def require_distributed():
    try:
        import distributed
    except ImportError:
        if os.environ.get("CI"):
            pytest.fail("dask distributed is not installed (the cluster extra): .ci/run installs it")
        pytest.skip("needs the cluster extra (dask distributed)")
    return distributed


def _dask() -> str:
    exe = Path(sys.executable).parent / "dask"
    return str(exe) if exe.exists() else "dask"


class Cluster:
    def __init__(self, address: str, scheduler: subprocess.Popen, workers: list[subprocess.Popen]):
        self.address, self.scheduler, self.workers = address, scheduler, workers

    def worker_pids(self) -> list[int]:
        """The pids of every process under the `dask worker` commands (their worker processes)."""
        from uvs_testing import _parents

        parents = _parents()
        mine = {n.pid for n in self.workers}
        grew = True
        while grew:
            more = {p for p, pp in parents.items() if pp in mine} - mine
            grew = bool(more)
            mine |= more
        return sorted(mine - {n.pid for n in self.workers})

    def tasks_on_scheduler(self) -> int:
        distributed = require_distributed()
        with distributed.Client(self.address, timeout=10) as c:
            return c.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))

    def wait_for_workers(self, n: int, timeout: float = 120) -> None:
        distributed = require_distributed()
        with distributed.Client(self.address, timeout=30) as c:
            c.wait_for_workers(n, timeout=timeout)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(timeout=30)


@contextmanager
def dask_cluster(tmp: Path, n_workers: int = 2) -> Iterator[Cluster]:
    require_distributed()
    tmp.mkdir(parents=True, exist_ok=True)
    sched_file = tmp / "scheduler.json"
    common = dict(stdout=open(tmp / "scheduler.log", "wb"), stderr=subprocess.STDOUT,
                  start_new_session=True)
    sched = subprocess.Popen([_dask(), "scheduler", "--host", "127.0.0.1", "--port", "0",
                              "--no-dashboard", "--scheduler-file", str(sched_file)], **common)
    workers: list[subprocess.Popen] = []
    try:
        deadline = time.monotonic() + 120
        while not sched_file.exists() or not sched_file.read_text().strip():
            if sched.poll() is not None or time.monotonic() > deadline:
                pytest.fail("dask scheduler did not start: " + (tmp / "scheduler.log").read_text())
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        for k in range(n_workers):
            log = open(tmp / f"worker{k}.log", "wb")
            workers.append(subprocess.Popen(
                [_dask(), "worker", address, "--nworkers", "1", "--nthreads", "1", "--host", "127.0.0.1",
                 "--no-dashboard", "--local-directory", str(tmp / f"w{k}")],
                stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        cluster = Cluster(address, sched, workers)
        if n_workers:
            cluster.wait_for_workers(n_workers)
        yield cluster
    finally:
        for p in workers + [sched]:
            _stop(p)
