"""`uvs rig print`: the boards of a ChArUco target at true scale."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from uvs_cli.commands.shell import app, console, errors
from uvs_cli.files import refuse_existing


rig_app = typer.Typer(help="The ChArUco rig of a target file.", no_args_is_help=True, rich_markup_mode=None)
app.add_typer(rig_app, name="rig", short_help="The ChArUco rig of a target: print it at true scale.")


@rig_app.command("print", short_help="Printable boards at true scale (PDF or PNG).")
@errors
def rig_print(
    target: Path = typer.Argument(..., metavar="TARGET", help="A ChArUco target YAML."),
    out: Path = typer.Option(..., "-o", "--out", metavar="RIG.pdf|RIG.png", help="A PDF (one page per board; needs the plot extra) or PNG (one file per board)."),
    dpi: float = typer.Option(300.0, "--dpi", metavar="DPI", help="Resolution of the drawing."),
    force: bool = typer.Option(False, "--force", help="Replace the files if they exist."),
    as_json: bool = typer.Option(False, "--json", help="Print the files written and their sizes as JSON."),
) -> None:
    """Every board of TARGET at true scale, with the sizes to measure after printing."""
    from uvs_cli.vision.rig_print import output_paths, print_rig
    from uvs_cli.vision.target import load_target

    rig = load_target(target)
    refuse_existing(*output_paths(rig, out), force=force)
    boards = print_rig(rig, out, dpi)
    if as_json:
        typer.echo(json.dumps([{"board": b.name, "path": str(b.path), "page_mm": [round(b.width_mm, 2), round(b.height_mm, 2)],
                                "measure": list(b.lines)} for b in boards], indent=2))
        return
    con = console()
    for b in boards:
        con.print(f"wrote {b.path}: board {b.name}, page {b.width_mm:.1f} x {b.height_mm:.1f} mm "
                  "(print at 100 %, not fit to page)", highlight=False)
        for line in b.lines[1:]:
            con.print(f"  {line}", highlight=False)
