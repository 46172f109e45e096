"""``kind: dots`` targets on ViSP's cube/ and mire-2/ through ``uvs replay`` (bench/bench_real.py).

The dots are the bench's dot tracker's centroids in the frame they are clicked in (real_dots:
the clicks, refined), polarity bright (white dots on black).

- cube/: clicked in frame 60, where two faces are in view: the front face's ring of twelve dots
  (O_1..O_4 its corners, all twelve declared coplanar) and the ten dots of the face below it
  that are in view. Families: the rows (both faces), the front's columns and anti-diagonals,
  the lower face's lines along the cube's depth axis and its anti-diagonals; the best four
  (front columns and anti-diagonals, depth lines, lower anti-diagonals) have no three
  directions coplanar. Run against the middle and the last of the frames where both faces are
  in view (real_dots.two_face_frames), and the first (one face: expected refused), per-frame
  and causal, scored against the front ring's self-calibration (real_dots.front_calibration).
- mire-2/: the plate's four small dots and the large one in the first frame. Every dot lies on
  one plane and is declared so (coplanar_points), so it is refused when loaded, with the planar
  message.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

import real_dots
import real_replay
from bench_scenes import rot_angle_deg

PLANAR_START = "all vanishing directions lie in one plane:"
ABOUT = ("mire-2/ comes with no calibration or pose: only its refusal is checked. cube/ neither, so its "
         "rotations are scored against a self-calibration of the cube's front face from the same images (below): "
         "a consistency reference, not ground truth. The dots are given at the bench dot tracker's centroids in "
         "the frame they are clicked in, `polarity: bright`.")
CUBE_WHY = ("a two-face `kind: dots` target clicked in frame 60 (the front face's ring of twelve dots and the ten "
            "dots of the face below it that are in view), run against the middle and the last of the frames where "
            "both faces are visible")
CUBE_MODES = ("per-frame", "causal")
AIM_FRACTION = 0.6

def dots_doc(uv: dict[str, np.ndarray], o4: list[str], fams: list, frame: str | float = "first",
             coplanar: list[str] | None = None) -> dict:
    cop = list(uv) if coplanar is None else coplanar
    return {"kind": "dots", "frame": frame, "polarity": "bright",
            "points": {n: [round(float(u), 2), round(float(v), 2)] for n, (u, v) in uv.items()},
            "coplanar_points": o4 + [n for n in cop if n not in o4], "vanishing_families": fams}


def run(name: str, frames: list[np.ndarray], doc: dict, tmp: Path, modes=("per-frame", "causal")) -> dict:
    p = tmp / f"{name}_dots.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return {"name": name, "n_frames": len(frames), "target": p.name,
            "replay": real_dots.replay_statuses(frames, p, tmp, modes)}


CUBE_FAMILIES = [
    [["d00", "d30"], ["d01", "d31"], ["d02", "d32"], ["d03", "d33"], ["b00", "b30"], ["b02", "b32"]],  # rows
    [["d00", "d03"], ["d10", "d13"], ["d20", "d23"], ["d30", "d33"]],                  # front columns
    [["d01", "d10"], ["d02", "d20"], ["d03", "d30"], ["d13", "d31"], ["d23", "d32"]],  # front anti-diagonals
    [["b00", "b02"], ["b10", "b12"], ["b20", "b22"], ["b30", "b32"]],                  # depth axis
    [["b01", "b10"], ["b02", "b20"], ["b12", "b30"], ["b22", "b31"]],                  # lower anti-diagonals
]


def cube(root: Path, tmp: Path) -> dict:
    """The two-face target clicked in frame CUBE_GIVEN_FRAME through ``uvs replay`` against the
    first frame and the middle and last of the two-face frames, per-frame and causal."""
    frames = real_dots.read_frames(root / "cube")
    names = list(real_dots.CUBE_CLICKS_60)
    k0 = real_dots.CUBE_GIVEN_FRAME
    dots = real_dots.track_both_ways(frames, k0, np.array([real_dots.CUBE_CLICKS_60[n] for n in names], float))
    two = real_dots.two_face_frames(dots, names)
    stretch = np.flatnonzero(two)
    front = [n for n in names if n.startswith("d")]
    doc = dots_doc({n: dots[k0, i] for i, n in enumerate(names)}, ["d00", "d30", "d33", "d03"], CUBE_FAMILIES,
                   frame=real_replay.desired_spec(k0, len(frames)), coplanar=front)
    p = tmp / "cube_dots.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    ref = real_dots.front_calibration(frames)
    alt = real_dots.front_calibration(frames, fix_centre=True)
    desired = [0, int(stretch[len(stretch) // 2]), int(stretch[-1])]
    runs = {}
    for d in desired:
        for mode in CUBE_MODES:
            rp = real_replay.run_replay(frames, p, ref["A"], tmp, calibration=mode, desired=d,
                                        bounds=real_dots.nominal_bounds(frames))
            if "states" in rp:
                rp["rows"] = real_replay.score_replay(rp, ref["A"], ref["poses"], d)
                rp["rows_alt"] = real_replay.score_replay(rp, alt["A"], alt["poses"], d)
                del rp["states"], rp["quality"]
            runs[(mode, d)] = rp
    return {"name": "cube", "n_frames": len(frames), "target": p.name, "two_face": two, "desired": desired,
            "frame": doc["frame"],
            "ref": ref, "alt": alt, "runs": runs, "n_points": len(names),
            "ref_change_deg": reference_change(ref, alt, desired)}


def reference_change(ref: dict, alt: dict, desired: list[int]) -> np.ndarray:
    """The change of the reference's R_k R_dᵀ (k ≠ d, every desired d, °) when the calibration's
    principal point is fixed at the image centre instead of free: how far the reference's own
    assumptions move it."""
    P, Q = ref["poses"], alt["poses"]
    return np.array([rot_angle_deg((Q[k][0] @ Q[d][0].T).T @ (P[k][0] @ P[d][0].T))
                     for d in desired for k in range(len(P)) if k != d])


def two_face_rows(r: dict, mode: str, d: int) -> list[tuple]:
    """The scored rows of the run (mode, d) over the two-face frames (k ≠ d); [] when refused."""
    rp = r["runs"][(mode, d)]
    return [x for x in rp.get("rows", []) if r["two_face"][x[1]]]


def cube_aim(r: dict) -> tuple[str, bool, str]:
    """At least AIM_FRACTION of the two-face frames accepted with the default calibration
    (causal), pooled over the desired frames in the two-face stretch (a refused run accepts none)."""
    two = r["two_face"]
    acc = tot = 0
    for d in r["desired"][1:]:
        tot += int(two.sum()) - int(two[d])
        acc += sum(1 for x in two_face_rows(r, "causal", d) if x[3] is not None)
    frac = acc / max(tot, 1)
    return (f"cube/: at least {100 * AIM_FRACTION:.0f} % of the frames where two faces are visible",
            frac >= AIM_FRACTION,
            f"{acc}/{tot} ({100 * frac:.0f} %) with the default calibration (causal), over the desired frames "
            f"{r['desired'][1]} and {r['desired'][2]} (two faces visible: {int(two.sum())} frames, "
            f"{np.flatnonzero(two)[0]}–{np.flatnonzero(two)[-1]})")


def mire(root: Path, tmp: Path) -> dict:
    frames = real_dots.read_frames(root / "mire-2")
    names = list(real_dots.MIRE_CLICKS) + ["c"]
    dots = real_dots.track_dots(frames[:1], np.array([real_dots.MIRE_CLICKS[n] for n in names[:4]]
                                                     + [real_dots.MIRE_CENTRE], float))
    fams = [[["tl", "tr"], ["bl", "br"]], [["tl", "bl"], ["tr", "br"]]]
    doc = dots_doc({n: dots[0, i] for i, n in enumerate(names)}, ["tl", "tr", "br", "bl"], fams)
    return run("mire-2", frames, doc, tmp)


def planar_refused(r: dict) -> bool:
    """Every run exits 2 with the planar message."""
    return bool(r["replay"]) and all(rp.get("rc") == 2 and PLANAR_START in rp.get("error", "")
                                     for rp in r["replay"].values())


def table(runs: list[dict]) -> list[str]:
    """mire-2's refusal in one table; cube/'s runs after it (cube_lines)."""
    L = ["| sequence | calibration | exit | accepted | statuses / message |", "|---|---|---|---|---|"]
    for r in runs:
        for mode, rp in r.get("replay", {}).items():
            if "statuses" in rp:
                ok = rp["statuses"].get("ok", 0)
                n = sum(rp["statuses"].values())
                sts = ", ".join(f"{k} {v}" for k, v in sorted(rp["statuses"].items()))
                L.append(f"| {r['name']} | {mode} | {rp['rc']} | {ok}/{n} ({100 * ok / max(n, 1):.0f} %) | {sts} |")
            else:
                L.append(f"| {r['name']} | {mode} | {rp['rc']} | – | {rp['error']} |")
    if len(L) == 2:
        L = []
    for r in runs:
        if "runs" in r:
            L += ([""] if L else []) + cube_lines(r)
    return L


def refusals_line(r: dict) -> str:
    """Why the two-face frames are refused in the causal run of the last desired frame, from its
    /uvs/quality records: statuses, and the target's dots lost (with their reasons)."""
    d = r["desired"][-1]
    bad = [x for x in two_face_rows(r, "causal", d) if x[3] is None]
    if not bad:
        return f"Every two-face frame is accepted against frame {d} (causal)."
    st: dict[str, int] = {}
    why: dict[str, int] = {}
    n_lost = []
    for x in bad:
        st[x[4]] = st.get(x[4], 0) + 1
        lost = [p for p in x[5].get("points_lost", "").split(", ") if p]
        n_lost.append(sum(1 for p in lost if p.startswith("b")))
        for p in lost:
            reason = p.split("(")[-1].rstrip(")")
            why[reason] = why.get(reason, 0) + 1
    frames = sorted(x[1] for x in bad)
    return (f"Why two-face frames are refused (causal, against frame {d}; from /uvs/quality): {len(bad)} frames "
            f"({frames[0]}–{frames[-1]}), statuses " + ", ".join(f"{k} {v}" for k, v in sorted(st.items()))
            + f"; uvs's dot tracker has lost {int(np.median(n_lost))} (median) of the lower face's 10 dots there "
            "(reasons over those frames: " + ", ".join(f"{k} {v}" for k, v in sorted(why.items())) + "): at the "
            "grazing angle its dots are one or two pixels tall, refused by size or shape, where the bench's "
            "Otsu blobs still count them; without them fewer than four families remain, and `lost_<reason>` names "
            "the first dot missing.")


