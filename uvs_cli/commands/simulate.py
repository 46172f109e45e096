"""`uvs simulate`: a closed-loop synthetic log with ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from uvs_cli.commands.format import LogFormat, config_with_warnings, dict_table, print_json
from uvs_cli.commands.shell import app, console, errors


@app.command(short_help="Write a closed-loop synthetic log with ground truth.")
@errors
def simulate(
    config: Path = typer.Option(..., "-c", "--config", metavar="CONFIG", help="Configuration YAML with a `simulation:` section."),
    out: str = typer.Option(..., "-o", "--out", metavar="LOG", help="The synthetic log to write: LOG.mcap, LOG.bag (ROS 1) or a folder LOG/ (ROS 2 bag, MCAP storage)."),
    fmt: Optional[LogFormat] = typer.Option(None, "--out-format", "--format", help="Log format of LOG [default: the one LOG's name implies]."),
    force: bool = typer.Option(False, "--force", help="Replace LOG if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON instead of the table."),
    seed: Optional[int] = typer.Option(None, "--seed", metavar="N", min=0, help="Random seed of the image noise [default: simulation.seed, else 0]."),
    compressed: bool = typer.Option(False, "--compressed", help="Write sensor_msgs/CompressedImage instead of raw images."),
    allow_unsafe_gains: bool = typer.Option(False, "--allow-unsafe-gains", help="Run even when explicit damping gains violate (31)."),
) -> None:
    """A closed-loop synthetic log: rendered images, the commands, and ground truth on /sim/camera_pose."""
    cfg = config_with_warnings(config, allow_unsafe_gains)
    sim = cfg.require_simulation()
    from uvs_cli.sim.simulator import simulate as run_simulate

    if seed is None:
        seed = sim.seed if sim.seed is not None else 0
    from uvs_cli.logs.outputs import output_format

    fmt_name = output_format(out, fmt.value if fmt else None)
    summary = run_simulate(cfg, Path(out), fmt=fmt_name, seed=seed, compressed=compressed, force=force)
    data = summary.to_dict() if hasattr(summary, "to_dict") else dict(summary)
    if as_json:
        print_json(data)
        return
    console().print(dict_table("uvs simulate", data))
    if cfg.topic and data.get("topic") and data["topic"] != cfg.topic:
        kind, other = (("compressed", "raw images (`uvs simulate` without --compressed)") if compressed
                       else ("raw", "compressed images (`uvs simulate --compressed`)"))
        typer.echo(
            f"uvs: note: {config.name}'s topic {cfg.topic} is for {other}; these are {kind} images, "
            f"so they are on {data['topic']}. To replay {out}, use a config with "
            f"`topic: {data['topic']}`, such as the one `uvs init {out}` writes",
            err=True,
        )
