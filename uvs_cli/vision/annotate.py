"""`uvs annotate LOG -o target.yaml`: a starting ``kind: points`` target from one frame.

Points are either proposed (Shi–Tomasi corners spread over a region of interest: the minimum
distance between two proposals grows with the region's area over their number, so they do not
cluster on the one most textured patch) or named by the user in a CSV of clicks (``name,u,v``,
from any image viewer). Every point is then refined to the sub-pixel corner nearby
(cv2.cornerSubPix). A refinement that fails (it runs off further than the window allows, or there
is no corner where it lands) keeps the point where it was proposed or clicked, unrefined, and
says so on the point's line of the YAML, never silently.

The PNG beside the YAML shows the frame (scaled up when small) with a numbered marker on every
point, each number placed where it overlaps no other number or marker (with a leader line when it
had to move away), and a side legend ``number  name  (u, v)``; a failed refinement is drawn in
red. ``coplanar_points`` and ``vanishing_families`` are left as commented templates: loading the
file says what is missing until the user fills them in. The log side (finding and decoding the
frame) is the caller's: this module takes one grey image.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from uvs_cli.errors import UvsError
from uvs_cli.files import replacing, write_text
from uvs_cli.vision.points_corners import same_corner, snap_to_corners
from uvs_cli.vision.template_examples import example_lines

MAX_CORNERS = 40
QUALITY_LEVEL = 0.02      # of the strongest corner's score
MIN_DISTANCE_PX = 8.0     # the least spacing of proposals, however many are asked for
SPREAD = 0.7              # spacing starts at SPREAD * sqrt(ROI area / number asked for)
SUBPIX_WIN = 5            # half-size of cornerSubPix's window (an 11x11 patch)
SUBPIX_MAX_SHIFT = 2.0    # a proposal refined further than this found another corner
CLICK_MAX_SHIFT = 5.0     # a click may be this far off its corner
CORNER_QUALITY = 0.02     # a refined point whose corner score is below this x the frame's best: no corner
CANDIDATES = 10          # candidates per proposal kept: those that refine to a sub-pixel corner win
_SUBPIX_CRIT = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.001)


@dataclass(frozen=True)
class Roi:
    x: int
    y: int
    w: int
    h: int


@dataclass(frozen=True)
class AnnotateResult:
    yaml: Path
    png: Path
    n_points: int
    n_failed: int        # points whose sub-pixel refinement failed (kept as proposed or clicked)
    size: tuple[int, int]
    hint: str = ""       # one line on what to try when most of the user's points failed


def parse_roi(text: str | None, size: tuple[int, int]) -> Roi:
    """``x,y,w,h`` in pixels, clipped to the (w, h) image (a box drawn past the image's edge
    means the part of it that is there, as OpenCV's ROIs do); the whole image when None. A box
    of no area, or one wholly outside the image, is refused."""
    W, H = size
    if text is None:
        return Roi(0, 0, W, H)
    parts = [p.strip() for p in str(text).split(",")]
    try:
        x, y, w, h = (int(round(float(p))) for p in parts)
    except ValueError:
        raise UvsError(f"--roi: must be x,y,w,h in pixels, got {text!r}") from None
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, W), min(y + h, H)
    if w <= 0 or h <= 0 or x1 <= x0 or y1 <= y0:
        raise UvsError(f"--roi: {x},{y},{w},{h} is not a region inside the {W}x{H} image"
                       + ("" if w <= 0 or h <= 0 else " (it lies wholly outside it)"))
    return Roi(x0, y0, x1 - x0, y1 - y0)


def _number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_points_csv(path: Path) -> tuple[list[str], np.ndarray]:
    """Named clicks: rows ``name,u,v`` (or ``u,v``, named p00, p01, ...), an optional header
    row, ``#`` comments. UvsError naming the file and the row on anything else."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise UvsError(f"{path}: cannot read ({exc.strerror})") from None
    names: list[str] = []
    xy: list[tuple[float, float]] = []
    first = True
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        row = [c.strip() for c in row]
        if not row or not any(row) or row[0].startswith("#"):
            continue
        header, first = first, False
        if len(row) not in (2, 3):
            raise UvsError(f"{path}: row {lineno}: expected name,u,v or u,v, got {','.join(row)!r}")
        try:
            u, v = float(row[-2]), float(row[-1])
        except ValueError:
            if header and not any(_number(c) for c in row):
                continue  # a header row (name,u,v / x,y): no number in it ("a,10" is a short row)
            raise UvsError(f"{path}: row {lineno}: u and v must be numbers, got {row[-2]!r}, {row[-1]!r}") from None
        if not (math.isfinite(u) and math.isfinite(v)):
            raise UvsError(f"{path}: row {lineno}: u and v must be finite")
        name = row[0] if len(row) == 3 else ""
        names.append(name)
        xy.append((u, v))
    if not xy:
        raise UvsError(f"{path}: no points (rows name,u,v)")
    default = point_names(len(xy))
    names = [n or d for n, d in zip(names, default)]
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise UvsError(f"{path}: point {n!r} is named twice")
        seen.add(n)
    return names, np.asarray(xy, float)


def outside_markers(mask: np.ndarray, markers: Sequence[np.ndarray]) -> np.ndarray:
    """``mask`` without the inside of each fiducial marker (its (4,2) image corners, grown by a
    fifth about its centre for the black border): a marker's white cells are blobs of one
    size, a grid of them, and are never a target's dots (ViSP's rbt tag board)."""
    out = mask.copy()
    for quad in markers:
        q = np.asarray(quad, float).reshape(4, 2)
        c = q.mean(axis=0)
        cv2.fillConvexPoly(out, np.round(c + 1.2 * (q - c)).astype(np.int32), 0)
    return out


def candidate_corners(gray: np.ndarray, max_corners: int, roi: Roi,
                      markers: Sequence[np.ndarray] = ()) -> np.ndarray:
    """(k,2) whole-pixel Shi–Tomasi corners inside ``roi`` (and outside ``markers``: a tag's
    cells are corners of a pattern, not points of the object), strongest first, up to
    CANDIDATES x ``max_corners``, MIN_DISTANCE_PX apart."""
    mask = np.zeros(gray.shape[:2], np.uint8)
    mask[roi.y: roi.y + roi.h, roi.x: roi.x + roi.w] = 255
    mask = outside_markers(mask, markers)
    c = cv2.goodFeaturesToTrack(gray, maxCorners=max(int(max_corners), 1) * CANDIDATES,
                                qualityLevel=QUALITY_LEVEL, minDistance=MIN_DISTANCE_PX, mask=mask,
                                blockSize=7)
    return np.zeros((0, 2)) if c is None else c.reshape(-1, 2).astype(np.float64)


def spread_pick(xy: np.ndarray, preferred: np.ndarray, n: int, roi: Roi) -> np.ndarray:
    """Indices of ``n`` of the points (given strongest first), as far apart as still gives
    ``n``: the spacing starts at SPREAD * sqrt(area / n) and shrinks by a fifth (to
    MIN_DISTANCE_PX at least) while fewer than ``n`` are that far apart. The others join only
    when the ``preferred`` ones are too few even at the least spacing."""
    start = max(MIN_DISTANCE_PX, SPREAD * math.sqrt(roi.w * roi.h / max(n, 1)))

    def pick(order: np.ndarray, picked: list[int], spacing: float) -> list[int]:
        picked = list(picked)
        for i in order:
            if len(picked) == n:
                break
            if all(np.hypot(*(xy[i] - xy[j])) >= spacing for j in picked):
                picked.append(int(i))
        return picked

    spacing = start
    while True:
        picked = pick(np.flatnonzero(preferred), [], spacing)
        if len(picked) == n or spacing <= MIN_DISTANCE_PX:
            break
        spacing = max(MIN_DISTANCE_PX, spacing * 0.8)
    if len(picked) < n:
        picked = pick(np.flatnonzero(~preferred), picked, MIN_DISTANCE_PX)
    return np.asarray(picked, int)


def refine(gray: np.ndarray, xy: np.ndarray, max_shift: float) -> tuple[np.ndarray, np.ndarray]:
    """(refined (k,2), ok (k,) bool). A point whose refinement moves further than ``max_shift``,
    leaves the image, or lands where the corner score is below CORNER_QUALITY of the frame's
    strongest keeps its given position with ok False."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if len(xy) == 0:
        return xy, np.zeros(0, bool)
    h, w = gray.shape[:2]
    inside = ((xy[:, 0] >= SUBPIX_WIN) & (xy[:, 0] < w - SUBPIX_WIN)
              & (xy[:, 1] >= SUBPIX_WIN) & (xy[:, 1] < h - SUBPIX_WIN))
    ref = xy.copy()
    if inside.any():
        win = (SUBPIX_WIN, SUBPIX_WIN)
        r = cv2.cornerSubPix(gray, xy[inside].astype(np.float32).reshape(-1, 1, 2).copy(), win,
                             (-1, -1), _SUBPIX_CRIT)
        ref[inside] = r.reshape(-1, 2)
    score = cv2.cornerMinEigenVal(gray, 7)
    best = float(score.max()) if score.size else 0.0
    moved = np.linalg.norm(ref - xy, axis=1)
    # cornerSubPix hands back the start point unchanged when it ran off further than its
    # window: a refined point never lands exactly on its start
    ok = inside & np.isfinite(ref).all(axis=1) & (moved <= max_shift) & (moved > 0)
    for i in np.flatnonzero(ok):
        u, v = int(round(ref[i, 0])), int(round(ref[i, 1]))
        ok[i] = 0 <= u < w and 0 <= v < h and best > 0 and score[v, u] >= CORNER_QUALITY * best
    return np.where(ok[:, None], ref, xy), ok


def tracker_accepts(gray: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(k,) bool: the points tracker would take each point as given (vision.points
    snap_to_corners finds one clear corner there), so a written target does not stop a replay."""
    if len(xy) == 0:
        return np.zeros(0, bool)
    _, why = snap_to_corners(gray, xy)
    return np.array([not w for w in why], bool)


def point_names(n: int) -> list[str]:
    width = max(2, len(str(max(n - 1, 0))))
    return [f"p{i:0{width}d}" for i in range(n)]


def frame_key(frame_label: str, frame_seconds: float) -> str:
    """The target file's ``frame``: first or last when the frame is the log's first or last
    (as the user asked for it), else its seconds from the log's start."""
    return frame_label if frame_label in ("first", "last") else f"{frame_seconds:.9f}"


def target_yaml(names: list[str], xy: np.ndarray, ok: np.ndarray, frame_seconds: float,
                frame_label: str, source: str, png: str, how: str,
                why: dict[int, str] | None = None, by: str = "uvs annotate") -> str:
    """The starting target file: points filled in, the rest as commented templates. ``why``:
    the note of a point that is not ok for another reason than its refinement; ``by``: the
    command that wrote it, named in its first line."""
    why = why or {}
    failed = int(np.count_nonzero(~ok))
    lines = [
        f"# {by}: {len(names)} {how} of {source}, the {frame_label} frame "
        f"({frame_seconds:.3f} s from the log start),",
        f"# numbered on {png} (legend at its side). Keep the points you want, then fill in",
        "# coplanar_points (O_1..O_4 first, on one plane; more points of that plane may follow)",
        "# and four or more vanishing_families (each: pairs of points on lines parallel in 3-D,",
        "# three pairs or more where you can; no three of the families' directions on one plane).",
    ]
    if failed:
        lines.append(f"# {failed} point(s) have no sub-pixel corner of their own, marked on their lines (no corner")
        lines.append("# refined there: the point stays where it was proposed or clicked): move or drop them.")
    lines += ["kind: points", f"frame: {frame_key(frame_label, frame_seconds)}", "points:"]
    for i, (n, (u, v), good) in enumerate(zip(names, xy, ok)):
        note = f"  # {i}" if good else f"  # {i}: {why.get(i, 'refinement failed, kept as proposed or clicked')}"
        lines.append(f"  {n}: [{u:.2f}, {v:.2f}]{note}")
    lines += example_lines(names, xy, ok) + [""]
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ the PNG

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_SCALE = 0.45
_THICK = 1
LEGEND_ROW = 16
MIN_WIDTH = 800           # frames narrower than this are scaled up in the PNG
MARKER_R = 3


def _text_size(text: str) -> tuple[int, int]:
    (w, h), base = cv2.getTextSize(text, _FONT, _SCALE, _THICK)
    return w + 2, h + base + 2


def _overlaps(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def place_labels(xy: np.ndarray, texts: list[str], canvas: tuple[int, int]
                 ) -> list[tuple[int, int, int, int]] | None:
    """Rectangles (x0, y0, x1, y1), one per label, inside ``canvas`` (w, h), overlapping no other
    label and no marker; searched on rings of growing radius around each point. None when some
    label finds no room (the caller scales the canvas up)."""
    W, H = canvas
    markers = [(int(u) - MARKER_R - 1, int(v) - MARKER_R - 1, int(u) + MARKER_R + 2, int(v) + MARKER_R + 2)
               for u, v in xy]
    placed: list[tuple[int, int, int, int]] = []
    # a grid of buckets keeps the overlap test local at any density
    cell = 32
    buckets: dict[tuple[int, int], list[tuple[int, int, int, int]]] = {}

    def add(r):
        for gx in range(r[0] // cell, r[2] // cell + 1):
            for gy in range(r[1] // cell, r[3] // cell + 1):
                buckets.setdefault((gx, gy), []).append(r)

    def free(r) -> bool:
        for gx in range(r[0] // cell, r[2] // cell + 1):
            for gy in range(r[1] // cell, r[3] // cell + 1):
                if any(_overlaps(r, o) for o in buckets.get((gx, gy), ())):
                    return False
        return True

    for m in markers:
        add(m)
    radii = [6, 10, 16, 24, 34, 46, 60, 80, 105, 135, 170]
    for (u, v), text in zip(xy, texts):
        tw, th = _text_size(text)
        found = None
        for r in radii:
            n_angles = max(8, int(2 * math.pi * r / 8))
            for k in range(n_angles):
                a = -math.pi / 4 + 2 * math.pi * k / n_angles
                cx, cy = u + r * math.cos(a), v + r * math.sin(a)
                x0 = int(round(cx - tw / 2))
                y0 = int(round(cy - th / 2))
                rect = (x0, y0, x0 + tw, y0 + th)
                if rect[0] < 0 or rect[1] < 0 or rect[2] > W or rect[3] > H:
                    continue
                if free(rect):
                    found = rect
                    break
            if found:
                break
        if found is None:
            return None
        placed.append(found)
        add(found)
    return placed


def check_inside(points_csv: Path | str, names: list[str], clicks: np.ndarray, size: tuple[int, int]) -> None:
    """UvsError naming the first clicked point outside the (width, height) image."""
    outside = [n for n, (u, v) in zip(names, np.asarray(clicks, float).reshape(-1, 2))
               if not (0 <= u < size[0] and 0 <= v < size[1])]
    if outside:
        raise UvsError(f"{points_csv}: point {outside[0]} is outside the {size[0]}x{size[1]} image")


def draw_points(gray: np.ndarray, names: list[str], xy: np.ndarray, ok: np.ndarray | None = None,
                roi: Roi | None = None) -> np.ndarray:
    """BGR image: the frame (scaled up when small, more when the labels need room) with numbered
    markers, and a side legend "number  name  (u, v)"; failed refinements in red."""
    ok = np.ones(len(names), bool) if ok is None else np.asarray(ok, bool)
    h, w = gray.shape[:2]
    texts = [str(i) for i in range(len(names))]
    scale = max(1, math.ceil(MIN_WIDTH / w))
    for _ in range(6):
        canvas = (w * scale, h * scale)
        pts = (np.asarray(xy, float).reshape(-1, 2) + 0.5) * scale - 0.5
        rects = place_labels(pts, texts, canvas)
        if rects is not None:
            break
        scale *= 2
    else:  # pragma: no cover - six doublings give every label room at any point count
        raise UvsError("too many points to draw legibly")
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR) if gray.ndim == 2 else gray.copy()
    img = cv2.resize(img, canvas, interpolation=cv2.INTER_NEAREST if scale > 1 else cv2.INTER_LINEAR)
    if roi is not None:
        cv2.rectangle(img, (roi.x * scale, roi.y * scale),
                      ((roi.x + roi.w) * scale - 1, (roi.y + roi.h) * scale - 1), (255, 160, 0), 1)
    for (u, v), rect, text, good in zip(pts, rects, texts, ok):
        colour = (0, 220, 255) if good else (0, 0, 255)
        c = (int(round(u)), int(round(v)))
        x0, y0, x1, y1 = rect
        lc = (min(max(c[0], x0), x1), min(max(c[1], y0), y1))
        if abs(lc[0] - c[0]) + abs(lc[1] - c[1]) > MARKER_R + 3:
            cv2.line(img, c, lc, colour, 1, cv2.LINE_AA)
        cv2.rectangle(img, (x0, y0), (x1 - 1, y1 - 1), (0, 0, 0), -1)
        cv2.putText(img, text, (x0 + 1, y1 - 4), _FONT, _SCALE, colour, _THICK, cv2.LINE_AA)
        cv2.circle(img, c, MARKER_R, colour, 1, cv2.LINE_AA)
    return np.hstack([img, _legend(names, xy, ok, canvas[1])])


# the legend's key of the red marks (the YAML says the same on each such point's line)
LEGEND_UNREFINED = "! = not refined to a sub-pixel corner"


def _legend(names: list[str], xy: np.ndarray, ok: np.ndarray, height: int) -> np.ndarray:
    rows = [f"{i:>3} {n} ({u:.1f}, {v:.1f}){'' if g else ' !'}"
            for i, (n, (u, v), g) in enumerate(zip(names, xy, ok))]
    ok = list(ok)
    if not all(ok):     # the key of the marks, in their colour, below the rows
        rows += ["", LEGEND_UNREFINED]
        ok += [True, False]
    per_col = max(1, (height - 8) // LEGEND_ROW)
    cols = [rows[i: i + per_col] for i in range(0, len(rows), per_col)] or [[]]
    col_w = max([_text_size(r)[0] for r in rows] + [60]) + 12
    panel = np.full((height, col_w * len(cols), 3), 255, np.uint8)
    k = 0
    for c, col in enumerate(cols):
        for r, row in enumerate(col):
            colour = (0, 0, 0) if ok[k] else (0, 0, 200)
            cv2.putText(panel, row, (c * col_w + 6, 8 + (r + 1) * LEGEND_ROW - 4), _FONT, _SCALE,
                        colour, _THICK, cv2.LINE_AA)
            k += 1
    return panel


# ------------------------------------------------------------------------------------ entry


def annotate(gray: np.ndarray, out: Path, *, frame_seconds: float, frame_label: str,
             max_corners: int = MAX_CORNERS, roi: str | None = None,
             points_csv: Path | None = None, source: str = "the log", by: str = "uvs annotate",
             markers: Sequence[np.ndarray] = ()) -> AnnotateResult:
    """Write ``out`` (target YAML) and ``out`` with suffix .png for one grey frame.

    ``frame_label``: first / last / "at <s> s", for the YAML's comment; the YAML's ``frame`` is
    first / last for those, else ``frame_seconds`` (so a replay tracks the points from this very
    frame). ``markers``: fiducial markers in the frame, whose cells are left out."""
    out = Path(out)
    png = out.with_suffix(".png")
    src = Path(source)
    for path in (out, png):
        if src.exists() and (path.resolve() == src.resolve() or src.resolve() in path.resolve().parents):
            raise UvsError(f"{path}: may not overwrite or go inside the input log {source}")
    size = (int(gray.shape[1]), int(gray.shape[0]))
    region = parse_roi(roi, size)
    if points_csv is not None:
        names, clicks = read_points_csv(points_csv)
        check_inside(points_csv, names, clicks, size)
        xy, ok = refine(gray, clicks, CLICK_MAX_SHIFT)
        ok &= tracker_accepts(gray, xy)
        how = f"points named in {Path(points_csv).name}"
    else:
        xy = candidate_corners(gray, max_corners, region, markers)
        if len(xy) == 0:
            raise UvsError(f"{source}: no corner found in the {frame_label} frame"
                           + (f" inside --roi {roi}" if roi else ""))
        xy, ok = refine(gray, xy, SUBPIX_MAX_SHIFT)
        ok &= tracker_accepts(gray, xy)
        # spread over the region, those that refine first (a texture blob is strong but has no
        # sub-pixel corner), the others only where too few do, marked
        keep = spread_pick(xy, ok, int(max_corners), region)
        xy, ok = xy[keep], ok[keep]
        names = point_names(len(xy))
        how = "corners proposed" + (f" inside --roi {roi}" if roi else "")
    # two names for one corner: the later one is marked (a replay would refuse the pair)
    why: dict[int, str] = {}
    for a, b in same_corner(xy):
        if b not in why:
            why[b] = f"the same corner as {names[a]}, move it or drop it"
            ok[b] = False
    text = target_yaml(names, xy, ok, frame_seconds, frame_label, source, png.name, how, why, by)
    image = draw_points(gray, names, xy, ok, region if roi else None)
    write_text(out, text)
    with replacing(png) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise OSError("cv2.imwrite failed")
    return AnnotateResult(out, png, len(xy), int(np.count_nonzero(~ok)), size)
