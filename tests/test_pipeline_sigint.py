"""Ctrl-C in the middle of a real `uvs replay` leaves no OUT, no temporary file, no worker."""

from __future__ import annotations

import os
import signal
import subprocess
import time

from uvs_testing import make_golden, uvs_cmd


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


def test_sigint_mid_run_leaves_no_output(tmp_path):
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
    try:
        deadline = time.monotonic() + 120
        tmp = []
        while time.monotonic() < deadline and proc.poll() is None:
            tmp = [p for p in tmp_path.iterdir() if p.name.endswith(".tmp") and p.stat().st_size > 0]
            if tmp:  # the writer has flushed its first chunk: frames are being processed
                break
            time.sleep(0.02)
        assert tmp and proc.poll() is None, "replay finished (or failed) before it could be interrupted: " \
            + proc.stderr.read().decode() if proc.poll() is not None else ""
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc != 0
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    assert b"Traceback" not in proc.stderr.read()
    deadline = time.monotonic() + 15  # workers and the fork server go with the main process
    while _group_alive(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _group_alive(proc.pid)
