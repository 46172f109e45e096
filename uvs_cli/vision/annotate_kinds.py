"""`uvs annotate --kind dots|faces`: a starting ``kind: dots`` or ``kind: faces`` target from one
frame, with the same numbered PNG as a points template (vision.annotate).

- dots (vision.propose_dots): the dots of the region, of the polarity given or found, at their
  grey-level centroids; the ``max_dots`` nearest the region's centre are kept (the object looked
  at, not the background), named in reading order. Or the user's clicks, each moved to the
  centroid of the dot under it (vision.dots.find_dot); a click on no dot keeps its position and
  says why. Without a polarity, the clicks are refined with both and the one finding more dots
  is kept. ``coplanar_points`` and ``vanishing_families`` are commented examples, as for points.
- faces (vision.propose_faces): up to ``max_faces`` quadrilaterals whose sides are straight
  edges, the ones holding or nearest the region's centre first. Their ``size`` cannot be read
  from one image: the template leaves it for the user (loading it says so until it is filled
  in); the families (the diagonals of the first two faces, which never run along their
  crease) and O_1..O_4 (the first face's corners) are written, for the user to check.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from uvs_cli.errors import UvsError
from uvs_cli.files import replacing, write_text
from uvs_cli.vision.annotate import (AnnotateResult, Roi, check_inside, draw_points, frame_key,
                                     outside_markers, parse_roi, point_names, read_points_csv)
from uvs_cli.vision.dots import first_look
from uvs_cli.vision.propose_dots import alike_nearest, cluster_around, find_all_dots, nearest
from uvs_cli.vision.propose_faces import propose_faces
from uvs_cli.vision.template_examples import example_lines

MAX_DOTS = 40
MAX_FACES = 3
CLICK_REACH_PX = 12     # a click this far from a dot's centre still finds it
SIZE_NOTE = "fill in each face's size (metres along corners 0->1 and 1->2)"


def region_mask(size: tuple[int, int], roi: Roi) -> np.ndarray:
    mask = np.zeros((size[1], size[0]), np.uint8)
    mask[roi.y: roi.y + roi.h, roi.x: roi.x + roi.w] = 255
    return mask


def roi_centre(roi: Roi) -> np.ndarray:
    return np.array([roi.x + (roi.w - 1) / 2, roi.y + (roi.h - 1) / 2])


def _write(out: Path, text: str, image: np.ndarray) -> Path:
    png = out.with_suffix(".png")
    write_text(out, text)
    with replacing(png) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise OSError("cv2.imwrite failed")
    return png


def _head(count: str, source: str, frame_label: str, frame_seconds: float, png: str,
          by: str = "uvs annotate") -> list[str]:
    return [f"# {by}: {count} of {source}, the {frame_label} frame "
            f"({frame_seconds:.3f} s from the log start),", f"# numbered on {png} (legend at its side)."]


# ------------------------------------------------------------------------------------- dots
MIN_TARGET_DOTS = 4     # the fewest named points a dots (or points) target loads with


def choose_dots(gray: np.ndarray, roi: Roi, centre: np.ndarray, polarity: str | None,
                max_dots: int, linked: bool = True, markers: Sequence[np.ndarray] = ()) -> tuple[np.ndarray, str]:
    """((k,2) dot centres, polarity): the dots of one size inside ``roi``, the ``max_dots``
    nearest ``centre``, in reading order. ``linked``: only those linked to the dot nearest
    ``centre`` (propose_dots.cluster_around), which keeps the background's blobs out when the
    whole frame is searched; a region the user drew says where the target is already, and the
    chain rule would drop dots of it whose nearest neighbour is a blob of the background beside
    them (ViSP's mire-2: two of the plate's four dots). ``markers``: fiducial markers seen in
    the frame, whose insides hold no dot (outside_markers)."""
    mask = outside_markers(region_mask((int(gray.shape[1]), int(gray.shape[0])), roi), markers)

    def select(pol: str) -> tuple[np.ndarray, int]:
        found = find_all_dots(gray, pol, mask)
        dots = alike_nearest(found, centre, MIN_TARGET_DOTS)
        return (dots.xy[cluster_around(dots.xy, centre)] if linked else dots.xy), found.n_consistent

    if polarity is None:
        # the polarity that gives more dots once they are chosen (one size, near the centre,
        # linked), not over the whole region: its background may hold more blobs of the other
        # polarity (ViSP's mire-2: dark blobs all over a poster, two of them chosen, against the
        # plate's four bright dots). Ties: the more dots of one size over the region, then dark
        (xd, nd), (xb, nb) = select("dark"), select("bright")
        xy, polarity = (xb, "bright") if (len(xb), nb) > (len(xd), nd) else (xd, "dark")
    else:
        xy = select(polarity)[0]
    keep = nearest(xy, np.linalg.norm(xy - centre, axis=1), max_dots)
    return xy[keep], polarity


def refine_dot_clicks(gray: np.ndarray, clicks: np.ndarray, polarity: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(centres, ok, why not) for clicked dots: each moved to the centroid of the dot nearest
    it within CLICK_REACH_PX."""
    xy, ok, why = clicks.copy(), np.zeros(len(clicks), bool), []
    size = (int(gray.shape[1]), int(gray.shape[0]))
    for i, p in enumerate(clicks):
        mask = np.zeros((size[1], size[0]), np.uint8)
        cv2.circle(mask, (int(round(p[0])), int(round(p[1]))), CLICK_REACH_PX, 255, -1)
        found = find_all_dots(gray, polarity, mask).xy
        if len(found):
            xy[i], ok[i] = found[int(np.argmin(np.linalg.norm(found - p, axis=1)))], True
        else:   # a dot larger than the proposer's: the click inside it finds it (vision.dots.first_look)
            big = first_look(gray, p, polarity).dot
            if big is not None and np.linalg.norm(big.xy - p) <= max(CLICK_REACH_PX, big.axes[0]):
                xy[i], ok[i] = big.xy, True
        why.append("" if ok[i] else f"none within {CLICK_REACH_PX} px")
    return xy, ok, why


