"""``kind: faces`` targets on the real sequences (bench/bench_real.py), through ``uvs replay``.

castel: the tower's two walls (tower_front, tower_left) and its roof as faces, their corners
where the data set's first pose (chateau.0.pos) puts the CAD model's corners in frame 0 (what
a user clicks: the wall corners), their sizes from the CAD model. rbt/sequence: the AprilTag
block (its outer corners, its size from the reference's layout: a user measures it with a
ruler) and the puzzle cube's faces (clicked, the cube's edge measured once with a ruler).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import yaml

import real_dots_kind
import real_replay

FACES_MODES = ("per-frame", "causal")        # the comparison, then the default


def _face(name: str, uv: np.ndarray, xyz: np.ndarray) -> dict:
    """A face entry: pixel corners in order and its size along corners 0->1 and 1->2 (m)."""
    w = float(np.linalg.norm(xyz[1] - xyz[0]))
    h = float(np.linalg.norm(xyz[2] - xyz[1]))
    return {"name": name, "corners": [[round(float(u), 2), round(float(v), 2)] for u, v in uv],
            "size": [round(w, 4), round(h, 4)]}


# the tower's CAD point indices (chateau_tower.cao): front 0 1 2 3, left 1 0 5 4; the roof is
# the top square 0 3 7 5 (points 0, 3, 5, 7 are at the top, y = 0.17876)
TOWER_FACES = {"tower_front": [0, 1, 2, 3], "tower_left": [1, 0, 5, 4], "roof": [0, 3, 7, 5]}
# the terrace in front of the tower (chateau_floor.cao, the plane y = 0.08076): the rectangle
# spanned by its points 0, 1 and 5 (x from -0.14987 to -0.04021, z from 0.02945 to -0.038)
TERRACE = np.array([[-0.14987, 0.08076, 0.02945], [-0.04021, 0.08076, 0.02945],
                    [-0.04021, 0.08076, -0.038], [-0.14987, 0.08076, -0.038]])


def rectangle_on(quad: np.ndarray) -> np.ndarray:
    """The rectangle nearest a CAD quadrilateral that shares its first edge: corners 0 and 1
    kept, the other two at the mean of its two sides' components across that edge.

    A face is a rectangle of the size given (SPEC §4). The CAD's left wall and roof are not:
    their back corners (chateau_tower.cao points 4 and 5) are 3–4 mm apart across the wall
    (x = -0.040 and -0.043) where the front edge is straight, so the clicks where the CAD
    corners project would describe a sheared rectangle, off by 3 px at the back corners."""
    q = np.asarray(quad, float)
    u = (q[1] - q[0]) / np.linalg.norm(q[1] - q[0])
    d = np.mean([s - (s @ u) * u for s in (q[3] - q[0], q[2] - q[1])], axis=0)
    return np.array([q[0], q[1], q[1] + d, q[0] + d])


def castel_faces(tower_pts: np.ndarray, names=("tower_front", "tower_left", "roof", "terrace")) -> dict:
    """{face: (4,3) corners in order}: the tower's walls and roof (each the rectangle nearest
    its CAD face, ``rectangle_on``), and the terrace."""
    out = {n: rectangle_on(tower_pts[idx]) for n, idx in TOWER_FACES.items()}
    out["terrace"] = TERRACE
    return {n: out[n] for n in names}


def castel_target(faces: dict, A: np.ndarray, pose0, tmp: Path) -> Path:
    """The faces as a user writes them, their corners where chateau.0.pos puts the CAD corners
    in frame 0. Families: the vertical (front rows), the front's and left wall's horizontals
    (cols), the walls' diagonals, the roof's and the terrace's horizontals and diagonals:
    directions v, x, z, v+x, v+z, x+z, of which only those of one face's plane are coplanar."""
    R0, t0 = pose0
    doc_faces = []
    for n, xyz in faces.items():
        uv = cv2.projectPoints(xyz, cv2.Rodrigues(R0)[0], t0, A, None)[0].reshape(-1, 2)
        doc_faces.append(_face(n, uv, xyz))
    fams = [{"face": "tower_front", "axis": "rows"}, {"face": "tower_front", "axis": "cols"},
            {"face": "tower_front", "axis": "diag"}]
    if "tower_left" in faces:
        fams += [{"face": "tower_left", "axis": "cols"}, {"face": "tower_left", "axis": "diag"}]
    if "roof" in faces:
        fams.append({"face": "roof", "axis": "diag"})
    if "terrace" in faces:
        fams += [{"face": "terrace", "axis": "cols"}, {"face": "terrace", "axis": "diag"}]
    doc = {"kind": "faces", "frame": "first", "faces": doc_faces,
           "coplanar_points": {"face": "tower_front"}, "vanishing_families": fams}
    p = tmp / "castel_faces.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def replay_faces(frames, tp: Path, A, ref_poses, tmp: Path, desired: list[int]) -> dict:
    """{(estimator, mode, d): run} for the faces target, best estimator, per-frame and causal."""
    out = {}
    for d in desired:
        for mode in FACES_MODES:
            rp = real_replay.run_replay(frames, tp, A, tmp, calibration=mode, desired=d)
            rp["n_frames"] = len(frames)
            if "states" in rp:
                rp["rows"] = real_replay.score_replay(rp, A, ref_poses, d)
                rp["rbar"] = [np.array(s["rbar"], float) if s["valid"] else None for s in rp["states"]]
                del rp["states"]
            out[("best", mode, d)] = rp
    return out


