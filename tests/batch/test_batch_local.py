"""`uvs batch` on this machine's process pool, end to end through the console script: real
fixture logs, a corrupt one, golden files, --min-valid, and the usage errors (exit 2)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from uvs_testing import ROOT, make_golden, uvs_cmd

from batch_testing import CONFIG, LOGS, _batch, _no_leftovers, _replay, _rows, _same


# short_logs: the first frames of the approach fixture as approach.mcap, approach.bag and
# approach_ros2/, which the batch tests below replay where the length of a log does not matter


def test_a_corrupt_log_is_reported_and_the_others_succeed(tmp_path, short_logs):
    bad = tmp_path / "logs" / "corrupt.mcap"
    bad.parent.mkdir()
    bad.write_bytes((LOGS / "approach.mcap").read_bytes()[:4096] + os.urandom(20000))
    out = tmp_path / "out"
    approach = short_logs()
    r = _batch(bad, approach, "-c", CONFIG, "-o", out, "-j", "2")
    assert r.returncode == 1, r.stdout + r.stderr
    rows = _rows(out)
    assert rows["corrupt.mcap"]["status"] == "failed"
    assert "corrupt.mcap" in rows["corrupt.mcap"]["error"]
    assert rows["corrupt.mcap"]["out"] == ""
    assert rows["approach.mcap"]["status"] == "ok" and rows["approach.mcap"]["error"] == ""
    assert "corrupt.mcap" in r.stdout and "failed" in r.stdout
    summary = json.loads((out / "batch.json").read_text())
    assert summary["exit_code"] == 1 and summary["counts"] == {"failed": 1, "ok": 1}
    assert sorted(p.name for p in out.iterdir()) == ["approach.uvs.mcap", "batch.csv", "batch.json"]
    _same(out / "approach.uvs.mcap", _replay(approach, tmp_path / "ref.uvs.mcap"))


def test_a_log_that_damage_cut_short_is_no_pass(tmp_path, short_logs):
    """A log cut in half replays (what it holds is valid), but the check passed on part of a
    recording: status damaged_input, exit 1, and a line naming the damage; a log whose damage
    cost nothing (a chunk's length field flipped, read by the file's index) stays ok."""
    import struct

    from mcap.reader import make_reader

    logs = tmp_path / "logs"
    logs.mkdir()
    whole = (LOGS / "approach.mcap").read_bytes()
    (logs / "cut.mcap").write_bytes(whole[:len(whole) // 2])
    (logs / "early.mcap").write_bytes(whole[:20000])          # nothing of the image topic left
    with open(LOGS / "approach.mcap", "rb") as f:
        chunk = sorted(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)[1]
    flipped = bytearray(whole)
    struct.pack_into("<Q", flipped, chunk + 1, struct.unpack_from("<Q", flipped, chunk + 1)[0] | (1 << 60))
    (logs / "flipped.mcap").write_bytes(bytes(flipped))
    out = tmp_path / "out"
    r = _batch(logs / "cut.mcap", logs / "flipped.mcap", logs / "early.mcap", short_logs(), "-c", CONFIG, "-o", out,
               "-j", "2")
    assert r.returncode == 1, r.stdout + r.stderr
    rows = _rows(out)
    assert rows["cut.mcap"]["status"] == "damaged_input" and rows["cut.mcap"]["out"].endswith("cut.uvs.mcap")
    assert "truncated or damaged MCAP" in rows["cut.mcap"]["error"], rows["cut.mcap"]   # the CSV alone says it
    assert rows["flipped.mcap"]["status"] == "ok" and rows["approach.mcap"]["status"] == "ok"
    line = [x for x in r.stdout.splitlines() if x.startswith("damaged_input: ")]
    assert len(line) == 1 and "cut.mcap: truncated or damaged MCAP" in line[0], r.stdout
    assert line[0].count("cut.mcap") == 1, line            # the log named once, as given
    early = [x for x in r.stdout.splitlines() if "early.mcap" in x and x.startswith(("failed: ", "below_min_valid: "))]
    assert len(early) == 1 and early[0].count("early.mcap") == 1, r.stdout
    summary = json.loads((out / "batch.json").read_text())
    damaged = {x["log"].rsplit("/", 1)[-1]: x["input_damaged"] for x in summary["results"]}
    assert damaged["cut.mcap"] and not damaged["flipped.mcap"] and not damaged["approach.mcap"]


@pytest.mark.slow  # three batches of the golden fixtures; CI runs it
def test_golden_files_and_min_valid_decide_the_exit_code(tmp_path, short_logs):
    golden = tmp_path / "golden"
    golden.mkdir()
    _replay(short_logs(), golden / "approach.golden.mcap")  # matches (<stem>.golden.mcap)
    # approach.bag's OUT is approach.bag.uvs.mcap (approach.uvs.mcap is taken): a wrong golden file
    shutil.copy(ROOT / "fixtures" / "golden" / "faults.golden.mcap", golden / "approach.bag.uvs.mcap")
    out = tmp_path / "out"
    r = _batch(short_logs(), short_logs("rosbag1"), short_logs("rosbag2"),
               LOGS / "faults.mcap", "-c", CONFIG, "-o", out, "--golden", golden,
               "--min-valid", "0.995", "--json")
    assert r.returncode == 1, r.stdout + r.stderr
    summary = json.loads(r.stdout)
    status = {Path(x["log"]).name: x["status"] for x in summary["results"]}
    assert status == {"approach.mcap": "ok", "approach.bag": "differs",
                      "approach_ros2": "no_golden", "faults.mcap": "below_min_valid"}
    by_log = {Path(x["log"]).name: x for x in summary["results"]}
    diff = by_log["approach.bag"]["golden_diff"]
    assert "/uvs/" in diff and "field(s) differ" in diff and "\n" not in diff
    # it names OUT where it stays, not the staging copy the batch removes
    assert str(out / "approach.bag.uvs.mcap") in diff and ".uvs-batch" not in diff, diff
    assert "approach_ros2.golden.mcap" in by_log["approach_ros2"]["golden_diff"]
    assert by_log["faults.mcap"]["frames"] == 93 and by_log["faults.mcap"]["valid"] == 92
    # below --min-valid the OUT is still written (as replay does); every log has its own OUT
    assert {p.name for p in out.glob("*.uvs.mcap")} == {
        "approach.uvs.mcap", "approach.bag.uvs.mcap", "approach_ros2.uvs.mcap", "faults.uvs.mcap"}
    assert "its OUT name approach.uvs.mcap is another log's" in r.stderr
    _no_leftovers(out)

    r = _batch(short_logs(), "-c", CONFIG, "-o", out / "again", "--golden", golden)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize("args, message", [
    (["{logs}/nothing*.mcap"], "no log matches"),
    (["{logs}/approach.mcap", "--scheduler", "somehost:8786"], "give the scheduler's address as tcp://HOST:PORT"),
    (["{logs}/approach.mcap", "--scheduler", "tcp://127.0.0.1:1", "-j", "2"], "-j sets the processes"),
    (["{logs}/approach.mcap", "--min-valid", "1.5"], "--min-valid: must be in [0, 1]"),
    (["{logs}/approach.mcap", "--golden", "{tmp}/none"], "--golden: no such folder"),
    (["{logs}/approach.mcap", "--golden", "{logs}/approach.mcap"], "--golden must be a folder of golden outputs, not a file"),
])
def test_bad_usage_exits_2_with_one_line(tmp_path, args, message):
    r = _batch(*[a.format(logs=LOGS, tmp=tmp_path) for a in args], "-c", CONFIG, "-o", tmp_path / "out")
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.count("\n") == 1 and message in r.stderr, r.stderr


def test_an_existing_output_is_refused_without_force(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "approach.uvs.mcap").write_bytes(b"old")
    r = _batch(LOGS / "approach.mcap", "-c", CONFIG, "-o", out)
    assert r.returncode == 2 and "approach.uvs.mcap: exists" in r.stderr and "--force" in r.stderr
    assert (out / "approach.uvs.mcap").read_bytes() == b"old"
    _no_leftovers(out)


def test_scheduler_without_dask_says_what_to_install(tmp_path):
    # a Python where `import distributed` fails, as in an install without the cluster extra
    shadow = tmp_path / "shadow"
    shadow.mkdir()
    (shadow / "distributed.py").write_text("raise ImportError('No module named distributed')\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(shadow), os.environ.get("PYTHONPATH", "")]))
    for cmd in (["batch", LOGS / "approach.mcap", "-c", CONFIG, "-o", tmp_path / "out"],
                ["compare", "-c", ROOT / "fixtures" / "compare" / "tiny.yaml", "-o", tmp_path / "cmp"]):
        r = subprocess.run(uvs_cmd() + [*map(str, cmd), "--scheduler", "tcp://127.0.0.1:8786"],
                           capture_output=True, text=True, env=env, timeout=60)
        assert r.returncode == 2, r.stdout + r.stderr
        assert r.stderr == "uvs: --scheduler needs Dask: pip install 'uvs-cli[cluster]'\n"


def test_ctrl_c_stops_the_batch_and_leaves_only_complete_outputs(tmp_path):
    mg = make_golden()
    logs = tmp_path / "logs"
    logs.mkdir()
    log = mg.render_log(logs / "long0.mcap", n=4, repeat=60, extra_topic=False).path
    for k in range(1, 4):
        shutil.copy(log, logs / f"long{k}.mcap")
    cfg = mg.write_config(tmp_path / "config.yaml", desired="first")
    out = tmp_path / "out"
    proc = subprocess.Popen(uvs_cmd() + ["batch", str(logs / "*.mcap"), "-c", str(cfg), "-o", str(out), "-j", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if any(p.stat().st_size > 0 for p in out.glob(".uvs-batch-*/*/*.tmp")):
            break  # a worker is writing an OUT
        time.sleep(0.02)
    assert proc.poll() is None, "the batch ended before it could be interrupted"
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C at a terminal reaches every process
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("the batch did not stop within 60 s of Ctrl-C")
    assert proc.returncode == 130, err
    assert err.decode().strip().endswith("uvs: interrupted")
    _no_leftovers(out)
    assert not (out / "batch.csv").exists()
    for p in out.glob("*.uvs.mcap"):  # finished before the interrupt: complete
        _same(p, _replay(logs / p.name.replace(".uvs.mcap", ".mcap"), tmp_path / f"ref-{p.name}", cfg))


# the logs a worker is killed in: long enough (seconds) for a log to be caught mid-replay
KILL_FRAMES = 40


@pytest.mark.slow  # kills pool workers mid-run; CI runs it
def test_a_pool_worker_killed_mid_log_has_its_log_tried_again(tmp_path, short_logs):
    """The out-of-memory killer takes one worker of the local pool: its log is run again, the
    log of the other worker (terminated with the broken pool) too, each ends with one correct
    OUT and nothing else is left."""
    logs = tmp_path / "logs"
    logs.mkdir()
    approach = short_logs(frames=KILL_FRAMES)
    for k in range(3):
        shutil.copy(approach, logs / f"run{k}.mcap")
    out = tmp_path / "out"
    proc = subprocess.Popen(uvs_cmd() + ["batch", str(logs / "*.mcap"), "-c", str(CONFIG), "-o", str(out), "-j", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 180
    victim = None
    # a worker is mid-log while its attempt's temporary OUT exists (opened before the first
    # frame, renamed after the last); its bytes reach the disk only as whole chunks, near the
    # end, so waiting for a non-empty one could catch the last log's rename and a worker that
    # the finished batch has already stopped
    while victim is None and time.monotonic() < deadline and proc.poll() is None:
        for tmp in out.glob(".uvs-batch-*/*/.*.tmp"):
            try:
                victim = int((tmp.parent / "worker").read_text().rsplit(":", 1)[1])
                break
            except (FileNotFoundError, ValueError, IndexError):
                continue
        time.sleep(0.02)
    assert victim is not None and victim != proc.pid, "no worker was writing an output"
    time.sleep(0.5)  # into its replay (a log takes seconds)
    assert any(out.glob(".uvs-batch-*/*/.*.tmp")), "the log ended before the worker was killed"
    os.kill(victim, signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stdout.decode() + stderr.decode()
    summary = json.loads((out / "batch.json").read_text())
    again = [x for x in summary["results"] if x["attempts"] >= 2]
    assert again and all(not x["worker"].endswith(f":{victim}") for x in again), summary["results"]
    # and it is said, not only counted
    assert all(any(n.startswith(f"{x['log']}: run {x['attempts']} times") for n in summary["notes"]) for x in again)
    assert "times (an earlier attempt's worker ended" in stderr.decode()
    assert sorted(p.name for p in out.iterdir()) == ["batch.csv", "batch.json"] + [f"run{k}.uvs.mcap" for k in range(3)]
    ref = _replay(approach, tmp_path / "ref.uvs.mcap")
    for x in summary["results"]:
        assert x["status"] == "ok", x
        _same(Path(x["out"]), ref)


@pytest.mark.slow  # a batch through fsspec (6 s); CI runs it
def test_logs_given_as_fsspec_urls(tmp_path, short_logs):
    pytest.importorskip("fsspec")
    out = tmp_path / "out"
    r = _batch(f"local://{short_logs()}", f"local://{short_logs('rosbag2')}", "-c", CONFIG, "-o", out)
    assert r.returncode == 0, r.stdout + r.stderr
    assert {p.name for p in out.glob("*.uvs.mcap")} == {"approach.uvs.mcap", "approach_ros2.uvs.mcap"}
    ref = _replay(short_logs(), tmp_path / "ref.uvs.mcap")
    for name in ("approach.uvs.mcap", "approach_ros2.uvs.mcap"):
        _same(out / name, ref)  # the same frames from the MCAP and from the ROS 2 bag


@pytest.mark.slow  # kills pool workers mid-run; CI runs it
def test_a_log_submitted_to_a_pool_just_broken_is_run_again(tmp_path, short_logs):
    """A worker dies while the pool's other log completes: the next log is then submitted to a
    broken pool, which refuses it. That log must go back to the queue (it once vanished from the
    batch: an internal error, KeyError, at the summary), and every log ends with one result."""
    import uvs_cli.batch.engines as engines
    from uvs_cli.batch.inputs import LogInput
    from uvs_cli.batch.task import LogTask

    stage = tmp_path / "stage"
    stage.mkdir()
    tasks = []
    for k in range(3):
        log = tmp_path / f"run{k}.mcap"
        shutil.copy(short_logs(frames=KILL_FRAMES), log)
        tasks.append(LogTask(k, LogInput(str(log), str(log), f"run{k}.uvs.mcap"), str(CONFIG), str(stage)))
    results = {}

    def on_result(res):
        results.setdefault(res.index, []).append(res)
        if len(results) == 1:  # the first log done: kill the worker of the other running one
            other = next(t for t in tasks[:2] if t.index != res.index)
            pid = engines._ran_in(str(stage), other)
            assert pid is not None
            os.kill(pid, signal.SIGKILL)
            time.sleep(1.0)  # the executor notices: the next submit() raises BrokenProcessPool

    engines.local_pool(tasks, 2, retries=2, on_result=on_result)
    assert sorted(results) == [0, 1, 2]
    assert all(len(v) == 1 and v[0].status == "ok" for v in results.values()), results


def test_a_failed_log_outside_the_working_folder_is_named_once_as_given(tmp_path):
    """A log given as ../logs/bad.mcap: its failed line names it so, once (the message from
    the reader names it by its full path)."""
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "bad.mcap").write_bytes(b"not a log at all")
    (tmp_path / "work").mkdir()
    r = subprocess.run(uvs_cmd() + ["batch", "../logs/bad.mcap", "-c", str(CONFIG), "-o", "out", "-j", "1"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path / "work")
    assert r.returncode == 1, r.stdout + r.stderr
    [line] = [ln for ln in r.stdout.splitlines() if ln.startswith("failed:")]
    assert line.startswith("failed: ../logs/bad.mcap: not a log") and str(tmp_path) not in line, line