def refine_clicks_either(gray: np.ndarray, clicks: np.ndarray,
                         polarity: str | None) -> tuple[np.ndarray, np.ndarray, list[str], str]:
    """refine_dot_clicks with ``polarity``, or when it is None with both polarities, keeping the
    one that refines more of the clicks (dark on a tie, the --polarity default of old):
    (centres, ok, why not, polarity)."""
    if polarity is not None:
        return (*refine_dot_clicks(gray, clicks, polarity), polarity)
    tries = [(*refine_dot_clicks(gray, clicks, pol), pol) for pol in ("dark", "bright")]
    return max(tries, key=lambda r: int(np.count_nonzero(r[1])))  # max keeps the first on a tie


def clicks_hint(ok: np.ndarray, polarity: str, given: bool) -> str:
    """A one-line hint when most clicks found no dot (empty otherwise)."""
    n_bad = int(np.count_nonzero(~ok))
    if 2 * n_bad <= len(ok):
        return ""
    if given:
        other = "bright" if polarity == "dark" else "dark"
        return (f"{n_bad} of {len(ok)} clicks found no {polarity} dot within {CLICK_REACH_PX} px: "
                f"if the dots are {other}, give --polarity {other}; else check the clicks' pixels")
    return (f"{n_bad} of {len(ok)} clicks found no dot within {CLICK_REACH_PX} px, dark or bright: "
            f"check the clicks' pixels (u right, v down, in this frame) or give --polarity")


def _check_outputs(out: Path, source: str) -> None:
    src = Path(source)
    for path in (out, out.with_suffix(".png")):
        if src.exists() and (path.resolve() == src.resolve() or src.resolve() in path.resolve().parents):
            raise UvsError(f"{path}: may not overwrite or go inside the input log {source}")


