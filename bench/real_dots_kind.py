"""``kind: dots`` targets on ViSP's cube/ and mire-2/ through ``uvs replay`` (bench/bench_real.py).

The dots are the bench's dot tracker's centroids in the first frame (real_dots: the clicks,
refined), polarity bright (white dots on black). cube/: the front face's ring of twelve dots,
the only face in view in the first frame (a dots target is given in the log's first frame);
mire-2/: the plate's four small dots and the large one. Every dot of each lies on one plane
and is declared so (coplanar_points), so each is refused when loaded, with the planar message.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

import real_dots

PLANAR_START = "all vanishing directions lie in one plane:"
ABOUT = ("Neither sequence comes with a calibration or a pose, so no rotation error is reported: the reference "
         "is none, and only refusals are checked. The dots are given at the bench dot tracker's centroids in the "
         "first frame, `polarity: bright`, every dot declared in `coplanar_points`.")
CUBE_WHY = ("not built: a dots target is given in the log's first frame, where only the cube's front face is "
            "in view; the bottom face's dots come into view from about frame 45, at a grazing angle. The "
            "front-face target is refused as planar (below)")


def dots_doc(uv: dict[str, np.ndarray], o4: list[str], fams: list) -> dict:
    return {"kind": "dots", "frame": "first", "polarity": "bright",
            "points": {n: [round(float(u), 2), round(float(v), 2)] for n, (u, v) in uv.items()},
            "coplanar_points": o4 + [n for n in uv if n not in o4], "vanishing_families": fams}


def run(name: str, frames: list[np.ndarray], doc: dict, tmp: Path, modes=("per-frame", "causal")) -> dict:
    p = tmp / f"{name}_dots.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return {"name": name, "n_frames": len(frames), "target": p.name,
            "replay": real_dots.replay_statuses(frames, p, tmp, modes)}


def cube(root: Path, tmp: Path) -> dict:
    frames = real_dots.read_frames(root / "cube")
    names = list(real_dots.CUBE_CLICKS)
    dots = real_dots.track_dots(frames[:1], np.array([real_dots.CUBE_CLICKS[n] for n in names], float))
    fams = [[["d00", "d30"], ["d01", "d31"], ["d02", "d32"], ["d03", "d33"]],
            [["d00", "d03"], ["d10", "d13"], ["d20", "d23"], ["d30", "d33"]],
            [["d00", "d33"], ["d10", "d32"], ["d01", "d23"]],
            [["d30", "d03"], ["d20", "d02"], ["d31", "d13"]]]
    doc = dots_doc({n: dots[0, i] for i, n in enumerate(names)}, ["d00", "d30", "d33", "d03"], fams)
    return run("cube", frames, doc, tmp)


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
    L = ["| sequence | calibration | exit | accepted | statuses / message |", "|---|---|---|---|---|"]
    for r in runs:
        for mode, rp in r["replay"].items():
            if "statuses" in rp:
                ok = rp["statuses"].get("ok", 0)
                n = sum(rp["statuses"].values())
                sts = ", ".join(f"{k} {v}" for k, v in sorted(rp["statuses"].items()))
                L.append(f"| {r['name']} | {mode} | {rp['rc']} | {ok}/{n} ({100 * ok / max(n, 1):.0f} %) | {sts} |")
            else:
                L.append(f"| {r['name']} | {mode} | {rp['rc']} | – | {rp['error']} |")
    return L
