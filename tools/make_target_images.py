"""Make docs/img/faces_target.png and docs/img/dots_target.png from rendered scenes, and check
that the commands docs/targets.md shows take each scene from `uvs annotate` to a valid replay.

    python tools/make_target_images.py [--out docs/img] [--keep DIR]

Scenes: the shaded cube (each face its own texture and brightness) for faces; the same cube
printed with bright dots on dark faces for dots. Both are logs of 30 frames of a camera
turning round the cube (sim.render_box.turn_poses). For the dots target, the coplanar points
and families are filled in by matching the proposed dots to the true ones: the top face's
columns and diagonals, the right face's columns and diagonals (no three of those directions on
one plane). Prints each replay's valid frames; exits 1 when one is not all valid.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

from uvs_cli.sim.render_box import Box, DotTexture, turn_poses, write_box_log
from uvs_cli.sim.render_dots import shaded_box

A = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
POSES = dict(start_deg=41.0, end_deg=49.0)
N = 30
CELLS = 4


def _uvs(*args: str, cwd: Path) -> str:
    r = subprocess.run([sys.executable, "-m", "uvs_cli", *args], cwd=cwd, capture_output=True, text=True)
    if r.returncode not in (0, 1):
        raise SystemExit(f"uvs {' '.join(args)}: exit {r.returncode}: {r.stderr.strip()}")
    print(f"$ uvs {' '.join(args)}\n{r.stdout.strip()}")
    return r.stdout


def dotted_box() -> Box:
    grounds = {"top": 60, "front": 40, "right": 20}
    return Box(textures=tuple((f, DotTexture(CELLS, 0.18, grounds.get(f, 30), 235))
                              for f in ("top", "front", "right", "back", "left", "bottom")))


def _true_dots(box: Box, face: str, R: np.ndarray, t: np.ndarray) -> dict[tuple[int, int], np.ndarray]:
    O, U, V = box.face_world(face)
    out = {}
    for i in range(CELLS):
        for j in range(CELLS):
            X = R @ (O + U * (i + 0.5) / CELLS + V * (j + 0.5) / CELLS) + t
            p = A @ X
            out[(i, j)] = p[:2] / p[2]
    return out


def complete_dots(path: Path, box: Box) -> None:
    """Fill in coplanar_points and vanishing_families of the proposed dots target."""
    doc = yaml.safe_load(path.read_text())
    names = list(doc["points"])
    xy = np.array(list(doc["points"].values()), float)
    R, t = turn_poses(N, box=box, **POSES)[0]

    def name(face: str, i: int, j: int) -> str | None:
        """The proposed dot at true dot (i, j) of the face, None when it was not proposed."""
        d = np.linalg.norm(xy - _true_dots(box, face, R, t)[(i, j)], axis=1)
        return names[int(np.argmin(d))] if d.min() <= 1.0 else None

    n = CELLS - 1
    diag = [((i, j), (i + k, j + k)) for k in (n, n - 1) for i in range(CELLS - k) for j in range(CELLS - k)]
    families = []
    for f in ("top", "right"):
        for pairs in ([((i, 0), (i, n)) for i in range(CELLS)], diag):
            named = [[name(f, *a), name(f, *b)] for a, b in pairs]
            families.append([p for p in named if None not in p])
    doc["coplanar_points"] = [name("top", *ij) for ij in ((0, 0), (n, 0), (n, n), (0, n))]
    if None in doc["coplanar_points"] or min(map(len, families)) < 2:
        raise SystemExit("too few of the top and right faces' dots were proposed")
    doc["vanishing_families"] = families
    path.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "img")
    ap.add_argument("--keep", type=Path, help="Work in this folder (kept) instead of a temporary one.")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp())
    work.mkdir(parents=True, exist_ok=True)
    ok = True
    try:
        box = shaded_box()
        write_box_log(work / "box.mcap", turn_poses(N, box=box, **POSES), A, SIZE, box=box)
        _uvs("annotate", "box.mcap", "--kind", "faces", "-o", "box.target.yaml", "--force", cwd=work)
        text = (work / "box.target.yaml").read_text()
        (work / "box.target.yaml").write_text(text.replace("size: [W, H]", f"size: [{box.side}, {box.side}]"))
        _uvs("init", "box.mcap", "--target", "box.target.yaml", "-o", "box.uvs.yaml", "--force", cwd=work)
        out = _uvs("replay", "box.mcap", "-c", "box.uvs.yaml", "-o", "box.uvs.mcap", "--force", cwd=work)
        ok &= f"│ {N} " in out.split("valid", 1)[1][:40]
        shutil.copy(work / "box.target.png", args.out / "faces_target.png")

        dots = dotted_box()
        write_box_log(work / "dots.mcap", turn_poses(N, box=dots, **POSES), A, SIZE, box=dots)
        _uvs("annotate", "dots.mcap", "--kind", "dots", "--max-corners", "48", "-o", "dots.target.yaml",
             "--force", cwd=work)
        shutil.copy(work / "dots.target.png", args.out / "dots_target.png")
        complete_dots(work / "dots.target.yaml", dots)
        _uvs("init", "dots.mcap", "--target", "dots.target.yaml", "-o", "dots.uvs.yaml", "--force", cwd=work)
        out = _uvs("replay", "dots.mcap", "-c", "dots.uvs.yaml", "-o", "dots.uvs.mcap", "--force", cwd=work)
        ok &= f"│ {N} " in out.split("valid", 1)[1][:40]
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    print(f"wrote {args.out / 'faces_target.png'} and {args.out / 'dots_target.png'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
