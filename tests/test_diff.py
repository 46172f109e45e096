"""`uvs diff` semantics on real outputs: the golden replay outputs, and copies of them re-encoded
with one field changed (through rosbags and the mcap writer, not by patching bytes)."""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from uvs_cli.diff import diff_outputs
from uvs_cli.errors import UvsError
from uvs_cli.logs.schemas import full_name, typestore_from_schema
from uvs_testing import uvs_cmd

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "fixtures" / "golden" / "faults.golden.mcap"


def _rewrite(src: Path, dst: Path, topic: str, index: int,
             change: Callable[[object], object] | None) -> None:
    """Copy ``src`` to ``dst``; message ``index`` of ``topic`` goes through ``change`` (decoded
    with the file's own schema, re-encoded), or is dropped when ``change`` is None."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        w = Writer(g, compression=CompressionType.NONE)
        w.start()
        schemas, channels, seen = {}, {}, {}
        for sch, ch, m in make_reader(f).iter_messages(log_time_order=False):
            if ch.id not in channels:
                if sch.id not in schemas:
                    schemas[sch.id] = w.register_schema(sch.name, sch.encoding, sch.data)
                channels[ch.id] = w.register_channel(ch.topic, ch.message_encoding, schemas[sch.id], ch.metadata)
            data = m.data
            k = seen.get(ch.topic, 0)
            seen[ch.topic] = k + 1
            if ch.topic == topic and k == index:
                if change is None:
                    continue
                assert ch.message_encoding == "cdr"
                ts = typestore_from_schema(sch.name, bytes(sch.data), False)
                msg = change(ts.deserialize_cdr(data, full_name(sch.name)))
                data = bytes(ts.serialize_cdr(msg, full_name(sch.name)))
            w.add_message(channels[ch.id], m.log_time, data, m.publish_time, m.sequence)
        w.finish()


def _offset(field: str, i: int, delta: float):
    def change(msg):
        arr = np.array(getattr(msg, field), dtype=float)
        arr[i] += delta
        return dataclasses.replace(msg, **{field: arr})
    return change


def _scaled(field: str, i: int, factor: float):
    def change(msg):
        arr = np.array(getattr(msg, field), dtype=float)
        assert arr[i] != 0.0
        arr[i] *= factor
        return dataclasses.replace(msg, **{field: arr})
    return change


def test_an_output_equals_itself():
    r = diff_outputs(GOLDEN, GOLDEN)
    assert r.equal and r.same, r.message
    assert r.counts["/uvs/state"] == (93, 93)


def test_a_changed_number_is_named_by_channel_field_frame_and_time(tmp_path):
    out = tmp_path / "changed.mcap"
    _rewrite(GOLDEN, out, "/uvs/state", 12, _scaled("alpha", 2, 1.01))
    r = diff_outputs(GOLDEN, out)
    assert not r.equal
    (d,) = r.differences
    assert (d.channel, d.field, d.messages, d.frame) == ("/uvs/state", "alpha", 1, 12)
    assert d.b == pytest.approx(1.01 * d.a, rel=1e-12) and d.largest == pytest.approx(0.01 * d.a, rel=1e-9)
    assert d.time == pytest.approx(1.2, abs=1e-6)    # 10 Hz fixture: frame 12 is 1.2 s in
    assert "/uvs/state alpha: 1 message(s) differ" in r.message and "frame 12" in r.message
    assert "made with another" not in r.message      # the same config, target and inputs


def _with_state_metadata(src, out, **meta):
    """A copy of the output ``src`` whose /uvs/state channel metadata has ``meta`` set."""
    with open(src, "rb") as f, open(out, "wb") as g:
        w = Writer(g, compression=CompressionType.NONE)
        w.start()
        schemas, channels = {}, {}
        for sch, ch, m in make_reader(f).iter_messages(log_time_order=False):
            if ch.id not in channels:
                if sch.id not in schemas:
                    schemas[sch.id] = w.register_schema(sch.name, sch.encoding, sch.data)
                md = dict(ch.metadata)
                if ch.topic == "/uvs/state":
                    md.update(meta)
                channels[ch.id] = w.register_channel(ch.topic, ch.message_encoding, schemas[sch.id], md)
            w.add_message(channels[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return out


def test_equal_outputs_made_from_other_inputs_say_so(tmp_path):
    """The same numbers from an output whose /uvs/state metadata names another topic and config
    (a golden file checked against a run of another config): equal, and the line says what
    differs in how they were made."""
    out = _with_state_metadata(GOLDEN, tmp_path / "other_inputs.mcap", topic="/camera2/image_raw",
                               config_sha256="0" * 64)
    r = diff_outputs(GOLDEN, out)
    assert r.equal and r.message.endswith("; made with another config; topic: /camera/image_raw/compressed in A, "
                                          "/camera2/image_raw in B"), r.message
    assert r.made_differently["topic"] == ["/camera/image_raw/compressed", "/camera2/image_raw"]
    assert r.to_dict()["made_differently"]["config_sha256"][1] == "0" * 64
    assert "made with another" not in diff_outputs(GOLDEN, GOLDEN).message


def test_outputs_of_another_calibration_say_so(tmp_path):
    """--calibration changes an output and not its config: the metadata's calibration tells the
    two apart (an output written before it had one gets no hint)."""
    a = _with_state_metadata(GOLDEN, tmp_path / "causal.mcap", calibration="causal")
    b = _with_state_metadata(GOLDEN, tmp_path / "per_frame.mcap", calibration="per-frame")
    r = diff_outputs(a, b)
    assert r.message.endswith("; made with another calibration: causal in A, per-frame in B"), r.message
    assert r.to_dict()["made_differently"] == {"calibration": ["causal", "per-frame"]}
    assert "made with another" not in diff_outputs(GOLDEN, b).message


def test_outputs_of_other_configs_say_so_and_plain_numbers_carry_no_unit():
    """The shipped golden files of two fixture logs differ in config and inputs: the report says
    which of those differ (a difference then says little about the code); α, q̄ are plain
    numbers, printed without a unit."""
    r = diff_outputs(GOLDEN, ROOT / "fixtures" / "golden" / "approach.golden.mcap")
    head = r.message.splitlines()[0]
    assert not r.equal and "(made with another config" in head and head.endswith(":"), head
    line = next(x for x in r.message.splitlines() if "/uvs/state alpha:" in x)
    assert re.search(r"largest [0-9.e+-]+ \(tolerance", line), line


def test_every_differing_field_is_listed_not_only_the_first(tmp_path):
    one, two = tmp_path / "one.mcap", tmp_path / "two.mcap"
    _rewrite(GOLDEN, one, "/uvs/state", 12, _scaled("alpha", 2, 1.01))
    _rewrite(one, two, "/uvs/state", 20, _scaled("phi1", 0, 1.5))
    r = diff_outputs(GOLDEN, two)
    assert {(d.channel, d.field) for d in r.differences} == {("/uvs/state", "alpha"), ("/uvs/state", "phi1")}
    js = json.loads(r.to_json())
    assert js["equal"] is False and {d["field"] for d in js["differences"]} == {"alpha", "phi1"}


def test_default_tolerances_are_physical_per_field(tmp_path):
    """α to 1e-7 (dimensionless): a change of 1e-8 passes, 1e-6 fails; a tolerance file widens it."""
    small, big = tmp_path / "small.mcap", tmp_path / "big.mcap"
    _rewrite(GOLDEN, small, "/uvs/state", 12, _offset("alpha", 2, 1e-8))
    _rewrite(GOLDEN, big, "/uvs/state", 12, _offset("alpha", 2, 1e-6))
    assert diff_outputs(GOLDEN, small).equal
    assert not diff_outputs(GOLDEN, big).equal
    tol = tmp_path / "tol.yaml"
    tol.write_text("/uvs/state:\n  alpha: {tol: 1.0e-5}\n")
    assert diff_outputs(GOLDEN, big, tol).equal
    strict = diff_outputs(GOLDEN, small, rtol=0.0, atol=0.0)   # bit for bit
    assert not strict.equal and strict.differences[0].field == "alpha"


def test_rbar_is_compared_as_a_rotation(tmp_path):
    """R̄ -> exp(θ K) R̄ with K = A ω^× A⁻¹ like a true rotation: the angle θ is what is reported
    (in rad), whatever the pixel scale of R̄'s entries."""
    A = np.array([[800.0, 4.0, 330.0], [0.0, 780.0, 235.0], [0.0, 0.0, 1.0]])
    theta = 1e-5
    w = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    Rw = np.eye(3) + np.sin(theta) * W + (1 - np.cos(theta)) * W @ W
    M = A @ Rw @ np.linalg.inv(A)

    def change(msg):
        R = np.reshape(np.array(msg.rbar, float), (3, 3))
        return dataclasses.replace(msg, rbar=(M @ R).ravel())
    out = tmp_path / "rot.mcap"
    _rewrite(GOLDEN, out, "/uvs/state", 12, change)
    (d,) = diff_outputs(GOLDEN, out).differences
    assert d.field == "rbar" and d.unit == "rad" and d.largest == pytest.approx(theta, rel=1e-4)


