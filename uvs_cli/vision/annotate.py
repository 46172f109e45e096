"""`uvs annotate LOG --frame first -o target.yaml`: a starting ``kind: points`` target (issue #8).

The strongest corners of one frame (cv2.goodFeaturesToTrack, then cv2.cornerSubPix) are written
as named points ``p00, p01, ...`` (strongest first) into a target YAML, and drawn with their names
on a PNG next to it. The user keeps the points wanted and fills in ``coplanar_points`` and
``vanishing_families`` (left as commented templates: the file says what is missing until then)
— no GUI needed. The log side (finding and decoding the frame) is the caller's: this module takes
(seconds from log start, grey image) pairs, e.g. vision.points.timed_grays.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import cv2
import numpy as np

from uvs_cli.errors import UvsError
from uvs_cli.files import replacing, write_text
from uvs_cli.vision.points import at_or_after, snap_to_corners

MAX_CORNERS = 40
QUALITY_LEVEL = 0.05      # of the strongest corner's score
MIN_DISTANCE_PX = 10.0


@dataclass(frozen=True)
class AnnotateResult:
    yaml: Path
    png: Path
    n_points: int
    t: float            # seconds from the log start of the annotated frame
    size: tuple[int, int]


def parse_frame(value: str | float) -> str | float:
    """``first`` or seconds >= 0 from the log start (the target file's ``frame`` key)."""
    if isinstance(value, str) and value.strip() == "first":
        return "first"
    try:
        t = float(value)
    except (TypeError, ValueError):
        raise UvsError(f"--frame: must be first or seconds from the log start, got {value!r}") from None
    if not np.isfinite(t) or t < 0:
        raise UvsError(f"--frame: must be first or seconds >= 0 from the log start, got {value!r}")
    return t


def strongest_corners(gray: np.ndarray, max_corners: int = MAX_CORNERS) -> np.ndarray:
    """(k,2) sub-pixel corners, strongest first (Shi–Tomasi score). Only corners the tracker
    would accept as given points are kept (vision.points.snap_to_corners), each once: up to
    ``max_corners`` of twice as many candidates."""
    c = cv2.goodFeaturesToTrack(gray, maxCorners=2 * int(max_corners), qualityLevel=QUALITY_LEVEL,
                                minDistance=MIN_DISTANCE_PX, blockSize=7)
    if c is None:
        return np.zeros((0, 2))
    xy, why = snap_to_corners(gray, c.reshape(-1, 2).astype(np.float64))
    keep: list[np.ndarray] = []
    for q, w in zip(xy, why):
        if not w and all(np.linalg.norm(q - k) >= MIN_DISTANCE_PX / 2 for k in keep):
            keep.append(q)
    return np.array(keep[:int(max_corners)]).reshape(-1, 2)


def point_names(n: int) -> list[str]:
    width = max(2, len(str(max(n - 1, 0))))
    return [f"p{i:0{width}d}" for i in range(n)]


def target_yaml(names: list[str], xy: np.ndarray, frame: str | float, source: str, png: str) -> str:
    """The starting target file: points filled in, the rest as commented templates."""
    lines = [
        f"# uvs annotate: the {len(names)} strongest corners of {source} at frame {frame}",
        f"# (drawn with their names on {png}). Keep the points you want, then fill in",
        "# coplanar_points (O_1..O_4 first, on one plane; more points of that plane may follow)",
        "# and four or more vanishing_families (each: two or more point pairs on lines parallel",
        "# in 3-D; no three of the families' directions on one plane).",
        "kind: points",
        f"frame: {frame}",
        "points:",
    ]
    lines += [f"  {n}: [{u:.2f}, {v:.2f}]" for n, (u, v) in zip(names, xy)]
    ex = names + ["pA", "pB", "pC", "pD"]
    lines += [
        f"# coplanar_points: [{ex[0]}, {ex[1]}, {ex[2]}, {ex[3]}]",
        "# vanishing_families:",
        f"#   - [[{ex[0]}, {ex[1]}], [{ex[3]}, {ex[2]}]]",
        f"#   - [[{ex[0]}, {ex[3]}], [{ex[1]}, {ex[2]}]]",
        "#   - ...",
        "",
    ]
    return "\n".join(lines)


def draw_points(gray: np.ndarray, names: list[str], xy: np.ndarray) -> np.ndarray:
    """BGR image with each point circled and its name written beside it."""
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    for n, (u, v) in zip(names, xy):
        c = (int(round(u)), int(round(v)))
        cv2.circle(img, c, 4, (0, 0, 255), 1, cv2.LINE_AA)
        for colour, thick in (((0, 0, 0), 3), ((0, 255, 255), 1)):
            cv2.putText(img, n, (c[0] + 5, c[1] - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, thick,
                        cv2.LINE_AA)
    return img


def annotate(frames: Iterable[tuple[float, np.ndarray]], frame: str | float, out: Path,
             max_corners: int = MAX_CORNERS, source: str = "the log") -> AnnotateResult:
    """Write ``out`` (target YAML) and ``out`` with suffix .png for the chosen frame.

    ``frames``: (seconds from log start, grey) in time order; ``frame``: "first" or seconds (the
    first frame at or after it). UvsError when there is no such frame or no corner."""
    out = Path(out)
    png = out.with_suffix(".png")
    frame = parse_frame(frame)
    src = Path(source)
    for path in (out, png):
        if src.exists() and (path.resolve() == src.resolve() or src.resolve() in path.resolve().parents):
            raise UvsError(f"{path}: may not overwrite or go inside the input log {source}")
    for t, gray in frames:
        if frame == "first" or at_or_after(t, frame):
            break
    else:
        raise UvsError(f"{source}: no frame at {frame} s to annotate (the log is shorter or has no images)")
    xy = strongest_corners(gray, max_corners)
    if len(xy) == 0:
        raise UvsError(f"{source}: no corner found in the frame at {t:.3f} s")
    names = point_names(len(xy))
    text = target_yaml(names, xy, frame, source, png.name)
    write_text(out, text)
    with replacing(png) as tmp:
        if not cv2.imwrite(str(tmp), draw_points(gray, names, xy)):
            raise OSError("cv2.imwrite failed")
    return AnnotateResult(out, png, len(xy), float(t), (int(gray.shape[1]), int(gray.shape[0])))
