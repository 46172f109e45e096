"""`uvs init`: a starting config (and target) from a log, every guess explained."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from uvs_cli.commands.shell import app, console, errors, one_line


@app.command(short_help="A starting config (and target) from a log, every guess explained.")
@errors
def init(
    log: Path = typer.Argument(..., metavar="LOG", help="A .mcap file, a ROS 1 .bag, or a ROS 2 bag directory."),
    out: Path = typer.Option(Path("uvs.yaml"), "-o", "--out", metavar="CONFIG", help="The config to write; the target goes beside it as <CONFIG stem>.target.yaml."),
    topic: Optional[str] = typer.Option(None, "--topic", metavar="TOPIC", help="Image topic [default: the camera stream, guessed and explained]."),
    desired: str = typer.Option("last", "--desired", metavar="D", help="The desired image: first, last, seconds, an image file or a topic."),
    target: Optional[Path] = typer.Option(None, "--target", metavar="TARGET.yaml", help="Use this target instead of recognising one."),
    margin: float = typer.Option(0.2, "--margin", metavar="M", help="Bounds of A are camera_info's K ± this fraction."),
    roi: Optional[str] = typer.Option(None, "--roi", metavar="X,Y,W,H", help="Where the object is in the first frame (pixels), when no ChArUco rig is found [default: what stays nearest the image centre over the log]."),
    force: bool = typer.Option(False, "--force", help="Replace CONFIG and its target if they exist."),
    as_json: bool = typer.Option(False, "--json", help="Print the guesses and the files written as JSON."),
) -> None:
    """Guess the camera topic, the bounds of A (from camera_info when there is one), the desired
    image and the target (a ChArUco rig, else a points template to complete), print every guess
    with its reason, and write CONFIG for `uvs replay LOG -c CONFIG`."""
    from uvs_cli.init_config import init_config

    res = init_config(log, out, topic=topic, desired=desired, target=target, margin=margin, force=force,
                      roi=roi)
    if as_json:
        typer.echo(json.dumps({"config": str(res.config), "target": str(res.target), "topic": res.topic,
                               "guesses": [{"guess": w, "reason": r} for w, r in res.guesses],
                               "missing": res.missing, "warnings": res.warnings}, indent=2))
        return
    con = console()
    for what, why in res.guesses:
        con.print(f"[bold]{what}[/bold]\n  {why}", highlight=False)
    # what reading the log met (damage, a cut) before what was written from it, so that the
    # last lines are the files and the next command
    for w in res.warnings:
        typer.echo(f"uvs: warning: {one_line(w)}", err=True)
    con.print(f"wrote {res.config}" + ("" if target is not None else f" and {res.target}"))
    if res.missing:
        con.print(f"[bold]still missing[/bold]: {res.missing}", highlight=False)
        con.print(f"then: uvs replay {log} -c {res.config}")
    else:
        con.print(f"next: uvs replay {log} -c {res.config}")