def test_strings_compare_exactly(tmp_path):
    out = tmp_path / "status.mcap"
    _rewrite(GOLDEN, out, "/uvs/state", 3, lambda m: dataclasses.replace(m, status=m.status + "!"))
    r = diff_outputs(GOLDEN, out)
    assert not r.equal and [d.field for d in r.differences] == ["status"], r.message


def test_a_missing_message_is_a_count_difference(tmp_path):
    out = tmp_path / "short.mcap"
    _rewrite(GOLDEN, out, "/uvs/cmd", 7, None)
    r = diff_outputs(GOLDEN, out)
    assert not r.equal and "/uvs/cmd (message count)" in r.message and "93 messages != 92 messages" in r.message


def test_not_an_output_is_bad_input(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap at all")
    with pytest.raises(UvsError):
        diff_outputs(GOLDEN, bad)
    with pytest.raises(UvsError, match="not a uvs replay output"):
        diff_outputs(GOLDEN, ROOT / "fixtures" / "logs" / "faults.mcap")


@pytest.mark.parametrize("text, problem", [("[1, 2]", "mapping"), ("/uvs/state: {alpha: -1}", "tolerance >= 0"),
                                           ("/uvs/state: {alpha: {tol: 1, kind: cubic}}", "kind must be"),
                                           ("/uvs/sate: {rbar: 1}", "/uvs/sate: not a compared channel"),
                                           ("/uvs/quality: {x: 1}", "it is not compared"),
                                           ("/uvs/cmd: {twits.linear: 0.1}", "no field 'twits.linear'"),
                                           ("/uvs/state: {alphas: 0.1}", "no field 'alphas'")])
def test_a_bad_tolerance_file_is_bad_input(tmp_path, text, problem):
    tol = tmp_path / "tol.yaml"
    tol.write_text(text)
    with pytest.raises(UvsError, match=problem):
        diff_outputs(GOLDEN, GOLDEN, tol)


def test_a_field_given_covers_the_defaults_under_it(tmp_path):
    """`twist` in a tolerance file covers twist.linear and twist.angular, whose defaults would
    otherwise win as the longer prefixes; a default given as well stays the one given."""
    out = tmp_path / "cmd.mcap"

    def change(msg):
        lin = dataclasses.replace(msg.twist.linear, x=msg.twist.linear.x + 1e-3)
        return dataclasses.replace(msg, twist=dataclasses.replace(msg.twist, linear=lin))
    _rewrite(GOLDEN, out, "/uvs/cmd", 10, change)
    assert not diff_outputs(GOLDEN, out).equal
    loose = tmp_path / "loose.yaml"
    loose.write_text("/uvs/cmd:\n  twist: 0.1\n")
    assert diff_outputs(GOLDEN, out, loose).equal
    both = tmp_path / "both.yaml"
    both.write_text("/uvs/cmd:\n  twist: 0.1\n  twist.linear: 1.0e-7\n")
    (d,) = diff_outputs(GOLDEN, out, both).differences
    assert d.field == "twist.linear" and d.tolerance == 1e-7
    assert diff_outputs(GOLDEN, out, {"/uvs/cmd": {"twist": 0.1}}).equal     # a mapping alike


def test_an_annotations_metadata_number_is_compared_as_a_number_in_text(tmp_path):
    """The printed e_norm of /uvs/annotations' metadata differs in its 6th digit on another
    CPU near a rounding boundary: a number within the text tolerance, and a tolerance file can
    widen it; its key (e_norm) still exactly."""
    out = tmp_path / "ann.mcap"
    seen = {}

    def change(msg):
        meta = list(msg.metadata)
        k = next(i for i, kv in enumerate(meta) if kv.key == "e_norm")
        seen["was"] = meta[k].value
        meta[k] = dataclasses.replace(meta[k], value=f"{float(meta[k].value) * (1 + 2e-6):.6g}")
        seen["now"] = meta[k].value
        return dataclasses.replace(msg, metadata=meta)
    _rewrite(GOLDEN, out, "/uvs/annotations", 20, change)
    assert seen["was"] != seen["now"]
    assert diff_outputs(GOLDEN, out).equal
    strict = tmp_path / "strict.yaml"
    strict.write_text("/uvs/annotations:\n  metadata.value: {tol: 0, kind: text}\n")
    (d,) = diff_outputs(GOLDEN, out, strict).differences
    assert d.field == "metadata.value"


def test_cli_exit_codes_and_json(tmp_path):
    out = tmp_path / "changed.mcap"
    _rewrite(GOLDEN, out, "/uvs/cmd", 5, lambda m: dataclasses.replace(
        m, twist=dataclasses.replace(m.twist, linear=dataclasses.replace(m.twist.linear, x=m.twist.linear.x + 1e-3))))
    run = lambda *a: subprocess.run(uvs_cmd() + ["diff", *map(str, a)], capture_output=True, text=True)
    assert run(GOLDEN, GOLDEN).returncode == 0
    r = run(GOLDEN, out, "--json")
    assert r.returncode == 1
    (d,) = json.loads(r.stdout)["differences"]
    assert (d["channel"], d["field"], d["frame"], d["unit"]) == ("/uvs/cmd", "twist.linear", 5, "m/s")
    assert d["largest"] == pytest.approx(1e-3, rel=1e-6)
    r = run(GOLDEN, ROOT / "fixtures" / "logs" / "faults.mcap")
    assert r.returncode == 2 and "not a uvs replay output" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("keep", [0.3, 0.97])
def test_an_output_cut_short_is_refused_as_truncated_in_one_line(tmp_path, keep):
    """An output cut short (a crash, a full disk) cannot be compared: `uvs diff` and `uvs
    report` say the file is truncated, exit 2, instead of passing on the MCAP library's words
    on the garbage record where the cut fell."""
    cut = tmp_path / "cut.mcap"
    blob = GOLDEN.read_bytes()
    cut.write_bytes(blob[: int(len(blob) * keep)])
    commands = [["diff", str(GOLDEN), str(cut)]] + ([["report", str(cut), "-o", str(tmp_path / "cut.png")]]
                                                   if keep > 0.5 else [])
    for args in commands:
        r = subprocess.run(uvs_cmd() + args, capture_output=True, text=True)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"uvs: {cut}: truncated MCAP"), r.stderr
        assert "Traceback" not in r.stderr and "record" not in r.stderr and "limit" not in r.stderr


