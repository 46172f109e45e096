"""An input's own /uvs/* topics (an earlier replay's output, a `uvs simulate` log) are copied
onto /input/uvs/*, and the writer says so: ``OutputWriter.renamed`` lists what it moved, read
here against the topics of the file it wrote, and ``renaming_note`` is the line a run prints."""

from __future__ import annotations

from mcap.reader import make_reader

from uvs_cli.logs.reader import RawMessage
from uvs_cli.logs.writer import OutputWriter, renaming_note


def _raw(topic: str, t: int) -> RawMessage:
    return RawMessage(topic, "std_msgs/msg/String", "ros2msg", b"string data\n", "cdr", {},
                      b"\x00\x01\x00\x00\x02\x00\x00\x00a\x00", t, t)


def _topics(path) -> set[str]:
    with open(path, "rb") as f:
        return {c.topic for c in make_reader(f).get_summary().channels.values()}


def test_the_writer_lists_the_input_topics_it_moved(tmp_path):
    out = tmp_path / "out.mcap"
    with OutputWriter(out, "ros2") as w:
        for k, topic in enumerate(["/cam", "/uvs/state", "/uvs/cmd", "/uvs/state", "/uvsx", "/sim/pose"]):
            w.copy(_raw(topic, 1000 + k))
    assert w.renamed == {"/uvs/cmd": "/input/uvs/cmd", "/uvs/state": "/input/uvs/state"}
    written = _topics(out)
    assert all(new in written and old not in written for old, new in w.renamed.items())
    assert {"/cam", "/uvsx", "/sim/pose"} <= written  # the others keep their own topic


def test_nothing_moved_means_no_note(tmp_path):
    with OutputWriter(tmp_path / "out.mcap", "ros2") as w:
        w.copy(_raw("/cam", 1))
    assert w.renamed == {} and renaming_note(w.renamed) is None


def test_the_note_names_every_topic_moved_where_and_why():
    note = renaming_note({"/uvs/state": "/input/uvs/state", "/uvs/cmd": "/input/uvs/cmd"})
    assert "\n" not in note
    assert "/uvs/cmd and /uvs/state" in note and "/input/uvs/cmd and /input/uvs/state" in note
    assert "this run's" in note  # why: OUT's /uvs/* are this run's alone
