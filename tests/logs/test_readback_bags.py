"""`uvs diff` and `uvs report` read an output written as a ROS 1 .bag or a ROS 2 bag folder as
they read an MCAP one: the same derived channels, message for message."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from uvs_cli.diff import diff_outputs
from uvs_cli.logs.readback import read_derived
from uvs_cli.report import load_traces
from uvs_testing import ROOT, make_golden, uvs_cmd

MG = make_golden()
LOG, CONFIG = (ROOT / p for p in MG.FIXTURES["approach"])
GOLDEN = MG.golden_out("approach")


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("outs")
    outs = {"bag": d / "out.bag", "ros2": d / "out2"}
    for out in outs.values():
        r = subprocess.run(uvs_cmd() + ["replay", str(LOG), "-c", str(CONFIG), "-o", str(out), "--json"],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    return outs


@pytest.mark.parametrize("kind", ["bag", "ros2"])
def test_bag_outputs_read_back_as_the_golden_mcap(outputs, kind):
    """The same channels, counts and times as the golden MCAP of the same replay, the numbers
    within uvs diff's golden tolerances (the golden file was made on another CPU)."""
    ref = read_derived(GOLDEN, ("/uvs/",), with_times=True)
    got = read_derived(outputs[kind], ("/uvs/",), with_times=True)
    assert {"/uvs/cmd", "/uvs/state", "/uvs/quality"} <= ref.keys() == got.keys()
    for topic, msgs in ref.items():
        assert [m["_log_time_ns"] for m in got[topic]] == [m["_log_time_ns"] for m in msgs], topic
    v = [np.array([m["twist"]["linear"]["x"] for m in d["/uvs/cmd"]]) for d in (ref, got)]
    np.testing.assert_allclose(v[1], v[0], rtol=1e-6, atol=1e-9)
    assert diff_outputs(outputs[kind], GOLDEN, MG.golden_meta("approach")).equal


def test_report_reads_a_ros2_folder(outputs):
    tr = load_traces(outputs["ros2"])
    assert len(tr.t) == len(read_derived(GOLDEN)["/uvs/state"])


def test_a_folder_that_is_no_bag_is_named_in_one_line(tmp_path):
    (tmp_path / "d").mkdir()
    r = subprocess.run(uvs_cmd() + ["diff", str(tmp_path / "d"), str(tmp_path / "d")], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not a ROS 2 bag" in r.stderr, r.stderr
