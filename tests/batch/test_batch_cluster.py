"""`uvs batch --scheduler` against a real Dask scheduler and two workers (separate processes on
127.0.0.1): the outputs equal a local `uvs replay` of every shipped fixture log (of its first
frames; uvs diff); a worker killed mid-batch costs nothing but time; a corrupt log is reported;
Ctrl-C cancels the cluster's tasks."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from dask_testing import dask_cluster, require_distributed
from batch_testing import CONFIG, LOGS, _batch, _no_leftovers, _replay, _rows, _same
from uvs_testing import ROOT, short_log, uvs_cmd

pytestmark = pytest.mark.cluster

FIXTURES = [("approach.mcap", CONFIG), ("approach_foxglove.mcap", CONFIG), ("faults.mcap", CONFIG),
            ("approach.bag", CONFIG), ("approach_ros2", CONFIG),
            ("approach_foxglove_pb.mcap", ROOT / "fixtures" / "configs" / "approach_foxglove_pb.yaml")]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with dask_cluster(tmp_path_factory.mktemp("dask")) as c:
        yield c


# the logs a worker is killed or interrupted in: long enough (seconds) to be caught mid-replay
KILL_FRAMES = 40


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """``short(log, frames=12)``: the first frames of the shipped fixture ``log`` under its own
    name, in its own format (uvs_testing.short_log): cluster and local replays agree or differ
    alike on a dozen frames as on a hundred."""
    folder = tmp_path_factory.mktemp("short")

    def get(log: str, frames: int = 12) -> Path:
        fmt = {"approach.bag": "rosbag1", "approach_ros2": "rosbag2"}.get(log)
        if fmt is not None:
            return short_log(folder, fmt, frames)
        return short_log(folder, "mcap", frames, src=LOGS / log)
    return get


class _LocalReplays(dict):
    """`uvs replay` of a log on this machine, made when first asked for: the reference."""

    def __init__(self, folder: Path) -> None:
        super().__init__()
        self.folder = folder

    def __missing__(self, log: Path) -> Path:
        cfg = dict(FIXTURES).get(log.name, CONFIG)
        self[log] = _replay(log, self.folder / f"{log.parent.name}-{log.name}.uvs.mcap", cfg)
        return self[log]


@pytest.fixture(scope="module")
def local_replays(tmp_path_factory):
    return _LocalReplays(tmp_path_factory.mktemp("ref"))


def _equal(a: Path, b: Path) -> None:
    """uvs diff's comparison, in this process (the CLI's own test is the first one here)."""
    from uvs_cli.diff import diff_outputs

    result = diff_outputs(a, b)
    assert result.equal, f"{a} vs {b}: {result.message}"


@pytest.mark.slow  # a whole cluster run per fixture log; CI runs it
def test_every_fixture_log_on_the_cluster_equals_its_local_replay(cluster, local_replays, short, tmp_path):
    out = tmp_path / "out"
    same_config = [short(log) for log, cfg in FIXTURES if cfg == CONFIG]
    r = _batch(*same_config, "-c", CONFIG, "-o", out, "--scheduler", cluster.address)
    assert r.returncode == 0, r.stdout + r.stderr
    pb = [log for log, cfg in FIXTURES if cfg != CONFIG]
    r = _batch(*(short(log) for log in pb), "-c", FIXTURES[-1][1], "-o", out / "pb", "--scheduler", cluster.address)
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "batch.json").read_text())
    assert summary["engine"] == f"Dask at {cluster.address}"
    workers = {x["worker"] for x in summary["results"]}
    assert len(workers) == 2, f"both workers should have had a log: {workers}"
    for x in summary["results"] + json.loads((out / "pb" / "batch.json").read_text())["results"]:
        assert x["status"] == "ok", x
        _same(Path(x["out"]), local_replays[short(Path(x["log"]).name)])
    _no_leftovers(out)


def _copies(tmp_path: Path, n: int, log: Path) -> Path:
    logs = tmp_path / "logs"
    logs.mkdir()
    for k in range(n):
        shutil.copy(log, logs / f"run{k}.mcap")
    return logs


def _writing_attempt(out: Path, proc: subprocess.Popen, timeout: float = 180) -> Path:
    """An attempt folder whose worker is half a second into writing its OUT. Its temporary
    file exists from the first frame to the rename; its bytes reach the disk only as whole
    chunks, near the end, so a non-empty one can be the last log's, just before the batch
    ends (a signal sent then finds the batch done)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        for tmp in out.glob(".uvs-batch-*/*/.*.tmp"):
            if (tmp.parent / "worker").exists():
                time.sleep(0.5)
                if tmp.exists():
                    return tmp.parent
        time.sleep(0.02)
    proc.kill()
    pytest.fail("no worker was writing an output: " + proc.communicate(timeout=30)[1].decode())