SIGMA_FX_MAX = 0.05     # a calibration whose fx has a larger relative σ is not a reference


def _deg(x: np.ndarray) -> str:
    return f"median {np.median(x):.2f}°, p90 {np.percentile(x, 90):.2f}°, max {np.max(x):.2f}°" if len(x) else "–"


def reference_lines(r: dict) -> list[str]:
    ref, alt = r["ref"], r["alt"]
    A, sd = ref["A"], ref["sigma"]
    true = np.array([x[2] for d in r["desired"][1:] for x in r["runs"][("per-frame", d)].get("rows", [])])
    L = ["Reference: cube/ has no calibration and no pose, so the cube's front ring (twelve dots at equal spacing "
         "on one plane: a known planar pattern up to scale) is tracked by the bench's dot tracker in all "
         f"{len(ref['poses'])} frames (clicks of frame 0) and calibrated with `cv2.calibrateCameraExtended` over "
         f"those {ref['n_views']} views (zero skew, no distortion, principal point free), then each frame's pose "
         "by `cv2.solvePnP` (IPPE, then LM) with that A. **This reference comes from the same images (a "
         "self-calibration of the front face): it is a consistency reference, not ground truth.**", "",
         f"- A = {np.round(A, 1).tolist()}, reprojection RMS {ref['rms']:.3f} px (per view max "
         f"{np.max(ref['per_view_rms']):.3f} px); 1-σ: fx {sd[0]:.1f} px ({100 * sd[0] / A[0, 0]:.1f} %), fy "
         f"{sd[1]:.1f} px, cx {sd[2]:.1f} px, cy {sd[3]:.1f} px",
         f"- with the principal point fixed at the image centre instead: A = {np.round(alt['A'], 1).tolist()}, "
         f"RMS {alt['rms']:.3f} px, nearly as good a fit; the reference rotations R_k R_dᵀ change by "
         f"{_deg(r['ref_change_deg'])}: the reference is uncertain by about that much, more than its σ says",
         f"- true rotation R_k R_dᵀ of the frames scored against the two-face desired frames: {_deg(true)}"]
    if sd[0] / A[0, 0] > SIGMA_FX_MAX:
        L.append(f"- the σ of fx is over {100 * SIGMA_FX_MAX:.0f} %: the calibration is ill-determined, so no "
                 "rotation error is reported, consistency only")
    return L


