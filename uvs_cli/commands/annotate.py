"""`uvs annotate`: a points, dots or faces target started from one frame."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer

from uvs_cli.commands.format import print_json, same_file
from uvs_cli.commands.shell import app, console, errors
from uvs_cli.errors import UvsError
from uvs_cli.files import refuse_existing


def _dots_one_plane(log: Path, topic: str, index: int, gray: Any, target: Path) -> str:
    """vision.one_plane's warning for a dots template of frame ``index`` (gray): its dots
    followed through frames spread over the log (vision.one_plane.from_frame); "" when it has
    nothing to say."""
    from uvs_cli.logs.choose import spread_grays
    from uvs_cli.logs.reader import open_log
    from uvs_cli.vision.detect import to_gray
    from uvs_cli.vision.one_plane import from_frame, note_one_plane

    with open_log(log) as reader:
        frames = [(k, to_gray(g)) for k, g in spread_grays(reader, topic, 60)]
    words, one_plane = note_one_plane(target, from_frame(frames, index, gray))
    return f"{words} (add them with --points)" if one_plane else words


@app.command(short_help="Start a points, dots or faces target from one frame (proposed or clicked).")
@errors
def annotate(
    log: Path = typer.Argument(..., metavar="LOG", help="A .mcap file, a ROS 1 .bag, or a ROS 2 bag directory."),
    frame: str = typer.Option("first", "--frame", metavar="first|last|SECONDS", help="The frame: first, last, or the first at or after SECONDS from the log start."),
    out: Path = typer.Option(..., "-o", "--out", metavar="TARGET.yaml", help="Target YAML to write; the numbered points are drawn on TARGET.png beside it."),
    topic: Optional[str] = typer.Option(None, "--topic", metavar="TOPIC", help="Image topic [default: the camera stream, guessed and explained]."),
    kind: str = typer.Option("points", "--kind", metavar="points|dots|faces", help="What to propose: corners (kind: points), dots, blobs found to a fraction of a pixel (kind: dots), or faces, four corners of each flat side of the object (kind: faces; you fill in their sizes)."),
    max_corners: int = typer.Option(40, "--max-corners", min=1, metavar="N", help="How many corners (or dots) to propose."),
    max_faces: int = typer.Option(3, "--max-faces", min=1, metavar="N", help="How many faces to propose (--kind faces)."),
    polarity: Optional[str] = typer.Option(None, "--polarity", metavar="dark|bright", help="Dots darker or brighter than the ground around them (--kind dots) [default: the one giving more dots of one size near the centre; with --points, the one finding more of the clicks]."),
    roi: Optional[str] = typer.Option(None, "--roi", metavar="X,Y,W,H", help="Propose only inside this region (pixels); the ones nearest its centre are kept."),
    points: Optional[Path] = typer.Option(None, "--points", metavar="POINTS.csv", help="Name your own points instead: rows name,u,v (pixels, e.g. read off any image viewer); each is refined to the corner (or dot) nearby."),
    force: bool = typer.Option(False, "--force", help="Replace TARGET.yaml and TARGET.png if they exist."),
    as_json: bool = typer.Option(False, "--json", help="Print the files written, the points and the frame as JSON."),
) -> None:
    """Write a starting target (kind: points, dots or faces, from one frame) and a PNG with
    the points numbered and a legend; fill in what the YAML's comments say is missing."""
    from uvs_cli.logs.choose import guess_image_topic, pick_frame
    from uvs_cli.logs.reader import open_log
    from uvs_cli.vision.detect import to_gray
    from uvs_cli.vision.annotate import annotate as run_annotate
    from uvs_cli.vision.annotate_kinds import SIZE_NOTE, annotate_dots, annotate_faces

    if kind not in ("points", "dots", "faces"):
        raise UvsError(f"--kind: must be points, dots or faces, got {kind!r}")
    if polarity not in (None, "dark", "bright"):
        raise UvsError(f"--polarity: must be dark or bright, got {polarity!r}")
    if kind == "faces" and points is not None:
        raise UvsError("--points: names corners or dots; a face's four corners are proposed (--kind faces)")
    # the input itself is refused below, with the message that says so
    refuse_existing(*(p for p in (out, Path(out).with_suffix(".png")) if not same_file(p, log)), force=force)
    with open_log(log) as reader:
        choice = guess_image_topic(reader, topic)
        picked = pick_frame(reader, choice.topic, frame, gray=True)
    label = frame if frame in ("first", "last") else f"{picked.seconds:.3f} s"
    if frame == "first" and picked.index > 0:
        # `frame: first` is the first frame that decodes, for a replay as here: say which it is
        which = "frame 0" if picked.index == 1 else f"frames 0–{picked.index - 1}"
        typer.echo(f"uvs: warning: {log}: {which} of {choice.topic} do not decode: the {kind} are given in "
                   f"frame {picked.index} ({picked.seconds:.3f} s), the first that decodes, which the "
                   f"target's `frame: first` names for a replay too", err=True)
    gray = to_gray(picked.image)
    plane = ""
    if kind == "dots":
        res = annotate_dots(gray, out, frame_seconds=picked.seconds, frame_label=label, max_dots=max_corners,
                            roi=roi, polarity=polarity, points_csv=points, source=str(log))
        plane = _dots_one_plane(log, choice.topic, picked.index, gray, res.yaml)
    elif kind == "faces":
        res = annotate_faces(gray, out, frame_seconds=picked.seconds, frame_label=label, max_faces=max_faces,
                             roi=roi, source=str(log))
    else:
        res = run_annotate(gray, out, frame_seconds=picked.seconds, frame_label=label,
                           max_corners=max_corners, roi=roi, points_csv=points, source=str(log))
    if res.hint:
        typer.echo(f"uvs: hint: {res.hint}", err=True)
    if plane:
        typer.echo(f"uvs: warning: {plane}", err=True)
    if as_json:
        print_json({"out": str(res.yaml), "png": str(res.png), "kind": kind, "points": res.n_points,
                     "not_refined": res.n_failed, "topic": choice.topic,
                     "topic_reason": None if topic is not None else choice.reason,
                     "frame_index": picked.index, "frame_seconds": picked.seconds})
        return
    con = console()
    if topic is None:
        con.print(f"topic {choice.topic}: {choice.reason}")
    failed = f", {res.n_failed} not refined (marked in the YAML)" if res.n_failed else ""
    what = {"points": "points", "dots": "dots", "faces": "faces"}[kind]
    con.print(f"wrote {res.yaml} ({res.n_points} {what}{failed}, frame {picked.index} at "
              f"{picked.seconds:.3f} s of {choice.topic}) and {res.png}")
    if kind == "faces":
        con.print(f"then {SIZE_NOTE} in {res.yaml}: it does not load until they are there")