# the puzzle cube as a user clicks it in frame 0 (px): its front face (the outer corners of the
# 3x3 grid of bench_real.CUBE_CLICKS) and the narrow left face; its edge, about 7.5 cm, measured
# once (a square face: only its shape enters R̄)
CUBE_FRONT = [(245, 254), (339, 254), (333, 357), (241, 366)]
CUBE_LEFT = [(201, 245), (245, 254), (241, 366), (199, 352)]
CUBE_EDGE_M = 0.075


# the tag block as a rectangle: the tags at its corners (top-left, top-right, bottom-right,
# bottom-left in the image). Of the board's tags, those the reference keeps (seen in frame 0 and
# most frames) are 0-3 over 4-6; 0-2 over 4-6 is a full 3 x 2 block
TAG_BLOCK = (0, 2, 6, 4)


def tag_block(layout: dict, tags0: dict) -> tuple[np.ndarray, np.ndarray]:
    """The tag block's outer corners: (4,2) px in frame 0 and (4,3) m in the layout, each the
    corner of its tag outermost in the image (the tags are printed upside down)."""
    px, xyz = [], []
    for i, d in zip(TAG_BLOCK, ((-1, -1), (1, -1), (1, 1), (-1, 1))):
        c = int(np.argmax(np.asarray(tags0[i]) @ np.array(d, float)))
        px.append(tags0[i][c])
        xyz.append(layout[i][c])
    return np.array(px, float), np.array(xyz, float)


def rbt_target(layout: dict, tags0: dict, tmp: Path, with_left: bool = True) -> Path:
    """The tag block and the cube's faces. Families: the block's rows and cols, the cube
    front's rows and diagonal, the cube left face's cols and diagonal."""
    px, xyz = tag_block(layout, tags0)
    s = CUBE_EDGE_M
    sq = np.array([[0, 0, 0], [s, 0, 0], [s, s, 0], [0, s, 0]], float)
    faces = [_face("tags", px, xyz), _face("cube_front", np.array(CUBE_FRONT, float), sq)]
    fams = [{"face": "tags", "axis": "rows"}, {"face": "tags", "axis": "cols"},
            {"face": "cube_front", "axis": "rows"}, {"face": "cube_front", "axis": "diag"}]
    if with_left:
        faces.append(_face("cube_left", np.array(CUBE_LEFT, float), sq))
        fams += [{"face": "cube_left", "axis": "rows"}, {"face": "cube_left", "axis": "diag"}]
    doc = {"kind": "faces", "frame": "first", "faces": faces, "coplanar_points": {"face": "tags"},
           "vanishing_families": fams}
    p = tmp / "rbt_faces.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


