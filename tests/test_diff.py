"""`uvs diff` semantics on real outputs: the golden replay outputs, and copies of them re-encoded
with one field changed (through rosbags and the mcap writer, not by patching bytes)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from uvs_cli.diff import diff_outputs
from uvs_cli.errors import UvsError
from uvs_cli.logs.schemas import full_name, typestore_from_schema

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


def _scaled(field: str, i: int, factor: float):
    def change(msg):
        arr = np.array(getattr(msg, field), dtype=float)
        assert arr[i] != 0.0
        arr[i] *= factor
        return dataclasses.replace(msg, **{field: arr})
    return change


def test_an_output_equals_itself():
    r = diff_outputs(GOLDEN, GOLDEN)
    assert r.equal, r.message


def test_a_changed_number_is_named_by_topic_index_and_field(tmp_path):
    out = tmp_path / "changed.mcap"
    _rewrite(GOLDEN, out, "/uvs/state", 12, _scaled("alpha", 2, 1.01))
    r = diff_outputs(GOLDEN, out)
    assert not r.equal
    assert r.message.startswith("/uvs/state[12].alpha[2]: "), r.message
    a, b = (float(x) for x in r.message.split(": ")[1].split(" != "))
    assert b == pytest.approx(1.01 * a, rel=1e-12)


def test_tolerances_are_those_of_np_isclose(tmp_path):
    out = tmp_path / "tiny.mcap"
    _rewrite(GOLDEN, out, "/uvs/state", 12, _scaled("alpha", 2, 1 + 1e-11))
    assert diff_outputs(GOLDEN, out).equal  # |Δ| = 1e-11 |a| <= rtol |b| with rtol 1e-9
    strict = diff_outputs(GOLDEN, out, rtol=1e-12, atol=0.0)
    assert not strict.equal and strict.message.startswith("/uvs/state[12].alpha[2]")


def test_strings_compare_exactly(tmp_path):
    out = tmp_path / "status.mcap"
    _rewrite(GOLDEN, out, "/uvs/state", 3, lambda m: dataclasses.replace(m, status=m.status + "!"))
    r = diff_outputs(GOLDEN, out)
    assert not r.equal and r.message.startswith("/uvs/state[3].status: "), r.message


def test_a_missing_message_is_a_count_difference(tmp_path):
    out = tmp_path / "short.mcap"
    _rewrite(GOLDEN, out, "/uvs/cmd", 7, None)
    r = diff_outputs(GOLDEN, out)
    assert not r.equal and r.message.startswith("/uvs/cmd: 93 messages != 92"), r.message


def test_not_an_output_is_bad_input(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap at all")
    with pytest.raises(UvsError):
        diff_outputs(GOLDEN, bad)
