"""A recording cut by a crash, through the real `uvs replay` pipeline: the run goes on over the
messages before the cut and says how many it recovered (SPEC §6)."""

from pathlib import Path

import pytest
import yaml
from uvs_testing import rechunk, run_spec_check

from uvs_cli.logs.reader import open_log

pipeline = pytest.importorskip("uvs_cli.replay.run")
simulator = pytest.importorskip("uvs_cli.sim.simulator")
from uvs_cli.config import load_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
APPROACH = ROOT / "fixtures" / "configs" / "approach.yaml"


def test_replay_of_a_cut_recording(tmp_path):
    doc = yaml.safe_load(APPROACH.read_text())
    doc["target"] = str((APPROACH.parent / doc["target"]).resolve())
    doc["simulation"].update(rate=5, duration=2)
    doc["topic"] = "/camera/image_raw"  # raw images: simulate names the topic by what it holds
    cfg_path = tmp_path / "tiny.yaml"
    cfg_path.write_text(yaml.safe_dump(doc, sort_keys=False))
    cfg = load_config(cfg_path)
    log = tmp_path / "sim.mcap"
    simulator.simulate(cfg, tmp_path / "sim_big_chunks.mcap", seed=1)
    rechunk(tmp_path / "sim_big_chunks.mcap", log)  # a recorder's small chunks, so a cut keeps some
    blob = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(blob[: int(len(blob) * 0.6)])
    reader = open_log(cut)
    topic = reader.choose_topic(cfg.topic)
    n_cut = sum(1 for _ in reader.iter_frames(topic, decode=False))
    n_full = sum(1 for _ in open_log(log).iter_frames(topic, decode=False))
    assert 0 < n_cut < n_full
    summary = pipeline.replay(pipeline.ReplayOptions(log=cut, config=cfg, out=tmp_path / "out.mcap", jobs=1))
    assert summary.frames == n_cut
    assert any("truncated" in w and "messages" in w for w in summary.warnings)
    res = run_spec_check(summary.out)
    assert res.returncode == 0, res.stdout