def cube_lines(r: dict) -> list[str]:
    """cube/'s two-face target: what it is, the two-face frames, the reference, and per desired
    frame and mode the accepted fraction and the errors."""
    two = r["two_face"]
    idx = np.flatnonzero(two)
    scored = r["ref"]["sigma"][0] / r["ref"]["A"][0, 0] <= SIGMA_FX_MAX
    L = ["#### cube/: two faces, clicked in frame 60", "",
         f"The target: {CUBE_WHY}. {r['n_points']} dots, `frame: {r['frame']}` "
         f"(frame {real_dots.CUBE_GIVEN_FRAME} at 30 Hz), O_1..O_4 the front ring's corner dots and the whole front ring in "
         "`coplanar_points`; families: the rows (of both faces), the front's columns and anti-diagonals "
         "((0,1)-(1,0), (0,2)-(2,0), …), the lower face's lines along the cube's depth axis and its "
         "anti-diagonals. The lower face shows three rows of its ring (4, 2 and 4 dots).", "",
         f"Two faces visible: the bench's dot tracker, followed from the clicks of frame 60 forwards and backwards, "
         f"finds all twelve front dots and at least {real_dots.SECOND_FACE_MIN} of the lower face's ten: "
         f"{len(idx)} of {r['n_frames']} frames ({idx[0]}–{idx[-1]}" + ("" if len(idx) == idx[-1] - idx[0] + 1
                                                                      else ", not contiguous") + "). "
         f"Desired frames: the first (one face), the middle ({r['desired'][1]}) and the last "
         f"({r['desired'][2]}) of that stretch.", ""]
    L += reference_lines(r) + [""]
    L += ["| desired | calibration | exit | accepted (all frames) | accepted (two-face frames) | median ° | p90 ° | "
          "max ° | worse than R | error against the centred-pp reference | statuses / message |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (mode, d), rp in r["runs"].items():
        dname = {0: "first (0)", r["n_frames"] - 1: f"last ({d})"}.get(d, f"frame {d}")
        if "rows" not in rp:
            L.append(f"| {dname} | {mode} | {rp['rc']} | – | – | – | – | – | – | – | {rp['error']} |")
            continue
        s = real_replay.summary(rp["rows"])
        tw = two_face_rows(r, mode, d)
        acc2 = sum(1 for x in tw if x[3] is not None)
        errs = s["errs"] if scored else np.zeros(0)
        alt = np.array([x[3] for x in rp["rows_alt"] if x[3] is not None]) if scored else np.zeros(0)
        q = (lambda p: f"{np.percentile(errs, p):.2f}") if len(errs) else (lambda p: "–")
        worse = f"{s['worse']} ({100 * s['worse'] / s['accepted']:.0f} %)" if scored and s["accepted"] else "–"
        sts = ", ".join(f"{k} {v}" for k, v in sorted(s["statuses"].items()))
        L.append(f"| {dname} | {mode} | {rp['rc']} | {s['accepted']}/{s['n']} | {acc2}/{len(tw)} "
                 f"({100 * acc2 / max(len(tw), 1):.0f} %) | {q(50)} | {q(90)} | {q(100)} | {worse} | "
                 f"{_deg(alt)} | {sts} |")
    L += ["", refusals_line(r)]
    return L
