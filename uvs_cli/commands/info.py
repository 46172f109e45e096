"""`uvs info`: what a log holds."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from uvs_cli.commands.format import fmt
from uvs_cli.commands.shell import app, console, errors, one_line
from uvs_cli.errors import LogError


def _size(n: int | None) -> str:
    if n is None:
        return "-"
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n} B" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"


def _rate(topic: dict) -> str:
    """The Hz cell: a regular stream's rate (with its gaps, where frames are missing), or, for a
    topic written at irregular times (events), its mean rate said as such."""
    hz = topic.get("frequency_hz")
    if hz is None:
        return "-"
    if topic.get("regular") is False:
        return f"irregular ({hz:.2g} mean)"
    gaps = int(topic.get("gaps") or 0)
    return fmt(hz) + (f" ({gaps} gap{'s' if gaps > 1 else ''})" if gaps else "")


@app.command(short_help="Topics, types, counts, image sizes, duration of a log.")
@errors
def info(
    log: Path = typer.Argument(..., metavar="LOG", help="A .mcap file, a ROS 1 .bag, or a ROS 2 bag directory."),
    as_json: bool = typer.Option(False, "--json", help="Print the information as JSON."),
) -> None:
    """Topics, message types, counts, image sizes and encodings, duration of LOG."""
    from uvs_cli.logs.info import log_info

    data = log_info(log)
    if not data.get("topics") and not data.get("warnings"):
        # read without a fault, and empty (an image glob that matched nothing): nothing to show
        raise LogError(f"{data.get('path', log)}: the log holds no messages at all")
    if not data.get("topics") and data.get("warnings"):
        # nothing could be read, and reading says why: that is the answer, as a bad input
        where = str(data.get("path", log))
        why = [w[len(where) + 2:] if w.startswith(where + ": ") else w for w in map(str, data["warnings"])]
        raise LogError(f"{where}: no message could be read: {'; '.join(why)}")
    if as_json:
        typer.echo(json.dumps(data, indent=2, default=str))
        return
    con = console()
    dur = data.get("duration_s")
    con.print(f"[bold]{data.get('path', log)}[/bold]  {data.get('format')}, {_size(data.get('size_bytes'))}, "
              f"profile {data.get('profile') or '-'}, message encodings "
              f"{', '.join(data.get('message_encodings') or []) or '-'}")
    con.print(f"{data.get('start') or '-'} to {data.get('end') or '-'} (UTC), duration {fmt(dur)} s")
    from rich.table import Table

    table = Table()
    cols = ("topic", "type", "message_encoding", "count", "frequency_hz", "width", "height", "encoding")
    titles = {"message_encoding": "msg enc", "frequency_hz": "Hz"}  # narrow: topic names stay whole
    for c in cols:
        # names wrap rather than lose their end to an ellipsis in a narrow terminal
        table.add_column(titles.get(c, c), justify="right" if c in ("count", "frequency_hz", "width", "height") else "left",
                         overflow="fold" if c == "type" else "ellipsis", no_wrap=c == "topic")
    for t in data.get("topics", []):
        table.add_row(*(_rate(t) if c == "frequency_hz" else fmt(t.get(c)) for c in cols))
    con.print(table)
    for w in data.get("warnings", []) or []:
        typer.echo(f"uvs: warning: {one_line(w)}", err=True)
