"""The pipeline's writer thread: calls land in order, an error in the thread reaches the caller,
and an aborted run leaves nothing at the output path (real OutputWriter, real files)."""

from __future__ import annotations

import dataclasses
import threading
import time

import pytest
from mcap.reader import make_reader

from uvs_cli.logs.reader import RawMessage
from uvs_cli.logs.writer import OutputWriter
from uvs_cli.replay.execution import writer_thread as _writer_thread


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


def test_a_lost_wake_up_does_not_hang_the_writer(tmp_path):
    """A Ctrl-C landing inside the main thread's Queue.put can leave an item queued with nobody
    notified; the thread must still find it (a stack dump caught replay hanging on exactly this)."""
    out = tmp_path / "o.mcap"
    with OutputWriter(out, "json") as ow, _writer_thread(ow) as w:
        w.copy(_raw(0))
        deadline = time.monotonic() + 5.0
        while ow.count < 1 and time.monotonic() < deadline:  # the thread is idle, waiting
            time.sleep(0.01)
        time.sleep(0.05)
        assert w._room[True].acquire(timeout=1.0)  # as _call does, then
        w._q.queue.append((ow.copy, (_raw(1),), True))  # enqueued behind the Condition's back
        w._q.queue.append(None)  # ... and so is the end: finish() must return all the same
        w._thread.join(5.0)
        assert not w._thread.is_alive()
    with open(out, "rb") as f:
        assert [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)] == [1000, 1001]


def test_after_an_interrupt_with_a_full_queue_the_writer_is_left_promptly(tmp_path):
    """On the exception path finish(discard=True) returns without waiting for room in the
    queue (run in a thread so that a regression fails here instead of hanging the suite)."""
    out = tmp_path / "o.mcap"
    caught: list = []

    def run() -> None:
        try:
            with OutputWriter(out, "json") as ow, _writer_thread(ow) as w:
                for heavy in (True, False):  # every slot taken, as if the writer had missed
                    while w._room[heavy].acquire(blocking=False):  # every wake-up
                        w._q.queue.append((lambda: None, (), heavy))
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            caught.append(True)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    th.join(20.0)
    assert not th.is_alive() and caught == [True]
    assert not out.exists()


def test_derived_messages_do_not_wait_for_a_busy_writer_but_input_copies_do(tmp_path):
    """While the writer is stuck in a slow call (a disk sync, a chunk copy), the servo loop can
    still hand it the derived messages of many frames: it must not stop handing out work to
    the workers. Copies of input messages (a raw image each) are bounded at 16 waiting."""
    out = tmp_path / "o.mcap"
    gate = threading.Event()
    copied: list[int] = []
    with OutputWriter(out, "json") as ow, _writer_thread(ow) as w:
        w.call(gate.wait, 10.0)              # the writer is busy until the gate opens
        t0 = time.monotonic()
        for k in range(500):                 # 500 frames' commands, a few hundred bytes each
            w.write_cmd(1000 + k, 1000 + k, "cam", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        assert time.monotonic() - t0 < 5.0 and gate.is_set() is False

        def copy_many() -> None:
            for k in range(20):
                w.copy(_raw(k))
                copied.append(k)

        th = threading.Thread(target=copy_many, daemon=True)
        th.start()
        th.join(1.0)
        assert th.is_alive() and len(copied) == 16  # the 17th waits for room
        gate.set()
        th.join(10.0)
        assert not th.is_alive() and len(copied) == 20
    with open(out, "rb") as f:
        topics = [c.topic for _, c, _ in make_reader(f).iter_messages(log_time_order=False)]
    assert topics.count("/uvs/cmd") == 500 and topics.count("/t") == 20


@pytest.mark.parametrize("family", ["ros2", "json", "ros1"])
def test_annotations_and_quality_wait_encoded_where_the_writer_can_and_are_stored_the_same(tmp_path, family):
    """The servo loop outruns the writer at the end of a long log, so what waits is kept
    small: a frame's annotations and quality record are queued as their bytes where encoding
    them needs nothing of the writer's state (ros2, json), as dicts otherwise (ros1); either way
    OUT holds the same messages as the dicts written directly."""
    import numpy as np

    from uvs_cli.logs.image_annotations import image_annotations

    ann = image_annotations(5, points=np.arange(8.0).reshape(4, 2) + 100, points_des=np.arange(8.0).reshape(4, 2),
                            lines=[np.array([1.0, -1.0, 3.0])], size=(640, 480), status="ok", e_norm=0.25)
    status = {"level": 0, "name": "uvs", "message": "ok", "hardware_id": "",
              "values": [{"key": "n_corners", "value": "50"}, {"key": "e_norm", "value": "0.25"}]}
    stored = []
    for how in ("direct", "queued"):
        out = tmp_path / f"{how}.mcap"
        with OutputWriter(out, family) as ow:
            if how == "direct":
                ow.write_annotations(5, 5, ann)
                ow.write_quality(5, status)
            else:
                with _writer_thread(ow) as w:
                    made = ow.annotations_message(ann), ow.quality_message(status)
                    assert isinstance(made[0], bytes) == (family in ("ros2", "json"))
                    assert isinstance(made[1], bytes) == (family == "ros2")
                    w.write_annotations(5, 5, ann)
                    w.write_quality(5, status)
        with open(out, "rb") as f:
            stored.append(sorted((c.topic, m.data) for _, c, m in make_reader(f).iter_messages()))
    assert stored[0] == stored[1] and len(stored[0]) == 2
