"""Bad input is found by the main process before any worker starts: a broken target is exactly
one line (no worker's 'Exception in initializer' traceback), whatever -j. And -j is capped at
the number of cores, with a note saying so."""

from __future__ import annotations

import os
import subprocess
import time

import pytest

from uvs_testing import ROOT, pool_workers, uvs_cmd

LOG = ROOT / "fixtures" / "logs" / "approach.mcap"
CFG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"


def _config_with_target(tmp_path, target_text: str):
    target = tmp_path / "target.yaml"
    target.write_text(target_text)
    cfg = tmp_path / "config.yaml"
    cfg.write_text(CFG.read_text().replace("../targets/two_face_charuco.yaml", str(target)))
    return cfg, target


@pytest.mark.parametrize("jobs", ["1", "2"])
@pytest.mark.parametrize("target_text, problem", [
    ("kind: charuco\nboards: 3\n", "boards"),
    ("kind: [unclosed\n", ""),
])
def test_a_bad_target_is_one_line_from_the_main_process(tmp_path, jobs, target_text, problem):
    cfg, target = _config_with_target(tmp_path, target_text)
    r = subprocess.run(uvs_cmd() + ["replay", str(LOG), "-c", str(cfg), "-o", str(tmp_path / "o.mcap"),
                                    "-j", jobs], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"uvs: {target}") and problem in lines[0], r.stderr
    assert not (tmp_path / "o.mcap").exists()


def test_capped_jobs():
    from uvs_cli.workers import capped_jobs

    n = len(os.sched_getaffinity(0))
    assert capped_jobs(None) == (n, None)
    assert capped_jobs(1) == (1, None)
    assert capped_jobs(n) == (n, None)
    jobs, note = capped_jobs(n + 1000)
    assert jobs == n and note and str(n + 1000) in note and str(n) in note


def test_many_jobs_start_no_more_workers_than_cores(tmp_path):
    proc = subprocess.Popen(uvs_cmd() + ["replay", str(LOG), "-c", str(CFG), "-o", str(tmp_path / "o.mcap"),
                                         "-j", "1000"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    cores = len(os.sched_getaffinity(0))
    most = 0
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline:
        most = max(most, len(pool_workers(proc.pid)))
        time.sleep(0.02)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert 1 <= most <= cores
    assert f"uvs: note: -j 1000: capped at {cores}" in err
