"""``uvs init LOG -o CONFIG``: a starting config and target from a log, every guess explained.

1. The camera topic (logs.choose.guess_image_topic).
2. The bounds of A (Assumption 1). From a ``camera_info`` topic when there is one
   (sensor_msgs/CameraInfo ``k``, or foxglove.CameraCalibration ``K``): with K = [[fx, s, cx],
   [0, fy, cy], [0, 0, 1]], a11 = fx, a22 = fy, a12 = s, a13 = cx, a23 = cy, each taken
   ± ``margin`` (a11 ∈ ((1-m) fx, (1+m) fx), |a13| < (1+m) |cx|, ...); |a12| < max((1+m) |s|,
   SKEW_FLOOR · fx) so that the skew bound is never zero (a zero bound makes a zero gain in (31)).
   Otherwise from the image size: a horizontal field of view in FOV_RANGE_DEG gives
   fx = (w/2) / tan(fov/2), the same range for fy, the principal point anywhere in the image.
   The controller never reads camera_info: only these bounds come from it.
3. The desired image: ``last`` (a recording that ends at the goal) unless told otherwise.
4. The target: a ChArUco rig recognised in a few frames (vision.rig_guess), else a template of
   the first frame for the user to complete, of the object looked at (the part of the image that
   stays nearest the image centre over the log, vision.steady_point, or the centre of --roi):
   dots when there are ``MIN_DOTS`` of one size there, else faces when two or more are found
   (vision.propose_faces), else corners (kind: points).

Then the config is loaded as ``uvs replay`` loads it, so what is still missing is said now.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from uvs_cli.geometry.arrays import unique
from uvs_cli.version import __version__
from uvs_cli.errors import UvsError, already_exists
from uvs_cli.files import IMAGE_SUFFIXES, missing_folder, write_text
from uvs_cli.logs.choose import guess_image_topic, pick_frame, spread_grays
from uvs_cli.logs.reader import LogReader, decode_image, open_log

MARGIN = 0.2                       # ± 20 % around camera_info's K
SKEW_FLOOR = 0.01                  # |a12| bound at least 1 % of fx
FOV_RANGE_DEG = (40.0, 100.0)      # horizontal field of view of the cameras init assumes
SAMPLE_FRAMES = 5                  # frames searched for markers
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo", "sensor_msgs/CameraInfo", "foxglove.CameraCalibration",
                     "foxglove_msgs/msg/CameraCalibration", "foxglove_msgs/CameraCalibration")


@dataclass
class InitResult:
    config: Path
    target: Path
    topic: str
    guesses: list[tuple[str, str]] = field(default_factory=list)   # (what, why)
    missing: str | None = None      # what the user still has to do before replay, or None
    target_png: Path | None = None
    warnings: list[str] = field(default_factory=list)   # the log reader's (a cut or damaged log)


# ----------------------------------------------------------------------------------- bounds


def bounds_from_k(K: np.ndarray, margin: float = MARGIN) -> dict:
    fx, s, cx, fy, cy = float(K[0, 0]), float(K[0, 1]), float(K[0, 2]), float(K[1, 1]), float(K[1, 2])
    if not (fx > 0 and fy > 0):
        raise UvsError(f"camera_info K has fx = {fx:g}, fy = {fy:g}: not a camera matrix")
    r = lambda x: float(f"{x:.6g}")  # noqa: E731 - readable numbers in the YAML
    return {"a11": [r((1 - margin) * fx), r((1 + margin) * fx)],
            "a22": [r((1 - margin) * fy), r((1 + margin) * fy)],
            "a12_max": r(max((1 + margin) * abs(s), SKEW_FLOOR * fx)),
            "a13_max": r((1 + margin) * abs(cx)),
            "a23_max": r((1 + margin) * abs(cy))}


def bounds_from_size(width: int, height: int, fov_deg: tuple[float, float] = FOV_RANGE_DEG) -> dict:
    lo, hi = (width / 2 / math.tan(math.radians(f) / 2) for f in (fov_deg[1], fov_deg[0]))
    r = lambda x: float(f"{x:.6g}")  # noqa: E731
    return {"a11": [r(lo), r(hi)], "a22": [r(lo), r(hi)], "a12_max": r(SKEW_FLOOR * hi),
            "a13_max": float(width), "a23_max": float(height)}


def _camera_info_topic(reader: LogReader, image_topic: str) -> str | None:
    infos = [t.topic for t in reader.topics() if t.type in CAMERA_INFO_TYPES
             and not t.topic.startswith(("/sim/", "/uvs/"))]
    if not infos:
        return None
    base = image_topic[: -len("/compressed")] if image_topic.endswith("/compressed") else image_topic
    namespace = base.rsplit("/", 1)[0]
    same = [t for t in infos if t.rsplit("/", 1)[0] == namespace]
    if same:
        return same[0]
    return infos[0] if len(infos) == 1 else None


def _read_k(reader: LogReader, topic: str) -> tuple[np.ndarray, int, int]:
    from uvs_cli.logs.readback import decode_message

    raw = reader.find_raw(topic, "first")
    if raw is None:
        raise UvsError(f"{reader.path}: {topic}: no message")
    try:
        d = decode_message(raw.schema_name, raw.schema_encoding, raw.schema_data,
                           raw.message_encoding, raw.data)
        k = d.get("k", d.get("K"))
        K = np.asarray(k, float).reshape(3, 3)
    except Exception as exc:  # noqa: BLE001 - a user's odd message: say which, in one line
        raise UvsError(f"{reader.path}: {topic}: cannot read K from its first message ({exc})") from None
    return K, int(d.get("width", 0) or 0), int(d.get("height", 0) or 0)


# ----------------------------------------------------------------------------------- target


def _sample_grays(reader: LogReader, topic: str, n: int) -> list[np.ndarray]:
    from uvs_cli.vision.detect import to_gray

    count = next(t.count for t in reader.topics() if t.topic == topic)
    want = set(unique(np.linspace(0, max(count - 1, 0), min(n, count)).round().astype(int)).tolist())
    out = []
    k = 0
    for raw in reader.iter_raw():
        if raw.topic != topic:
            continue
        if k in want:
            image, _, _ = decode_image(raw, gray=True)
            if image is not None:
                out.append(to_gray(image))
        k += 1
    return out


def _corner_square(squares: tuple[int, int]) -> list[int]:
    """Four chessboard corner ids of a square around the board's middle, spanning about half of
    it: O_1..O_4 in order (top-left, top-right, bottom-right, bottom-left)."""
    nx, ny = squares[0] - 1, squares[1] - 1
    c0, r0 = round((nx - 1) / 4), round((ny - 1) / 4)
    c1, r1 = nx - 1 - c0, ny - 1 - r0
    if c1 <= c0:
        c0, c1 = 0, nx - 1
    if r1 <= r0:
        r0, r1 = 0, ny - 1
    return [r0 * nx + c0, r0 * nx + c1, r1 * nx + c1, r1 * nx + c0]


def charuco_target_doc(rig, grays: list[np.ndarray]) -> tuple[dict | None, str]:
    """(target document, explanation); None when the rig cannot give four vanishing points."""
    from uvs_cli.vision.detect import detect_corners
    from uvs_cli.vision.target import BoardSpec, Coplanar, Target

    names = [chr(ord("A") + i) for i in range(len(rig.boards))]
    specs = tuple(BoardSpec(n, b.squares, NOMINAL, round(NOMINAL * b.marker_ratio, 4), b.first_marker_id,
                            rig.dictionary) for n, b in zip(names, rig.boards))
    probe = Target("", specs, Coplanar(0, (0, 1, 2, 3)), (), "")
    per_frame = [detect_corners(probe, g) for g in grays]
    seen = np.array([sum(len(fc.boards[i]) for fc in per_frame) for i in range(len(specs))])
    order = [int(i) for i in np.argsort(-seen, kind="stable") if seen[i] > 0]
    boards_doc = [{"name": s.name, "squares": list(s.squares), "square_length": s.square_length,
                   "marker_length": s.marker_length, "first_marker_id": s.first_marker_id}
                  for s in specs]
    if not order:
        return None, (f"markers of {rig.dictionary} were found, but no ChArUco board's chessboard corners "
                      "(markers alone, as on a tag board, give none); four vanishing points need two "
                      "ChArUco boards on non-parallel planes")
    if len(order) < 2:
        return None, (f"one ChArUco board of {rig.dictionary} seen; four vanishing points need "
                      "two boards on non-parallel planes")
    (a, b), axes, score = _best_families(specs, per_frame, order)
    if score < MIN_CONDITIONING:
        return None, (f"the boards' vanishing points are nearly degenerate in every choice of "
                      f"families (conditioning {score:.2g} < {MIN_CONDITIONING}): are two boards on "
                      "parallel planes?")
    doc = {
        "dictionary": rig.dictionary,
        "boards": boards_doc,
        "coplanar_points": {"board": names[a], "corner_ids": _corner_square(specs[a].squares)},
        "vanishing_families": [{"board": names[i], "axis": ax} for i, pair in zip((a, b), axes) for ax in pair],
    }
    why = ("boards " + ", ".join(f"{n} {s.squares[0]}x{s.squares[1]} squares, marker ids "
                                 f"{s.first_marker_id}..{s.first_marker_id + s.n_markers - 1}, "
                                 f"marker/square {rig.boards[i].marker_ratio:.3g}"
                                 for i, (n, s) in enumerate(zip(names, specs)))
           + f"; O_1..O_4 on board {names[a]} (the most corners seen); vanishing families "
             f"{names[a]} {'+'.join(axes[0])} and {names[b]} {'+'.join(axes[1])}, the best "
             f"conditioned in the frames (median {score:.2g} of 1; rows+cols unless they are far worse)")
    return doc, why


AXIS_PAIRS = (("rows", "cols"), ("diag", "antidiag"))
MIN_CONDITIONING = 1e-3
PREFER_ROWS_COLS = 0.5   # rows+cols stay unless another choice is conditioned twice as well


def _best_families(specs, per_frame, order) -> tuple[tuple[int, int], tuple, float]:
    """Two boards and an axis pair on each whose four vanishing points are best conditioned
    (vision.features.vp_conditioning, median over the frames showing both boards). A board axis
    along the crease between two boards makes three directions coplanar: its score is ~0."""
    from itertools import combinations, product

    from uvs_cli.vision.features import board_homography, homography_vp, similarity, vp_conditioning

    best = None
    for a, b in combinations(order[:4], 2):
        for axes in product(AXIS_PAIRS, AXIS_PAIRS):
            scores = []
            for fc in per_frame:
                Ha, Hb = board_homography(specs[a], fc.boards[a]), board_homography(specs[b], fc.boards[b])
                if Ha is None or Hb is None:
                    continue
                vps = np.array([homography_vp(specs[a], Ha[0], ax) for ax in axes[0]]
                               + [homography_vp(specs[b], Hb[0], ax) for ax in axes[1]])
                T = similarity(np.vstack([fc.boards[a].xy, fc.boards[b].xy]))
                scores.append(vp_conditioning(vps, T))
            if not scores:
                continue
            score = float(np.median(scores))
            weight = 1.0 if axes == (AXIS_PAIRS[0], AXIS_PAIRS[0]) else PREFER_ROWS_COLS
            key = score * weight
            if best is None or key > best[0]:
                best = (key, (a, b), axes, score)
    if best is None:
        return (order[0], order[1]), (AXIS_PAIRS[0], AXIS_PAIRS[0]), 0.0
    return best[1], best[2], best[3]


NOMINAL = 0.030


def _target_text(doc: dict, log: Path, why: str) -> str:
    head = (f"# uvs init {__version__}: a ChArUco rig recognised in {log}.\n"
            f"# {why}.\n"
            "# square_length and marker_length are in metres but could not be measured from the\n"
            f"# images: square_length is a nominal {NOMINAL} and marker_length keeps the measured\n"
            "# proportion. The controller needs only the proportions; put your print's sizes here.\n")
    return head + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


# ----------------------------------------------------------------------------------- config


def _rel(path: Path, start: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(start.resolve()))
    except ValueError:
        return str(Path(path).resolve())


def init_config(log: Path, out: Path, *, topic: str | None = None, desired: str = "last",
                target: Path | None = None, margin: float = MARGIN, force: bool = False,
                roi: str | None = None) -> InitResult:
    """Write ``out`` (config) and, unless ``target`` is given, ``<out stem>.target.yaml``."""
    from uvs_cli.config import load_config
    from uvs_cli.vision.detect import to_gray
    from uvs_cli.vision.rig_guess import guess_rig

    log, out = Path(log), Path(out)
    if not (0 < margin < 1):
        raise UvsError(f"--margin: must be between 0 and 1, got {margin:g}")
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise UvsError(f"{out}: a config is a YAML file: name it .yaml")
    target_out = out.with_name(out.stem + ".target.yaml") if target is None else Path(target)
    if target is not None and not Path(target).is_file():
        # a target that does not load yet (a faces target awaiting its sizes) is still written
        # into the config, with what is missing said; a path that names no file is a typo
        what = "a folder, not a target file" if Path(target).is_dir() else "no such file"
        raise UvsError(f"{target}: --target: {what}")
    for p in ([out] if target is not None else [out, target_out]):
        if p.exists() and not force:
            raise already_exists(p)
        if p.resolve() == log.resolve() or log.resolve() in p.resolve().parents:
            raise UvsError(f"{p}: may not overwrite or go inside the input log {log}")
    why = missing_folder(out)
    if why:
        raise UvsError(f"{out}: {why}")
    guesses: list[tuple[str, str]] = []
    with open_log(log) as reader:
        choice = guess_image_topic(reader, topic)
        guesses.append((f"topic: {choice.topic}", choice.reason))
        first = pick_frame(reader, choice.topic, "first", gray=True)
        h, w = first.image.shape[:2]
        desired_value = _desired_for(desired, out, (w, h), choice.topic)
        info_topic = _camera_info_topic(reader, choice.topic)
        if info_topic is not None:
            K, iw, ih = _read_k(reader, info_topic)
            bounds = bounds_from_k(K, margin)
            size_note = "" if (iw, ih) in ((0, 0), (w, h)) else f" (it says {iw}x{ih}, the images are {w}x{h})"
            guesses.append((
                "bounds: " + _bounds_text(bounds),
                f"from K of {info_topic}{size_note}: a11 = fx = {K[0, 0]:g}, a22 = fy = {K[1, 1]:g}, "
                f"a12 = skew = {K[0, 1]:g}, a13 = cx = {K[0, 2]:g}, a23 = cy = {K[1, 2]:g}, each ± "
                f"{margin:.0%} (|a12| at least {SKEW_FLOOR:.0%} of fx); the controller itself never "
                "reads camera_info"))
        else:
            bounds = bounds_from_size(w, h)
            sim = [t.topic for t in reader.topics() if t.type in CAMERA_INFO_TYPES and t.topic.startswith("/sim/")]
            which = (f"no camera_info topic ({', '.join(sim)}: the simulator's true camera, not taken)"
                     if sim else "no camera_info topic")
            guesses.append((
                "bounds: " + _bounds_text(bounds),
                f"{which}: from the {w}x{h} images and a horizontal field of view of "
                f"{FOV_RANGE_DEG[0]:g}..{FOV_RANGE_DEG[1]:g} degrees (fx = (w/2)/tan(fov/2)), "
                "the principal point anywhere in the image; narrow them if you know your camera"))
        singles = [t.topic for t in reader.topics() if t.is_image and t.count == 1
                   and t.topic != choice.topic and not t.topic.startswith("/uvs/")]
        why = ("the last frame of the recording, where a servo run ends at its goal; a replay "
               "then converges onto it by construction, so judge the run by the way there")
        if singles:
            why += f"; {', '.join(singles)} holds one image: pass --desired {singles[0]} if that is the goal"
        if reader.cut_short:
            why += ("; but this log is cut short, so its last frame is the last one recovered, "
                    "not necessarily the goal: pass --desired with the goal's time or image")
        guesses.append((f"desired: {desired}", why if desired == "last" else "given with --desired"))
        missing = None
        png = None
        if target is not None:
            guesses.append((f"target: {target}", "given with --target"))
        else:
            grays = _sample_grays(reader, choice.topic, SAMPLE_FRAMES)
            rig = guess_rig(grays)
            doc, why_t = (None, "no cv2.aruco dictionary reads four markers in any of "
                                f"{len(grays)} frames") if rig is None else charuco_target_doc(rig, grays)
            if doc is not None:
                write_text(target_out, _target_text(doc, log, why_t))
                guesses.append((f"target: {target_out} (ChArUco, {rig.dictionary})", f"{rig.reason}; {why_t}"))
            else:
                png, what, missing, why_k = _propose_target(reader, choice.topic, to_gray(first.image),
                                                            first.seconds, target_out, log, roi,
                                                            None if rig is None else rig.dictionary)
                guesses.append((f"target: {target_out} ({what})", f"{why_t}; {why_k}"))
    target_path = target if target is not None else target_out
    config_doc = {
        "target": _rel(target_path, out.parent),
        "topic": choice.topic,
        "desired": desired_value,
        "bounds": bounds,
        "gains": {"rotation": {"k11": 1.0, "k22": 1.0, "k33": 1.0, "margin": 1.1}},
        "estimator": "best",
    }
    write_text(out, _config_text(config_doc, log, guesses))
    if missing is None:
        try:
            load_config(out).load_target()
        except UvsError as exc:
            missing = str(exc)
    return InitResult(out, target_path, choice.topic, guesses, missing, png, list(reader.warnings))


STEADY_FRAMES = 60                 # frames followed to find the object looked at
MIN_DOTS = 8                       # dots of one size this many or more: a dots target


def _propose_target(reader: LogReader, topic: str, gray: np.ndarray, seconds: float, target_out: Path,
                    log: Path, roi: str | None, dictionary: str | None = None) -> tuple[Path, str, str, str]:
    """With no ChArUco rig: a dots, faces or points template of the first frame, of the object
    that stays nearest the image centre over the log. (png, what, still missing, why).
    ``dictionary``: markers of it were seen (a tag board): their insides hold no dot."""
    from uvs_cli.vision.annotate import annotate, parse_roi
    from uvs_cli.vision.annotate_kinds import (MAX_DOTS, MAX_FACES, SIZE_NOTE, annotate_dots, annotate_faces,
                                               choose_dots, choose_faces, region_mask)
    from uvs_cli.vision.detect import to_gray
    from uvs_cli.vision.one_plane import from_frame, note_one_plane
    from uvs_cli.vision.rig_guess import read_markers
    from uvs_cli.vision.steady_point import steady_point

    region = parse_roi(roi, (int(gray.shape[1]), int(gray.shape[0])))
    frames = [(k, to_gray(g)) for k, g in spread_grays(reader, topic, STEADY_FRAMES)]
    steady = steady_point([g for _, g in frames], region_mask((int(gray.shape[1]), int(gray.shape[0])), region) if roi else None)
    where = f"the object looked at is near {steady.why}"
    kw = dict(frame_seconds=seconds, frame_label="first", roi=roi, source=str(log), by="uvs init")
    markers = [] if dictionary is None else list(read_markers(gray, dictionary).corners)
    # said with every dot count: a tag board's white cells would have been counted
    besides = f" (outside the {len(markers)} markers, whose white cells are no dots)" if markers else ""
    dots, polarity = choose_dots(gray, region, steady.xy, None, MAX_DOTS, linked=roi is None, markers=markers)
    if len(dots) >= MIN_DOTS:
        res = annotate_dots(gray, target_out, polarity=polarity, centre=steady.xy, markers=markers, **kw)
        plane, one_plane = note_one_plane(target_out, from_frame(frames, 0, gray))
        return (res.png, "dots template",
                f"fill in coplanar_points and vanishing_families in {target_out} (the dots are "
                f"numbered on {res.png}), or give a target with --target"
                + ("; but these dots look like one plane (see the target's guess): add dots of a "
                   "second face first, with uvs annotate --kind dots --points, or take them in a frame "
                   f"where a second face shows (uvs annotate {log} --kind dots --frame last, or --frame "
                   "SECONDS)" if one_plane else ""),
                f"{where}; {res.n_points} {polarity} dots of one size there{besides} (at least {MIN_DOTS}: "
                f"a dots target, followed by their centroids), numbered on {res.png}"
                + (f"; {plane}" if plane else ""))
    faces = choose_faces(gray, region, steady.xy, MAX_FACES)
    if len(faces) >= 2:
        res = annotate_faces(gray, target_out, centre=steady.xy, **kw)
        return (res.png, "faces template",
                f"{SIZE_NOTE} in {target_out} (the faces are drawn on {res.png}), or give a target with --target",
                f"{where}; {len(dots)} dots of one size there{besides} (fewer than {MIN_DOTS}), and "
                f"{res.n_points} faces, each four straight edges ending at its corners: a faces target")
    res = annotate(gray, target_out, markers=markers, **kw)
    return (res.png, "points template",
            f"fill in coplanar_points and vanishing_families in {target_out} "
            f"(the points are numbered on {res.png}), or give a target with --target",
            f"{where}; {len(dots)} dots of one size{besides} and {len(faces)} face(s) with straight edges "
            f"there (too few for a dots or faces target): {res.n_points} corners of the first "
            f"frame proposed, numbered on {res.png}" + _unrefined(res.n_failed, res.n_points))


def _unrefined(n_failed: int, n_points: int) -> str:
    """What the points marked ! on the template are, when there are any: the region's sharp
    corners were fewer than the proposals (a textured or rounded object), so the rest are
    corner-like spots that the points tracker may not hold."""
    if not n_failed:
        return ""
    return (f"; {n_failed} of the {n_points} (marked !) did not refine to a sub-pixel corner (few sharp "
            f"corners there): choose the {n_points - n_failed} unmarked ones first")


def _desired_value(desired: str) -> str | float:
    try:
        return float(desired)
    except ValueError:
        return desired


def _desired_for(desired: str, out: Path, size: tuple[int, int], topic: str) -> str | float:
    """The config's ``desired:`` for ``--desired``: an image file named from where the command
    runs is written as the config reads it (relative to the config's folder, or absolute), and
    refused (UvsError) when it shows another size than the log's frames, which the replay would
    refuse all the same."""
    value = desired if desired in ("first", "last") else _desired_value(desired)
    if not isinstance(value, str) or Path(value).suffix.lower() not in IMAGE_SUFFIXES:
        return value
    path = Path(value).expanduser()
    if path.is_file():
        from uvs_cli.logs.images import read_image_file_or_say

        dh, dw = read_image_file_or_say(path, "--desired").shape[:2]
        if (dw, dh) != size:
            raise UvsError(f"{path}: --desired: the image is {dw}×{dh} px, the frames of {topic} {size[0]}×{size[1]} px: "
                           f"give the desired image as this camera took it, at its size")
    return str(path) if path.is_absolute() else _rel(path, out.parent)


def _bounds_text(b: dict) -> str:
    return (f"a11 in [{b['a11'][0]:g}, {b['a11'][1]:g}], a22 in [{b['a22'][0]:g}, {b['a22'][1]:g}], "
            f"|a12| < {b['a12_max']:g}, |a13| < {b['a13_max']:g}, |a23| < {b['a23_max']:g}")


def _config_text(doc: dict, log: Path, guesses: list[tuple[str, str]]) -> str:
    lines = [f"# uvs init {__version__}: a starting config for {log}. Every guess, and why:"]
    for what, why in guesses:
        lines.append(f"# - {what}")
        lines.append(f"#   ({why})")
    lines += [
        "# A = [[a11, a12, a13], [0, a22, a23], [0, 0, 1]] is the camera matrix K of camera_info:",
        "# a11 = fx, a22 = fy, a12 = skew, a13 = cx, a23 = cy, in pixels. The bounds only need to",
        "# hold the true values; the damping gains follow from them by (31) (uvs calibrate-bounds).",
    ]
    return "\n".join(lines) + "\n" + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)