# ---------------------------------------------------------------------------------------------
# the aims and the table

ABOUT = ("Each sequence with a `kind: faces` target (castel, rbt/sequence) or a `kind: dots` target (cube/, "
         "mire-2/), through `uvs replay` as a user runs it (the MCAP written from the frames, `estimator: best`), "
         "with the default `--calibration causal` and with `per-frame` for comparison, against the first, a "
         "middle and the last frame. Error: as above, against the same calibrated references (castel: "
         "chateau.0.pos and the CAD model; rbt: the AprilTag board's PnP poses); 'worse than R': accepted "
         "frames whose error exceeds their true rotation. castel's faces are the CAD faces' corners where "
         "chateau.0.pos puts them in frame 0, their sizes from the CAD model; rbt's are the tag block (its "
         "outer corners, its size from the reference's board layout) and the puzzle cube's front and left "
         "faces (clicked; a square of 7.5 cm, measured roughly).")


def pooled(runs: dict, mode: str = "causal") -> tuple[int, int]:
    """(accepted frames, frames) over every desired frame's run in ``mode``; a run refused at
    its desired image accepts none of its frames (n_frames - 1 each)."""
    acc = tot = 0
    for (_, m, _), rp in runs.items():
        if m != mode:
            continue
        if "rows" in rp:
            s = real_replay.summary(rp["rows"])
            acc, tot = acc + s["accepted"], tot + s["n"]
        else:
            tot += rp.get("n_frames", 0) - 1
    return acc, tot


def points_fraction(runs: dict) -> float:
    """The points target's accepted fraction as the table before reports it (best, per-frame,
    over the runs that were not refused at the desired image)."""
    rows = [x for (e, m, _), rp in runs.items() if e == "best" and m == "per-frame" and "rows" in rp
            for x in rp["rows"]]
    s = real_replay.summary(rows)
    return s["accepted"] / s["n"] if s["n"] else 0.0


def fraction_in_text(text: str, name: str) -> float:
    """The points target's accepted fraction (best, per-frame) from a kept results table."""
    import re
    m = re.search(rf"\| {re.escape(name)} \| best \| per-frame \| \d+/\d+ \| (\d+)/(\d+) ", text)
    if not m:
        raise SystemExit(f"no points-target row for {name} in the kept results (run without --keep-before)")
    return int(m.group(1)) / int(m.group(2))


def aim_line(name: str, ok: bool, text: str) -> str:
    return f"- **{name}**: {'met' if ok else 'MISSED'}: {text}"


def faces_table(runs: dict, n_frames: int) -> list[str]:
    """Per desired frame and calibration mode, the accepted fraction, the error against the
    reference and the share of accepted frames worse than their true rotation."""
    return real_replay.table(runs, n_frames)


# ---------------------------------------------------------------------------------------------
# the two sequences

def castel_run(root: Path, tmp: Path) -> dict:
    import real_reference as rr
    D = root / "mbt-depth" / "castel"
    A = rr.read_visp_camera(D / "chateau.xml")
    frames = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in sorted((D / "castel").glob("image_*.png"))]
    pose0 = rr.read_pos(D / "chateau.0.pos")
    parts = [rr.read_cao(p) for p in sorted((D / "chateau_parts").glob("*.cao"))]
    ref = rr.build_reference(frames, A, pose0, parts, {"tower_front", "tower_left", "floor", "front_door"})
    tower, _ = rr.read_cao(D / "chateau_parts" / "chateau_tower.cao")
    out = {"name": "mbt-depth/castel", "n_frames": len(frames), "variants": {}}
    for label, names in (("walls and roof", ("tower_front", "tower_left", "roof")),
                         ("walls, roof and terrace", ("tower_front", "tower_left", "roof", "terrace"))):
        sub = tmp / label.replace(" ", "_").replace(",", "")
        sub.mkdir()
        tp = castel_target(castel_faces(tower, names), A, pose0, sub)
        out["variants"][label] = replay_faces(frames, tp, A, ref["poses"], sub, [0, 15, len(frames) - 1])
    return out


