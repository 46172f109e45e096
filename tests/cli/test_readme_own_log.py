"""The README's "Use it on your own log" section runs as written: its fenced commands, in a fresh
folder that sees the repository's fixtures/, one after the other, each exiting 0, and the replay
is valid on every frame."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SECTION = "## Use it on your own log"


def _commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    start = text.index(SECTION)
    end = text.find("\n## ", start + len(SECTION))
    body = text[start: end if end >= 0 else len(text)]
    blocks = re.findall(r"```(?:bash|sh)?\n(.*?)```", body, flags=re.S)
    return [ln.strip() for b in blocks for ln in b.splitlines() if ln.strip() and not ln.strip().startswith("#")]


@pytest.mark.slow
def test_the_own_log_section_runs_as_written(tmp_path):
    cmds = _commands()
    assert [c.split()[:2] for c in cmds] == [["uvs", "simulate"], ["uvs", "init"], ["uvs", "replay"]]
    (tmp_path / "fixtures").symlink_to(ROOT / "fixtures")
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    out = ""
    for cmd in cmds:
        r = subprocess.run(["bash", "-c", cmd], cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=600)
        assert r.returncode == 0, f"{cmd}\n{r.stderr}"
        out = r.stdout
    frames = int(re.search(r"frames\s*│\s*(\d+)", out).group(1))
    valid = int(re.search(r"\bvalid\s*│\s*(\d+)", out).group(1))
    assert frames == valid == 101, out