def test_a_recording_cut_before_its_first_message_is_refused_naming_the_cut(tmp_path):
    """A file cut inside its first chunk holds no message: the one line names the missing topic
    and says why it is missing (the cut), exit 2, no output. It said only "no topic" before."""
    import subprocess

    from uvs_testing import final_lines, uvs_cmd

    cut = tmp_path / "cut.mcap"
    cut.write_bytes((ROOT / "fixtures" / "logs" / "approach.mcap").read_bytes()[:1000])
    out = tmp_path / "out.mcap"
    r = subprocess.run(uvs_cmd() + ["replay", str(cut), "-c", str(APPROACH), "-o", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = final_lines(r.stderr)
    # the damage first, the missing topic as its consequence
    assert len(lines) == 1 and lines[0].startswith(f"uvs: {cut}: truncated or damaged MCAP"), r.stderr
    assert "recovered 0 messages" in lines[0] and "; so no topic" in lines[0], lines
    assert "Traceback" not in r.stderr and not out.exists()


def test_desired_last_of_a_cut_recording_says_it_is_not_the_recordings_last(tmp_path):
    """desired: last reads the goal off the recording's end; in a file cut short that frame is
    lost, and the last frame before the cut stands in for it: the run says so."""
    doc = yaml.safe_load(APPROACH.read_text())
    doc["target"] = str((APPROACH.parent / doc["target"]).resolve())
    doc["desired"] = "last"
    cfg_path = tmp_path / "last.yaml"
    cfg_path.write_text(yaml.safe_dump(doc, sort_keys=False))
    cfg = load_config(cfg_path)
    from uvs_testing import short_log

    log = tmp_path / "small_chunks.mcap"
    rechunk(short_log(tmp_path, frames=24), log, 60_000)
    blob = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(blob[: int(len(blob) * 0.6)])
    summary = pipeline.replay(pipeline.ReplayOptions(log=cut, config=cfg, out=tmp_path / "out.mcap", jobs=1))
    assert any("desired: last is the last frame before the file's cut" in w for w in summary.warnings), \
        summary.warnings
    whole = pipeline.replay(pipeline.ReplayOptions(log=log, config=cfg, out=tmp_path / "whole.mcap", jobs=1))
    assert not any("file's cut" in w for w in whole.warnings), whole.warnings


def _message_index_records(blob: bytes, path: Path) -> list[tuple[int, int]]:
    """(offset of its time, offset of its chunk offset) in the file of every record of the
    message indexes after the first chunk (outside every CRC)."""
    import struct

    from mcap.reader import make_reader

    with open(path, "rb") as f:
        ci = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)[0]
    pos, end, out = ci.chunk_start_offset + ci.chunk_length, ci.chunk_start_offset + ci.chunk_length + ci.message_index_length, []
    while pos < end:
        length = struct.unpack_from("<Q", blob, pos + 1)[0]
        body = pos + 9                       # channel id (2), records length (4), then (time, offset) pairs
        out += [(r, r + 8) for r in range(body + 6, pos + 9 + length, 16)]
        pos += 9 + length
    return out


@pytest.mark.parametrize("what, change", [("time", lambda v: v ^ (1 << 40)), ("time", lambda v: v + 1),
                                          ("offset", lambda v: v + 1), ("offset", lambda v: v ^ (1 << 33))])
def test_a_damaged_message_index_costs_nothing(tmp_path, what, change):
    """A message index (after each chunk, outside every CRC) with one entry's time or offset
    damaged: the replay neither fails nor reorders or loses a frame. An entry that cannot be
    right makes the index untrusted (the log is read record by record); one that is plausible
    but points elsewhere is found in its chunk by its channel and time."""
    import struct

    from uvs_cli import ReplayOptions, replay
    from uvs_cli.diff import diff_outputs

    log = ROOT / "fixtures" / "logs" / "approach.mcap"
    cfg = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
    blob = bytearray(log.read_bytes())
    t_at, o_at = _message_index_records(bytes(blob), log)[7]
    at = t_at if what == "time" else o_at
    struct.pack_into("<Q", blob, at, change(struct.unpack_from("<Q", blob, at)[0]))
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(blob))
    ref = replay(ReplayOptions(log=log, config=cfg, out=tmp_path / "ref.mcap", jobs=2))
    got = replay(ReplayOptions(log=damaged, config=cfg, out=tmp_path / "got.mcap", jobs=2))
    assert got.frames == ref.frames == 101 and got.valid == ref.valid
    r = diff_outputs(tmp_path / "ref.mcap", tmp_path / "got.mcap")
    assert r.equal, r.message


def test_a_damaged_header_length_keeps_every_input_message_in_the_output(tmp_path):
    """The approach log with its header record's length damaged (a flipped byte): the replay's
    copy of the input goes on at the first chunk it has not copied, so OUT holds every input
    message, and the derived channels equal those of the intact log."""
    from uvs_cli import ReplayOptions, replay
    from uvs_cli.diff import diff_outputs

    log = ROOT / "fixtures" / "logs" / "approach.mcap"
    cfg = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
    blob = bytearray(log.read_bytes())
    blob[9] ^= 0xFF
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(blob))
    replay(ReplayOptions(log=log, config=cfg, out=tmp_path / "ref.mcap", jobs=1))
    replay(ReplayOptions(log=damaged, config=cfg, out=tmp_path / "got.mcap", jobs=1))
    topics = lambda p: sorted((r.topic, r.log_time, r.data) for r in open_log(p).iter_raw()   # noqa: E731
                              if not r.topic.startswith("/uvs/"))
    assert topics(tmp_path / "got.mcap") == topics(log)
    assert diff_outputs(tmp_path / "ref.mcap", tmp_path / "got.mcap").equal
