"""What the commands share: tables and numbers as printed, JSON without NaN, the options
several commands take (-j, --compression, -o and its old spelling) and the config as loaded
with its gain warnings."""

from __future__ import annotations

import json
import math
import os
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional

import typer

if TYPE_CHECKING:
    from rich.table import Table

from uvs_cli.errors import UvsError
from uvs_cli.files import write_text


def fmt(x: Any) -> str:
    if x is None or x == "":
        return "-"           # an empty cell reads as a rendering fault
    if isinstance(x, float):
        return "nan" if math.isnan(x) else f"{x:.6g}"
    return str(x)


def dict_table(title: str, d: dict[str, Any]) -> "Table":
    from rich.table import Table

    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column("key", style="bold")
    table.add_column("value")
    for k, v in d.items():
        if isinstance(v, dict):
            v = ", ".join(f"{kk}: {fmt(vv)}" for kk, vv in v.items()) or "-"
        elif isinstance(v, (list, tuple)):
            v = "; ".join(fmt(x) for x in v) or "-"
        table.add_row(str(k), fmt(v))
    return table

def out_alias(out: Optional[Path], alias: Optional[Path]) -> Optional[Path]:
    """-o/--out, or the older spelling --output (hidden, still accepted)."""
    if out is not None and alias is not None:
        raise UvsError("give -o/--out once (--output is the same option)")
    return out if out is not None else alias


def _jsonable(x: Any) -> Any:
    """JSON has no NaN or infinity: they become null (a reader's json.loads would choke)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def print_json(data: Any) -> None:
    typer.echo(json.dumps(_jsonable(data), indent=2, default=str))


def write_json(path: Path, data: Any) -> None:
    write_text(path, json.dumps(_jsonable(data), indent=2, default=str) + "\n")

class LogFormat(str, Enum):
    """A log or output format: MCAP, ROS 1 bag, ROS 2 bag (MCAP storage)."""
    mcap = "mcap"
    rosbag1 = "rosbag1"
    rosbag2 = "rosbag2"


class Compression(str, Enum):
    auto = "auto"
    zstd = "zstd"
    lz4 = "lz4"
    none = "none"


def jobs_option(jobs: int | None) -> int:
    """-j capped at the core count, with a note on stderr when it was cut."""
    from uvs_cli.workers import capped_jobs

    n, note = capped_jobs(jobs)
    if note:
        typer.echo(f"uvs: note: {note}", err=True)
    return n


def config_with_warnings(path: Path, allow_unsafe_gains: bool = False):  # -> Config
    from uvs_cli.config import load_config

    config = load_config(path, allow_unsafe_gains=allow_unsafe_gains)
    for c in config.gains.conditions:
        if not c.ok:
            typer.echo(
                f"uvs: warning: {config.path.name}: gains.rotation.{c.name} = {c.value:.6g} violates "
                f"(31) (needs > {c.lower_bound:.6g}); running anyway (--allow-unsafe-gains)",
                err=True,
            )
    return config

def same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False
