"""`uvs compare --scheduler`: the tiny study's closed loops as tasks of a real Dask scheduler and
two workers (separate processes on 127.0.0.1) give the same CSV as a run on this machine."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from dask_testing import dask_cluster
from uvs_testing import ROOT, uvs_cmd

pytestmark = pytest.mark.cluster

TINY = ROOT / "fixtures" / "compare" / "tiny.yaml"


def _compare(out: Path, *args: str) -> None:
    r = subprocess.run(uvs_cmd() + ["compare", "-c", str(TINY), "-o", str(out), *args],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.slow   # 13 s; the batch cluster tests keep a real scheduler in the default run
def test_compare_on_a_cluster_gives_the_local_csv(tmp_path):
    with dask_cluster(tmp_path / "dask") as cluster:
        _compare(tmp_path / "cluster", "--scheduler", cluster.address)
    _compare(tmp_path / "local", "-j", "1")
    local = (tmp_path / "local" / "runs.csv").read_text()
    assert local.count("\n") == 17  # the header and 16 runs
    assert (tmp_path / "cluster" / "runs.csv").read_text() == local
    assert (tmp_path / "cluster" / "summary.md").read_text() == (tmp_path / "local" / "summary.md").read_text()


def test_compare_with_j_and_a_cluster_is_bad_usage(tmp_path):
    r = subprocess.run(uvs_cmd() + ["compare", "-c", str(TINY), "-o", str(tmp_path / "x"), "-j", "2",
                                    "--scheduler", "tcp://127.0.0.1:1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "-j sets the processes" in r.stderr, r.stderr