def test_a_channel_not_written_every_frame_counts_its_own_messages():
    """/uvs/camera_info is written when the camera estimate changes: its difference is placed
    by the channel's message, not called a frame of the log."""
    from uvs_cli.diff import FieldDiff

    cam = FieldDiff("/uvs/camera_info", "k", 1, 0.03, "px", 1e-4, 4, 4.6, 800.26, 800.23).line()
    assert "at message 4 of the channel (t = 4.600 s)" in cam and "frame" not in cam
    state = FieldDiff("/uvs/state", "alpha", 1, 1e-5, "1", 1e-7, 12, 1.2, 1.0, 1.00001).line()
    assert "at frame 12 (t = 1.200 s)" in state


def test_a_plain_numbers_unit_is_said_in_words():
    """e's unit is pixels for e1, e2 and a plain number for e3: the line says "no unit", not a
    bare "1" that reads as a value."""
    from uvs_cli.diff import DEFAULT_TOLERANCES, FieldDiff

    unit = DEFAULT_TOLERANCES["/uvs/state"]["e"]["unit"]
    line = FieldDiff("/uvs/state", "e", 3, 0.21, unit, 1e-4, 5, 0.5, 1.0, 1.21).line()
    assert "largest 0.21 px (e1, e2), no unit (e3 = -ln α1)" in line, line


