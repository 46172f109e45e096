"""The pipeline's writer thread: calls land in order, an error in the thread reaches the caller,
and an aborted run leaves nothing at the output path (real OutputWriter, real files)."""

from __future__ import annotations

import dataclasses

import pytest
from mcap.reader import make_reader

from uvs_cli.logs.reader import RawMessage
from uvs_cli.logs.writer import OutputWriter
from uvs_cli.pipeline import _writer_thread


def _raw(k: int, data: bytes | None = None) -> RawMessage:
    return RawMessage(topic="/t", schema_name="", schema_encoding="", schema_data=b"",
                      message_encoding="raw", channel_metadata={}, data=data if data is not None else bytes([k]) * 100,
                      log_time=1000 + k, publish_time=1000 + k, sequence=k)


def test_calls_are_written_in_order(tmp_path):
    out = tmp_path / "o.mcap"
    with OutputWriter(out, "json") as ow, _writer_thread(ow) as w:
        for k in range(200):  # more than the queue holds: the producer waits, nothing is lost
            w.copy(_raw(k))
    with open(out, "rb") as f:
        got = [(m.log_time, m.data) for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert got == [(1000 + k, bytes([k]) * 100) for k in range(200)]


def test_an_error_in_the_thread_reaches_the_caller_and_no_output_is_left(tmp_path):
    out = tmp_path / "o.mcap"
    bad = dataclasses.replace(_raw(1), log_time="not a time")  # the mcap writer cannot pack it
    with pytest.raises(ValueError, match="invalid literal"):  # raised in the thread by copy()
        with OutputWriter(out, "json") as ow, _writer_thread(ow) as w:
            w.copy(_raw(0))
            w.copy(bad)
            for k in range(2, 100):
                w.copy(_raw(k))
    assert not out.exists()
    assert not list(tmp_path.iterdir())  # the temporary file is gone too
