"""Ctrl-C or SIGTERM in the middle of a real `uvs replay` leaves no OUT, no temporary file, no
worker, and one line on stderr; so does a worker killed mid-run, at any moment."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time

import pytest

from uvs_testing import (ROOT, WORKER_KILLED, final_lines, group_alive, make_golden, pool_workers, signal_and_wait,
                         uvs_cmd)


def _start_replay(tmp_path):
    """A real `uvs replay --jobs 2` of 200 frames in its own process group, once it is writing."""
    mg = make_golden()
    # 4 rendered views, each written 50 times: 200 frames, long enough to interrupt for sure
    log = mg.render_log(tmp_path / "long.mcap", n=4, repeat=50, extra_topic=False).path
    cfg = mg.write_config(tmp_path / "config.yaml", desired="first")
    out = tmp_path / "long.uvs.mcap"
    proc = subprocess.Popen(uvs_cmd() + ["replay", str(log), "-c", str(cfg), "-o", str(out), "--jobs", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            # a test runner started in the background inherits SIGINT ignored;
                            # the user at a terminal does not
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    tmp = []
    while time.monotonic() < deadline and proc.poll() is None:
        tmp = [p for p in tmp_path.iterdir() if p.name.endswith(".tmp") and p.stat().st_size > 0]
        if tmp:  # the writer has flushed its first chunk: frames are being processed
            break
        time.sleep(0.02)
    if not tmp or proc.poll() is not None:
        proc.kill()
        pytest.fail("replay finished (or failed) before it could be interrupted: "
                    + proc.communicate(timeout=30)[1].decode())
    return proc, out


def _stderr_and_group_gone(proc) -> bytes:
    """stderr up to EOF, which comes only once no worker or fork server holds the pipe (a
    timeout here fails the test instead of hanging it); then the whole process group is gone."""
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("processes of the replay kept its stderr open 30 s after it ended")
    deadline = time.monotonic() + 15
    while group_alive(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not group_alive(proc.pid)
    return err


SLOW = pytest.mark.slow  # a 200-frame replay each: the default run keeps Ctrl-C; CI runs all


@pytest.mark.parametrize("sig, group, code, line", [
    pytest.param(signal.SIGINT, False, 130, "uvs: interrupted", marks=SLOW),   # kill -INT
    (signal.SIGINT, True, 130, "uvs: interrupted"),    # Ctrl-C at a terminal: every process of the run
    pytest.param(signal.SIGTERM, False, 143, "uvs: terminated", marks=SLOW),   # a cancelled CI job, timeout(1)
    pytest.param(signal.SIGTERM, True, 143, "uvs: terminated", marks=SLOW),    # docker stop, systemd
])
def test_a_signal_mid_run_leaves_no_output(tmp_path, sig, group, code, line):
    proc, out = _start_replay(tmp_path)
    assert signal_and_wait(proc, sig, group, timeout=60) == code
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    # one line, and nothing after it: no traceback, no resource tracker 'leaked semaphore' warning
    # and the output it did not write, named as given
    assert final_lines(_stderr_and_group_gone(proc)) == [f"{line}: {out} not written"]


def test_killed_replay_leaves_no_worker_behind(tmp_path):
    """SIGKILL gives the main process no chance to stop its pool: the workers must notice alone."""
    proc, out = _start_replay(tmp_path)
    proc.kill()
    proc.wait(timeout=60)
    _stderr_and_group_gone(proc)
    assert not out.exists()


def test_a_worker_killed_mid_run_ends_the_replay_in_one_line(tmp_path):
    """The out-of-memory killer picks a worker: the replay must end (not wait forever for the
    other worker, which the executor terminates and joins), say so in one line, leave nothing."""
    proc, out = _start_replay(tmp_path)
    deadline = time.monotonic() + 60
    while len(workers := pool_workers(proc.pid)) < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert len(workers) == 2, workers
    assert signal_and_wait(proc, signal.SIGKILL, False, timeout=60, pid=workers[0]) == 3
    assert final_lines(_stderr_and_group_gone(proc)) == [WORKER_KILLED]
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


@pytest.fixture(scope="module")
def approach_span(tmp_path_factory):
    """Seconds from pool start (both workers up) to the end of an unkilled replay of the
    approach fixture, timed here, under whatever load the machine has now."""
    proc, _ = _start_approach(tmp_path_factory.mktemp("span"))
    assert _both_workers(proc), proc.communicate(timeout=60)[1].decode()
    t0 = time.monotonic()
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()
    return time.monotonic() - t0


def _start_approach(tmp_path):
    out = tmp_path / "approach.uvs.mcap"
    proc = subprocess.Popen(uvs_cmd() + ["replay", str(ROOT / "fixtures" / "logs" / "approach.mcap"),
                                         "-c", str(ROOT / "fixtures" / "configs" / "replay_approach.yaml"),
                                         "-o", str(out), "--jobs", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    return proc, out


def _both_workers(proc) -> list[int]:
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline:
        if len(workers := pool_workers(proc.pid)) >= 2:
            return workers
        time.sleep(0.005)
    return []


@SLOW
def test_a_worker_killed_at_any_moment_ends_the_replay(tmp_path, approach_span):
    """One worker SIGKILLed at a random moment from pool start to the last frame (a result
    half sent included, which once hung the replay forever): the replay ends either way, in one
    line with nothing written, or, killed after every frame was done, with OUT complete.
    tools/kill_worker_loop.py repeats this (and the test above) as often as wanted."""
    proc, out = _start_approach(tmp_path)
    workers = _both_workers(proc)
    assert len(workers) == 2, proc.communicate(timeout=60)[1].decode()
    delay = random.uniform(0.0, approach_span)
    time.sleep(delay)
    victim = random.choice(pool_workers(proc.pid) or workers)
    try:
        code = signal_and_wait(proc, signal.SIGKILL, False, timeout=60, pid=victim)
    except ProcessLookupError:  # the worker had ended already: the replay was done, or is ending
        code = proc.wait(timeout=60)
    lines = final_lines(_stderr_and_group_gone(proc))
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    if code == 0:  # the kill came once the work was done: the replay is complete
        assert out.exists(), f"killed {delay:.3f} s after pool start: exit 0 without OUT"
    else:
        assert (code, lines, out.exists()) == (3, [WORKER_KILLED], False), f"killed {delay:.3f} s after pool start"


def _importing_numpy(pid: int) -> bool:
    """Whether the process has mapped numpy's extension: it is then inside uvs's own code (the
    console script's main), past the interpreter's and the script's own start."""
    try:
        with open(f"/proc/{pid}/maps") as f:
            return "_multiarray_umath" in f.read()
    except OSError:
        return False


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="needs /proc")
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_during_start_up_is_one_line_at_any_moment(tmp_path, sig, code):
    """Ctrl-C or SIGTERM while the command line's modules are still being imported, or while
    the parser builds the command: exit 130 or 143 and no traceback, wherever it lands from the
    moment uvs's code runs (the interpreter's own start before that is Python's)."""
    log = ROOT / "fixtures" / "logs" / "approach.mcap"
    cfg = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
    for delay in (0.0, 0.01, 0.03, 0.06, 0.1, 0.2):
        out = tmp_path / f"o{delay}.mcap"
        proc = subprocess.Popen(uvs_cmd() + ["replay", str(log), "-c", str(cfg), "-o", str(out)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        deadline = time.monotonic() + 30
        while not _importing_numpy(proc.pid) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.001)
        time.sleep(delay)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        text = err.decode()
        assert "Traceback" not in text, (delay, text)
        assert proc.returncode in (code, -sig, 0), (delay, proc.returncode, text)   # -sig: its default action
        if proc.returncode == code:
            assert not out.exists(), delay
            # before the command runs it knows no OUT; once it does, the line names it, wherever
            # the signal lands (before OUT is opened as after)
            word = "interrupted" if sig == signal.SIGINT else "terminated"
            assert final_lines(err) in ([f"uvs: {word}"], [f"uvs: {word}: {out} not written"]), (delay, text)
        assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")], delay