def test_frames_missing_in_the_middle_are_named_by_their_stamps(tmp_path):
    """An output lacking frames in its middle (its input had a damaged chunk): messages are
    compared in order, so every later pair differs; the count line says which frames one of the
    two lacks, by stamp, so the report says where the difference is."""
    out = tmp_path / "gap.mcap"
    a = tmp_path / "a.mcap"
    _rewrite(GOLDEN, a, "/uvs/cmd", 30, None)
    _rewrite(a, out, "/uvs/cmd", 30, None)          # frames 30 and 31 gone (0.1 s a frame)
    r = diff_outputs(GOLDEN, out)
    line = next(ln for ln in r.message.splitlines() if "/uvs/cmd (message count)" in ln)
    assert "B lacks 2 frame(s) stamped 3.000–3.100 s after the first" in line, line
    assert "first at frame 30 (t = 3.000 s)" in line, line      # where they part, not where B ends
    back = diff_outputs(out, GOLDEN).message
    assert "A lacks 2 frame(s) stamped 3.000–3.100 s after the first" in back, back


def test_an_rbar_against_an_invalid_frames_zeros_says_which_is_which(tmp_path):
    """A frame valid in one output and invalid (R̄ all zeros) in the other has no angle to
    report: the line says what each holds instead of only where."""
    out = tmp_path / "zeros.mcap"
    _rewrite(GOLDEN, out, "/uvs/state", 12, lambda m: dataclasses.replace(m, rbar=np.zeros(9)))
    (d,) = diff_outputs(GOLDEN, out).differences
    assert d.field == "rbar" and not np.isfinite(d.largest)
    assert d.line().endswith("first at frame 12 (t = 1.200 s): an R̄ != zeros (an invalid frame)"), d.line()


def test_a_camera_estimate_missing_is_counted_in_messages_not_frames(tmp_path):
    """/uvs/camera_info is not written every frame: a count difference there names the
    messages one output lacks, not frames."""
    from uvs_cli.logs.readback import read_derived

    src = ROOT / "fixtures" / "golden" / "approach.golden.mcap"
    if not read_derived(src).get("/uvs/camera_info"):
        pytest.skip("the golden output has no /uvs/camera_info")
    out = tmp_path / "cam.mcap"
    _rewrite(src, out, "/uvs/camera_info", 0, None)
    line = next(ln for ln in diff_outputs(src, out).message.splitlines() if "/uvs/camera_info (message count)" in ln)
    assert "B lacks 1 message(s) stamped" in line and "frame(s)" not in line, line
