"""Reading any target file (SPEC §4), and what every kind of target refuses alike.

Below every target kind's module (vision.target, vision.faces_target), so that they share it
and vision.target's ``load_target`` can hand each ``kind:`` to its own parser.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import yaml

from uvs_cli.errors import TargetError

__all__ = ["read_target_file", "PLANAR_DIRECTIONS"]

# the refusal of a target whose vanishing directions all lie in one plane (one board, one face,
# a flat plate of points): R̄ = A R A⁻¹ of (11)-(16) is then not determined by them
PLANAR_DIRECTIONS = ("all vanishing directions lie in one plane: R̄ needs a direction off it, "
                     "such as a second face, or a calibrated camera")


def read_target_file(path: str | Path) -> tuple[dict, str]:
    """A target file's YAML mapping and the sha256 of its bytes (TargetError naming the file
    when it cannot be read, is not YAML, or is not a mapping), for every kind of target."""
    p = str(path)
    try:
        data_bytes = Path(path).read_bytes()
    except OSError as exc:
        raise TargetError(f"{p}: cannot read target file ({exc.strerror or exc})") from None
    try:
        raw = yaml.safe_load(data_bytes)
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        where = f" at line {line + 1}" if line is not None else ""
        raise TargetError(f"{p}: invalid YAML{where}") from None
    if not isinstance(raw, dict):
        raise TargetError(f"{p}: target file must be a YAML mapping")
    return raw, hashlib.sha256(data_bytes).hexdigest()

