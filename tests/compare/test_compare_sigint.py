"""Ctrl-C or SIGTERM stops a real `uvs compare --jobs 2` at once: the cases already handed to the
workers are dropped, not finished (a chunk of them takes seconds), and stderr is the one line."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest
import yaml

from uvs_testing import ROOT, WORKER_KILLED, pool_workers, signal_and_wait, uvs_cmd

STUDY = ROOT / "fixtures" / "compare" / "study.yaml"


def _group_size(pgid: int) -> int:
    n = 0
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            n += int(fields[2]) == pgid  # field 5 of stat: the process group
    return n


def _start_study(tmp_path):
    """A real `uvs compare --jobs 2` of a long study in its own process group, once its two
    workers run (main, resource tracker, fork server and the workers: five processes)."""
    study = yaml.safe_load(STUDY.read_text())
    study["seeds"] = 40  # 3600 runs: each worker's chunk alone is tens of seconds of work
    cfg = tmp_path / "study.yaml"
    cfg.write_text(yaml.safe_dump(study))
    out = tmp_path / "results"
    proc = subprocess.Popen(uvs_cmd() + ["compare", "-c", str(cfg), "-o", str(out), "--jobs", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while _group_size(proc.pid) < 5 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    if proc.poll() is not None or _group_size(proc.pid) < 5:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("the study did not start its workers: " + proc.communicate()[1].decode())
    time.sleep(0.5)  # into the chunks
    return proc, out


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="counts the run's processes in /proc")
@pytest.mark.parametrize("sig, group, code, line", [
    (signal.SIGINT, False, 130, "uvs: interrupted"),   # kill -INT to the main process alone
    (signal.SIGTERM, True, 143, "uvs: terminated"),    # docker stop, systemd: every process
])
def test_a_signal_stops_the_study_without_finishing_the_cases_in_flight(tmp_path, sig, group, code, line):
    proc, out = _start_study(tmp_path)
    # the cases in flight would take > 20 s more; a stop that waits for them fails here
    assert signal_and_wait(proc, sig, group, timeout=20) == code
    assert proc.communicate()[1].decode().splitlines() == [line]
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="counts the run's processes in /proc")
def test_a_killed_study_leaves_no_worker_behind(tmp_path):
    """SIGKILL gives the main process no chance to stop its pool: the workers must notice alone
    (each would otherwise wait on its call queue forever, and keep the fork server alive)."""
    proc, _ = _start_study(tmp_path)
    proc.kill()
    proc.wait(timeout=60)
    deadline = time.monotonic() + 20
    while _group_size(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = _group_size(proc.pid)
    if left:
        os.killpg(proc.pid, signal.SIGKILL)
    assert left == 0


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="counts the run's processes in /proc")
def test_a_worker_killed_mid_study_ends_it_in_one_line(tmp_path):
    proc, out = _start_study(tmp_path)
    worker = pool_workers(proc.pid)[0]
    assert signal_and_wait(proc, signal.SIGKILL, False, timeout=60, pid=worker) == 3
    assert proc.communicate()[1].decode().splitlines() == [WORKER_KILLED]
    assert not out.exists() or not any(out.iterdir())
