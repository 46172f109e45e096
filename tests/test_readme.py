"""The README is what a user reads first: short, self-contained, about the tool.

It must fit a screenful of sections (under 150 lines), hold the Quick start's two commands, link
only inside the repository (a clone has nothing beside it), and speak of the tool, not of how it
was made."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEXT = (ROOT / "README.md").read_text()


def _section(title: str) -> str:
    start = TEXT.index(f"## {title}")
    end = TEXT.find("\n## ", start + 3)
    return TEXT[start: end if end >= 0 else len(TEXT)]


def test_the_readme_is_short():
    assert len(TEXT.splitlines()) < 150


def test_the_quick_start_is_one_block_of_two_commands():
    blocks = re.findall(r"```(?:bash|sh)?\n(.*?)```", _section("Quick start"), flags=re.S)
    assert len(blocks) == 1
    commands = [ln for ln in blocks[0].splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert len(commands) == 2
    assert "uvs replay fixtures/" in commands[0] and "pytest" in commands[1]


def test_every_link_stays_inside_the_repository():
    for target in re.findall(r"\]\(([^)]+)\)", TEXT):
        if target.startswith(("http://", "https://", "#")):
            continue
        assert not target.startswith(".."), target
        assert (ROOT / target.split("#")[0]).exists(), target


def test_it_speaks_of_the_tool_only():
    for word in (r"\bSPEC\b", r"\bissues?\b", r"\bsessions?\b", r"\baim\b"):
        assert not re.search(word, TEXT, flags=re.I), word
