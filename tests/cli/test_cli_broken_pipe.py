"""`uvs ... | head`: the reader of stdout leaves early. uvs stops quietly with 141 (128 + SIGPIPE),
as a process the SIGPIPE killed, not 1, which means "a check failed" (rich's default exit)."""

from __future__ import annotations

import os
import subprocess

import pytest

from uvs_testing import ROOT, uvs_cmd

LOG = ROOT / "fixtures" / "logs" / "approach.mcap"


@pytest.mark.parametrize("args", [
    ["calibrate-bounds", str(ROOT / "fixtures" / "bounds" / "bounds.yaml"), "--k11", "1", "--k22", "1", "--k33", "1"],  # rich
    ["info", str(LOG), "--json"],  # typer.echo
])
def test_a_closed_stdout_is_exit_141_and_silent(args):
    r, w = os.pipe()
    os.close(r)  # gone before uvs writes anything: every write fails with EPIPE
    try:
        p = subprocess.run(uvs_cmd() + args, stdout=w, stderr=subprocess.PIPE, timeout=120)
    finally:
        os.close(w)
    assert p.returncode == 141, p.stderr.decode()
    assert p.stderr == b""