def dots_yaml(names: list[str], xy: np.ndarray, ok: np.ndarray, polarity: str, head: list[str],
              why: list[str] | None = None, frame: str = "first") -> str:
    lines = head + [
        "# Keep the dots you want, then fill in coplanar_points (O_1..O_4 first, on one plane)",
        "# and four or more vanishing_families (pairs of dots on lines parallel in 3-D; no three",
        "# of the families' directions on one plane). The dots are followed from this frame,",
        "# forwards and backwards.",
        "kind: dots", f"polarity: {polarity}", f"frame: {frame}", "points:"]
    for i, (n, (u, v), good) in enumerate(zip(names, xy, ok)):
        note = f"  # {i}" if good else f"  # {i}: no {polarity} dot here ({(why or [''] * len(names))[i]}), as clicked"
        lines.append(f"  {n}: [{u:.3f}, {v:.3f}]{note}")
    return "\n".join(lines + example_lines(names, xy, ok) + [""])


def annotate_dots(gray: np.ndarray, out: Path, *, frame_seconds: float, frame_label: str,
                  max_dots: int = MAX_DOTS, roi: str | None = None, polarity: str | None = None,
                  points_csv: Path | None = None, source: str = "the log",
                  centre: np.ndarray | None = None, by: str = "uvs annotate",
                  markers: Sequence[np.ndarray] = ()) -> AnnotateResult:
    """Write a ``kind: dots`` template ``out`` and its PNG for one grey frame (``frame_label``:
    first / last / "<s> s"; the YAML's ``frame`` says which); ``markers`` as choose_dots'."""
    out = Path(out)
    _check_outputs(out, source)
    size = (int(gray.shape[1]), int(gray.shape[0]))
    region = parse_roi(roi, size)
    why, hint = None, ""
    if points_csv is not None:
        names, clicks = read_points_csv(points_csv)
        check_inside(points_csv, names, clicks, size)
        xy, ok, why, pol = refine_clicks_either(gray, clicks, polarity)
        hint = clicks_hint(ok, pol, polarity is not None)
        count = f"{len(names)} dots named in {Path(points_csv).name}" + (
            "" if polarity else f" ({pol}: the polarity that found more of them)")
    else:
        xy, pol = choose_dots(gray, region, roi_centre(region) if centre is None else centre,
                              polarity, max_dots, linked=roi is None, markers=markers)
        if len(xy) == 0:
            raise UvsError(f"{source}: no {polarity + ' ' if polarity else ''}dot found in the "
                           f"{frame_label} frame" + (f" inside --roi {roi}" if roi else ""))
        if len(xy) < MIN_TARGET_DOTS:
            # a template that cannot load is no start: say so here, not at the replay
            raise UvsError(f"{source}: only {len(xy)} {pol} dot{'s' if len(xy) > 1 else ''} of one size "
                           f"found in the {frame_label} frame" + (f" inside --roi {roi}" if roi else "")
                           + f", and a dots target needs {MIN_TARGET_DOTS} or more: try a larger --roi, "
                           "another --frame or --polarity, or give the dots' pixels with --points")
        names, ok = point_names(len(xy)), np.ones(len(xy), bool)
        count = f"{len(xy)} {pol} dots proposed" + (f" inside --roi {roi}" if roi else "")
    png = out.with_suffix(".png").name
    text = dots_yaml(names, xy, ok, pol, _head(count, source, frame_label, frame_seconds, png, by), why,
                     frame_key(frame_label, frame_seconds))
    image = draw_points(gray, names, xy, ok, region if roi else None)
    return AnnotateResult(out, _write(out, text, image), len(xy), int(np.count_nonzero(~ok)), size, hint)


# ------------------------------------------------------------------------------------ faces


