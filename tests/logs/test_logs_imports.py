"""The modules of uvs_cli/logs import one another without a circle, and none takes another's
underscore name: imports inside functions count too (a lazy import hides a circle, it does
not remove it)."""

from __future__ import annotations

import ast
from pathlib import Path

import uvs_cli.logs

LOGS = Path(uvs_cli.logs.__file__).parent


def _imports(path: Path) -> list[tuple[str, list[str]]]:
    """(sibling module, names taken) of every relative import of one module of logs/."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
            out.append((node.module.split(".")[0], [a.name for a in node.names]))
    return out


def _graph() -> dict[str, set[str]]:
    modules = {p.stem for p in LOGS.glob("*.py")}
    return {p.stem: {m for m, _ in _imports(p) if m in modules and m != p.stem} for p in LOGS.glob("*.py")}


def _circle(graph: dict[str, set[str]]) -> list[str] | None:
    """One circle of ``graph`` (its modules in order), or None."""
    state: dict[str, int] = {}   # 1: on the path being walked, 2: done
    path: list[str] = []

    def walk(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return path[path.index(n):] + [n]
            if n not in state and (found := walk(n)):
                return found
        state[m] = 2
        path.pop()
        return None

    for m in sorted(graph):
        if m not in state and (found := walk(m)):
            return found
    return None


def test_the_circle_finder_finds_a_circle():
    assert _circle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _circle({"a": {"b"}, "b": set()}) is None


def test_no_module_of_logs_imports_itself_through_others():
    assert _circle(_graph()) is None


def test_no_module_of_logs_takes_another_ones_private_name():
    taken = [(p.name, m, n) for p in LOGS.glob("*.py") for m, names in _imports(p) for n in names
             if n.startswith("_")]
    assert taken == []
