"""`uvs diff A B`: compare the derived channels of two `uvs replay` outputs (SPEC §6).

The derived channels are `/uvs/cmd`, `/uvs/state` and `/uvs/annotations` (SPEC §7). They are
compared message by message: message counts exactly, strings and bools exactly, numbers with
``np.isclose(a, b, rtol, atol)`` (NaN equals NaN, so an output compares equal to itself).
Channel metadata (uvs_version, sha256 of config/target) is deliberately not compared: a golden file
must survive a version bump that changes no number. Times compare by value whatever their spelling
(foxglove json ``{sec, nsec}`` or ROS ``{sec, nanosec}``), so the replay of the same images from an
MCAP, a ROS 1 bag or a ROS 2 bag compares equal.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uvs_cli.logs.readback import read_derived

DERIVED_TOPICS = ("/uvs/cmd", "/uvs/state", "/uvs/annotations")


@dataclass
class DiffResult:
    equal: bool
    message: str  # one line: the first difference (topic[index].field: a != b), or the verdict


def _plain(x: Any) -> Any:
    """Decoded messages may hold numpy arrays or dataclasses; reduce to dict/list/scalars."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, dict):
        if set(x) == {"sec", "nsec"}:  # foxglove json time == builtin_interfaces/Time
            return {"sec": _plain(x["sec"]), "nanosec": _plain(x["nsec"])}
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if hasattr(x, "__dataclass_fields__"):
        return {k: _plain(getattr(x, k)) for k in x.__dataclass_fields__}
    return x


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _is_constant(key: str) -> bool:
    """ROS message constants (UPPER_CASE, e.g. foxglove_msgs' LINE_LIST) decode as keys of the
    ROS families only; they are part of the type, not of the message."""
    return key.isupper()


def _fmt(x: Any) -> str:
    s = repr(x)
    return s if len(s) <= 60 else s[:57] + "..."


def _first_difference(a: Any, b: Any, path: str, rtol: float, atol: float) -> str | None:
    """Path and values of the first difference between two decoded values, None when equal."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in a:
            if k not in b:
                if _is_constant(k):
                    continue
                return f"{path}.{k}: missing in B"
            d = _first_difference(a[k], b[k], f"{path}.{k}", rtol, atol)
            if d:
                return d
        for k in b:
            if k not in a and not _is_constant(k):
                return f"{path}.{k}: missing in A"
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path}: length {len(a)} != {len(b)}"
        if a and all(_is_number(v) for v in a) and all(_is_number(v) for v in b):
            # Vectorised for the long float arrays (rbar, phi1, ...); same semantics as below.
            va, vb = np.asarray(a, float), np.asarray(b, float)
            close = np.isclose(va, vb, rtol=rtol, atol=atol, equal_nan=True)
            if close.all():
                return None
            i = int(np.argmin(close))
            return f"{path}[{i}]: {a[i]!r} != {b[i]!r}"
        for i, (x, y) in enumerate(zip(a, b)):
            d = _first_difference(x, y, f"{path}[{i}]", rtol, atol)
            if d:
                return d
        return None
    if _is_number(a) and _is_number(b):
        if np.isclose(float(a), float(b), rtol=rtol, atol=atol, equal_nan=True):
            return None
        return f"{path}: {a!r} != {b!r}"
    if type(a) is not type(b) or a != b:
        return f"{path}: {_fmt(a)} != {_fmt(b)}"
    return None


def diff_outputs(a: Path, b: Path, rtol: float = 1e-9, atol: float = 1e-12) -> DiffResult:
    """Compare the derived channels of outputs ``a`` and ``b``; the message names the first
    differing topic, message index and field, e.g. ``/uvs/state[12].phi1[3]: 0.1 != 0.2``.

    Raises UvsError (LogError) when either file cannot be read.
    """
    da, db = read_derived(Path(a)), read_derived(Path(b))
    for topic in DERIVED_TOPICS:
        ma, mb = da.get(topic), db.get(topic)
        if ma is None and mb is None:
            continue
        if ma is None or mb is None:
            where = "A" if ma is None else "B"
            return DiffResult(False, f"{topic}: channel missing in {where} ({a if ma is None else b})")
        if len(ma) != len(mb):
            return DiffResult(False, f"{topic}: {len(ma)} messages != {len(mb)} messages")
        for k, (x, y) in enumerate(zip(ma, mb)):
            d = _first_difference(_plain(x), _plain(y), f"{topic}[{k}]", rtol, atol)
            if d:
                return DiffResult(False, d)
    counts = ", ".join(f"{t} {len(da[t])}" for t in DERIVED_TOPICS if t in da)
    if not counts:
        return DiffResult(False, f"{a}: no derived /uvs/* channels (not a uvs replay output?)")
    return DiffResult(True, f"equal within rtol={rtol:g}, atol={atol:g} ({counts} messages)")