def faces_yaml(corners: list[np.ndarray], frame: str | float, head: list[str]) -> str:
    names = [f"face{i}" for i in range(len(corners))]
    lines = head + [
        f"# {SIZE_NOTE}: [W, H] below stands for",
        "# them and the file does not load until they are there. Corners 0, 1, 2, 3 go round each",
        "# face as numbered on the PNG (face0.0 is face0's corner 0); check that each face is one",
        "# flat side of the object, and drop or move the others.",
        "kind: faces", f"frame: {frame}", "faces:"]
    for n, q in zip(names, corners):
        lines += [f"  - name: {n}",
                  "    corners: [" + ", ".join(f"[{u:.2f}, {v:.2f}]" for u, v in q) + "]",
                  "    size: [W, H]   # metres along corners 0->1 and 1->2: fill in"]
    if len(names) >= 2:
        lines += [f"coplanar_points: {{face: {names[0]}}}   # O_1..O_4: its four corners",
                  "# the diagonals of two faces on non-parallel planes: a face's sides may run along",
                  "# the crease with the other face (the same direction twice), its diagonals never do",
                  "vanishing_families:",
                  *(f"  - {{face: {n}, axis: {a}}}" for n in names[:2] for a in ("diag", "antidiag"))]
    else:
        lines += [f"coplanar_points: {{face: {names[0]}}}   # O_1..O_4: its four corners",
                  "# vanishing_families need a second face on another plane (add its corners above):",
                  f"#   - {{face: {names[0]}, axis: rows}}", f"#   - {{face: {names[0]}, axis: cols}}",
                  "#   - {face: NAME, axis: rows}", "#   - {face: NAME, axis: cols}"]
    return "\n".join(lines + [""])


def draw_faces(gray: np.ndarray, corners: list[np.ndarray], roi: Roi | None) -> np.ndarray:
    """The numbered corners (face<i>.<k>) with each face's outline."""
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR) if gray.ndim == 2 else gray.copy()
    for q in corners:
        cv2.polylines(img, [np.round(q * 16).astype(np.int32).reshape(-1, 1, 2)], True, (0, 200, 0), 1,
                      cv2.LINE_AA, shift=4)
    names = [f"face{i}.{k}" for i in range(len(corners)) for k in range(4)]
    xy = np.vstack(corners) if corners else np.zeros((0, 2))
    return draw_points(img, names, xy, None, roi)


def choose_faces(gray: np.ndarray, roi: Roi, centre: np.ndarray, max_faces: int) -> list[np.ndarray]:
    size = (int(gray.shape[1]), int(gray.shape[0]))
    return [f.corners for f in propose_faces(gray, region_mask(size, roi), tuple(centre), max_faces)]


def annotate_faces(gray: np.ndarray, out: Path, *, frame_seconds: float, frame_label: str,
                   max_faces: int = MAX_FACES, roi: str | None = None, source: str = "the log",
                   centre: np.ndarray | None = None, by: str = "uvs annotate") -> AnnotateResult:
    """Write a ``kind: faces`` template ``out`` (sizes to fill in) and its PNG."""
    out = Path(out)
    _check_outputs(out, source)
    size = (int(gray.shape[1]), int(gray.shape[0]))
    region = parse_roi(roi, size)
    corners = choose_faces(gray, region, roi_centre(region) if centre is None else centre, max_faces)
    if not corners:
        raise UvsError(f"{source}: no face (four straight edges round a region) found in the "
                       f"{frame_label} frame" + (f" inside --roi {roi}" if roi else "")
                       + ": try --roi round the object or another --frame, or write the faces by hand "
                       "(kind: faces, each face's four corners in order round it and its size: docs/targets.md)")
    count = f"{len(corners)} face(s) proposed" + (f" inside --roi {roi}" if roi else "")
    text = faces_yaml(corners, frame_key(frame_label, frame_seconds), _head(count, source, frame_label, frame_seconds,
                                            out.with_suffix(".png").name, by))
    image = draw_faces(gray, corners, region if roi else None)
    return AnnotateResult(out, _write(out, text, image), len(corners), 0, size)
