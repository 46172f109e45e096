"""A desired image that cannot be read because the log is damaged is refused with the damage
first: the likely cause, not a config mistake to look for."""

import shutil
import subprocess

import pytest
from mcap.reader import make_reader

from uvs_cli.config import load_config
from uvs_cli.errors import UvsError
from uvs_cli.replay.run import ReplayOptions, replay
from uvs_testing import ROOT, uvs_cmd

LOG = ROOT / "fixtures" / "logs" / "approach.mcap"
CONFIG = ROOT / "fixtures" / "configs" / "approach.yaml"


def _every_chunk_damaged(tmp_path):
    log = tmp_path / "damaged.mcap"
    shutil.copyfile(LOG, log)
    with open(LOG, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    data = bytearray(log.read_bytes())
    for c in chunks:                     # a few bytes in the middle of each chunk's records
        mid = c.chunk_start_offset + c.chunk_length // 2
        data[mid:mid + 8] = bytes(b ^ 0xFF for b in data[mid:mid + 8])
    log.write_bytes(bytes(data))
    return log, len(chunks)


def test_every_chunk_damaged_names_the_damage_before_the_missing_desired_image(tmp_path):
    log, _ = _every_chunk_damaged(tmp_path)
    before = log.read_bytes()
    with pytest.raises(UvsError) as ex:
        replay(ReplayOptions(log=log, config=load_config(CONFIG), out=tmp_path / "out.mcap", jobs=0))
    msg = str(ex.value)
    assert "damaged chunk" in msg and msg.index("damaged chunk") < msg.index("desired"), msg
    assert "\n" not in msg
    assert log.read_bytes() == before and not (tmp_path / "out.mcap").exists()


def test_uvs_info_on_a_log_with_no_readable_message_says_so_in_one_line(tmp_path):
    """`uvs info`: exit 2, the file, that nothing could be read, then every damaged chunk."""
    log, n_chunks = _every_chunk_damaged(tmp_path)
    r = subprocess.run([*uvs_cmd(), "info", str(log)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r
    assert r.stderr.count("\n") == 1 and r.stderr.startswith(f"uvs: {log}: no message could be read: skipped"), r.stderr
    assert r.stderr.count("damaged chunk") == n_chunks > 1 and r.stdout == ""
