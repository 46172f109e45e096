"""`uvs diff` and `uvs report` read an output written as a ROS 1 .bag or a ROS 2 bag folder as
they read an MCAP one: the same derived channels, message for message."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from uvs_cli.diff import diff_outputs
from uvs_cli.logs.readback import read_derived
from uvs_cli.report import load_traces
from uvs_testing import ROOT, uvs_cmd

CONFIG = ROOT / "fixtures" / "configs" / "replay_approach.yaml"


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """One short replay written as MCAP, as a ROS 1 bag and as a ROS 2 folder."""
    from uvs_cli.config import load_config
    from uvs_cli.replay.run import ReplayOptions, replay
    from uvs_testing import short_log

    d = tmp_path_factory.mktemp("outs")
    log = short_log(d)
    outs = {"mcap": d / "out.mcap", "bag": d / "out.bag", "ros2": d / "out2"}
    for out in outs.values():
        replay(ReplayOptions(log=log, config=load_config(CONFIG), out=out, jobs=0))
    return outs


@pytest.mark.parametrize("kind", ["bag", "ros2"])
def test_bag_outputs_read_back_as_the_mcap_one(outputs, kind):
    """The same channels, counts, times and numbers (the same replay on this machine), and
    uvs diff finds them equal."""
    ref = read_derived(outputs["mcap"], ("/uvs/",), with_times=True)
    got = read_derived(outputs[kind], ("/uvs/",), with_times=True)
    assert {"/uvs/cmd", "/uvs/state", "/uvs/quality"} <= ref.keys() == got.keys()
    for topic, msgs in ref.items():
        assert [m["_log_time_ns"] for m in got[topic]] == [m["_log_time_ns"] for m in msgs], topic
    v = [np.array([m["twist"]["linear"]["x"] for m in d["/uvs/cmd"]]) for d in (ref, got)]
    np.testing.assert_array_equal(v[1], v[0])
    assert diff_outputs(outputs[kind], outputs["mcap"]).equal


def test_report_reads_a_ros2_folder(outputs):
    tr = load_traces(outputs["ros2"])
    assert len(tr.t) == len(read_derived(outputs["mcap"])["/uvs/state"])


def test_a_folder_that_is_no_bag_is_named_in_one_line(tmp_path):
    (tmp_path / "d").mkdir()
    r = subprocess.run(uvs_cmd() + ["diff", str(tmp_path / "d"), str(tmp_path / "d")], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not a ROS 2 bag" in r.stderr, r.stderr