def rbt_run(root: Path, tmp: Path) -> dict:
    import json

    import real_reference as rr
    D = root / "rbt" / "sequence"
    cam = json.loads((D / "cam.json").read_text())
    A = np.array([[cam["px"], 0.0, cam["u0"]], [0.0, cam["py"], cam["v0"]], [0.0, 0.0, 1.0]])
    size = float(json.loads((D / "apriltag_data.json").read_text())["tag_size"])
    frames = [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2GRAY) for p in sorted(D.glob("color_image_*.png"))]
    ref = rr.tag_reference(frames, A, size)
    tp = rbt_target(ref["layout"], ref["dets"][0], tmp)
    return {"name": "rbt/sequence", "n_frames": len(frames),
            "variants": {"tag block and cube faces": replay_faces(frames, tp, A, ref["poses"], tmp,
                                                                  [0, 49, len(frames) - 1])}}


def write_faces(seqs: list[dict]) -> list[str]:
    L = []
    for s in seqs:
        for label, runs in s["variants"].items():
            acc, tot = pooled(runs, "causal")
            accp, totp = pooled(runs, "per-frame")
            L += [f"### {s['name']}: {label}", "",
                  f"Accepted over the three desired frames (a run refused at its desired image accepts none of "
                  f"its frames): causal {acc}/{tot} ({100 * acc / max(tot, 1):.0f} %), per-frame {accp}/{totp} "
                  f"({100 * accp / max(totp, 1):.0f} %).", ""]
            L += faces_table(runs, s["n_frames"])
            L.append("")
    return L


def after_section(title: str, faces: list[dict], dots: list[dict], points_runs: dict, points_text: str
                  ) -> tuple[list[str], bool]:
    """The faces and dots targets through ``uvs replay``, and each aim's verdict (False when
    one is missed). ``points_runs``: {sequence: the points target's replay runs} when measured
    in this run, for the fraction that rbt/sequence's aim multiplies."""
    L = [title, "", ABOUT, ""]
    aims = []
    for s in faces:
        for label, runs in s["variants"].items():
            acc, tot = pooled(runs, "causal")
            frac = acc / max(tot, 1)
            if s["name"] == "mbt-depth/castel":
                aims.append((f"castel ({label}): at least 80 % of frames accepted", frac >= 0.8,
                             f"{acc}/{tot} ({100 * frac:.0f} %) with the default calibration (causal)"))
            if s["name"] == "rbt/sequence":
                before = points_fraction(points_runs[s["name"]]) if s["name"] in points_runs \
                    else fraction_in_text(points_text, s["name"])
                aims.append((f"rbt/sequence ({label}): at least 3× the points target's {100 * before:.0f} %",
                             frac >= 3 * before, f"{acc}/{tot} ({100 * frac:.0f} %) with the default calibration "
                             f"(causal), against {100 * 3 * before:.0f} %"))
    for r in dots:
        if r["name"] == "mire-2":
            aims.append(("mire-2: refused with the planar message", real_dots_kind.planar_refused(r),
                         "; ".join(sorted({rp.get("error", "ran") for rp in r["replay"].values()}))))
        if r["name"] == "cube":
            aims.append(real_dots_kind.cube_aim(r))
    L += ["Aims:", ""] + [aim_line(n, ok, t) for n, ok, t in aims] + [""]
    L += write_faces(faces)
    if dots:
        L += ["### Dot targets (cube/, mire-2/: no calibration; cube/ against a self-calibration)", "",
              real_dots_kind.ABOUT, ""] + real_dots_kind.table(dots) + [""]
    return L, all(ok for _, ok, _ in aims)