@pytest.mark.slow  # a whole cluster run per fixture log; CI runs it
def test_a_worker_killed_mid_batch_every_log_still_ends_with_one_correct_output(cluster, local_replays, short,
                                                                               tmp_path):
    logs = _copies(tmp_path, 4, short("approach.mcap", KILL_FRAMES))
    out = tmp_path / "out"
    proc = subprocess.Popen(uvs_cmd() + ["batch", str(logs / "*.mcap"), "-c", str(CONFIG), "-o", str(out),
                                         "--scheduler", cluster.address, "--retries", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    attempt = _writing_attempt(out, proc)
    pid = int((attempt / "worker").read_text().rsplit(":", 1)[1])
    assert pid in cluster.worker_pids()
    os.kill(pid, signal.SIGKILL)  # as the out-of-memory killer would, mid-task
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stdout.decode() + stderr.decode()
    summary = json.loads((out / "batch.json").read_text())
    killed = [x for x in summary["results"] if x["attempts"] >= 2]
    assert killed, "the killed worker's log should have been tried again"
    assert all(x["worker"] != f"{x['worker'].rsplit(':', 1)[0]}:{pid}" for x in killed)
    assert sorted(p.name for p in out.iterdir()) == ["batch.csv", "batch.json"] + [f"run{k}.uvs.mcap" for k in range(4)]
    for x in summary["results"]:
        assert x["status"] == "ok", x
        _equal(Path(x["out"]), local_replays[short("approach.mcap", KILL_FRAMES)])
    _no_leftovers(out)
    cluster.wait_for_workers(2)  # the nanny restarts it, for the tests after this one


# a whole cluster run: CI's slow set (the cluster's Ctrl-C test stays in the default run)
@pytest.mark.slow
def test_one_corrupt_log_on_the_cluster_the_others_succeed_and_exit_1(cluster, local_replays, short, tmp_path):
    logs = _copies(tmp_path, 2, short("approach.mcap"))
    (logs / "broken.mcap").write_bytes((LOGS / "approach.mcap").read_bytes()[:3000] + b"\0" * 5000)
    out = tmp_path / "out"
    r = _batch(logs / "run0.mcap", logs / "broken.mcap", logs / "run1.mcap", "-c", CONFIG, "-o", out,
               "--scheduler", cluster.address)
    assert r.returncode == 1, r.stdout + r.stderr
    rows = _rows(out)
    assert rows["broken.mcap"]["status"] == "failed" and "broken.mcap" in rows["broken.mcap"]["error"]
    assert rows["broken.mcap"]["attempts"] == "1"  # bad input is not retried
    assert "failed: " + str(logs / "broken.mcap") in r.stdout
    for name in ("run0.mcap", "run1.mcap"):
        assert rows[name]["status"] == "ok"
        _equal(Path(rows[name]["out"]), local_replays[short("approach.mcap")])
    _no_leftovers(out)


def test_ctrl_c_cancels_the_clusters_tasks(cluster, short, tmp_path):
    logs = _copies(tmp_path, 6, short("approach.mcap", KILL_FRAMES))
    out = tmp_path / "out"
    # SIGINT as a terminal delivers it: a pytest-xdist worker ignores SIGINT, and its children
    # would inherit that (Python installs no KeyboardInterrupt where SIGINT starts ignored)
    proc = subprocess.Popen(uvs_cmd() + ["batch", str(logs / "*.mcap"), "-c", str(CONFIG), "-o", str(out),
                                         "--scheduler", cluster.address],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    _writing_attempt(out, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert err.decode().strip().endswith("uvs: interrupted")
    deadline = time.monotonic() + 30
    while cluster.tasks_on_scheduler() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert cluster.tasks_on_scheduler() == 0, "tasks of the interrupted batch still on the scheduler"
    _no_leftovers(out)
    assert len(list(out.glob("*.uvs.mcap"))) < 6


@pytest.mark.slow  # uvs waits its connect timeout (10 s) for the scheduler
def test_an_unreachable_scheduler_is_one_line_and_leaves_no_folder(tmp_path):
    """Nothing ran, so nothing is said of outputs written 'before the stop', and the output
    folder the batch made is gone again."""
    out = tmp_path / "never"
    r = _batch(LOGS / "approach.mcap", "-c", CONFIG, "-o", out, "--scheduler", "tcp://127.0.0.1:9")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "cannot reach the scheduler" in r.stderr and "before the stop" not in r.stderr
    assert not out.exists()


def test_an_address_dask_has_no_connections_for_is_bad_usage(tmp_path):
    """http:// (the dashboard's URL pasted): one line naming the schemes Dask has, exit 2, at
    once, and no output folder."""
    require_distributed()
    out = tmp_path / "never"
    r = _batch(LOGS / "approach.mcap", "-c", CONFIG, "-o", out, "--scheduler", "http://127.0.0.1:8787")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith("uvs: --scheduler http://127.0.0.1:8787: Dask has no http:// connections"), r.stderr
    assert not out.exists()


@pytest.mark.slow  # uvs waits its connect timeout (10 s) for an answer
def test_a_port_where_no_scheduler_answers_is_one_line_not_a_hang(tmp_path):
    """Something listens at the address but does not speak Dask (the dashboard's port, any
    other server): Dask's own client would wait forever; uvs gives up after its connect
    timeout, in one line, exit 2, no folder left."""
    import socket

    require_distributed()
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    port = srv.getsockname()[1]
    out = tmp_path / "never"
    try:
        t0 = time.monotonic()
        r = _batch(LOGS / "approach.mcap", "-c", CONFIG, "-o", out, "--scheduler", f"tcp://127.0.0.1:{port}",
                   timeout=120)
        took = time.monotonic() - t0
    finally:
        srv.close()
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "something listens there but no Dask scheduler answers" in r.stderr, r.stderr
    assert took < 60 and not out.exists()


@pytest.mark.slow  # a scheduler of its own started and stopped (3 s); CI runs it
def test_a_scheduler_with_no_worker_is_waited_for_then_refused(tmp_path, monkeypatch):
    """A scheduler no worker has joined: the batch says at once that it waits, then, with no
    worker after WORKER_WAIT_S, refuses in one line (the tasks would wait forever), no folder."""
    import uvs_cli.cluster as cl
    from uvs_cli.batch.command import BatchOptions, run_batch
    from uvs_cli.errors import UvsError

    monkeypatch.setattr(cl, "WORKER_WAIT_S", 2)
    with dask_cluster(tmp_path / "dask", n_workers=0) as lone:
        out = tmp_path / "out"
        with pytest.raises(UvsError, match=r"no worker joined the scheduler in 2 s: start them with: "
                                           r"dask worker tcp://"):
            run_batch(BatchOptions(logs=[str(LOGS / "approach.mcap")], config=CONFIG, out_dir=out,
                                   scheduler=lone.address))
    assert not out.exists()


@pytest.mark.slow  # its own cluster, and a batch of 6 logs of 40 frames
def test_the_scheduler_lost_mid_batch_ends_it_in_one_line(short, tmp_path):
    """The scheduler killed while the batch runs: exit 3 and one line saying so and how many
    logs were done, no Dask traceback on stderr, no log reported failed for it, and the
    outputs already done complete."""
    logs = _copies(tmp_path, 6, short("approach.mcap", KILL_FRAMES))
    out = tmp_path / "out"
    with dask_cluster(tmp_path / "dask", n_workers=1) as own:
        proc = subprocess.Popen(uvs_cmd() + ["batch", str(logs / "*.mcap"), "-c", str(CONFIG), "-o", str(out),
                                             "--scheduler", own.address],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        _writing_attempt(out, proc)
        os.killpg(own.scheduler.pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=180)
    text = err.decode()
    assert proc.returncode == 3, text
    assert "Traceback" not in text and "distributed" not in text, text
    last = text.strip().splitlines()[-1]
    assert last.startswith(f"uvs: the Dask scheduler at {own.address} went away after ") and \
        last.endswith(" of 6 logs: the others did not run"), text
    _no_leftovers(out)
