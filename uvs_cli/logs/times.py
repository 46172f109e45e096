"""Log times in words: ISO 8601 UTC to the nanosecond (log times are ns since the Unix epoch)."""

from __future__ import annotations

from datetime import datetime, timezone

__all__ = ["iso_utc"]


def iso_utc(ns: int) -> str:
    """``2023-11-14T22:13:23.300000000Z`` for a log time in ns."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return datetime.fromtimestamp(sec, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%S") + f".{nsec:09d}Z"
