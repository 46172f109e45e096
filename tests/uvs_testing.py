"""Helpers shared by the end-to-end tests (importable from every test: tests/ is on sys.path
through tests/conftest.py in pytest's prepend import mode)."""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]
# shared/ lies beside the clone, in CI as on a developer's machine
SPEC_CHECK = ROOT.parent / "shared" / "tools" / "spec_check.py"


def uvs_cmd() -> list[str]:
    """The console script of the interpreter running the tests (python -m uvs_cli as a fallback)."""
    exe = shutil.which("uvs", path=str(Path(sys.executable).parent)) or shutil.which("uvs")
    return [exe] if exe else [sys.executable, "-m", "uvs_cli"]


def make_golden() -> ModuleType:
    """tools/make_golden.py as a module: the fixtures' replay recipe that made the golden files."""
    if "make_golden" in sys.modules:
        return sys.modules["make_golden"]
    spec = importlib.util.spec_from_file_location("make_golden", ROOT / "tools" / "make_golden.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["make_golden"] = mod
    spec.loader.exec_module(mod)
    return mod
