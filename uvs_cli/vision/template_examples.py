"""The example ``coplanar_points`` and ``vanishing_families`` lines of a points template (written
by `uvs annotate` and `uvs init`), chosen from the points' own image positions so that they are
likely right, not just well-formed: nothing in one image says which points share a plane, so
they stay commented suggestions for the user to check on the PNG.

A grid is what a textured face shows: the example O_1..O_4 are the most compact
parallelogram-like four points (a cell of a checker, which lies on one plane; four points
straddling a crease are foreshortened differently on the two faces, so they are no
parallelogram), in order around the cell. A cell's opposite sides are parallel in 3-D, so each
family starts with one pair of opposite sides, oriented alike, and gets a third pair where the
grid goes on: the next row (or column) of points, found within a fraction of a side of where
the cell repeated puts it.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

NEIGHBOURS = 10        # a cell is sought among each point's nearest points (a ring of dots, whose
                       # inner points are missing, has its cells' corners further than the 6th)
MIN_SHAPE = 0.08       # least (smallest triangle area / diameter²) of a cell: 0.25 for a square
PARALLELOGRAM_WEIGHT = 4.0  # how much a cell's departure from a parallelogram counts against it
# a cell whose opposite sides differ by more than this share of its diameter is no example: its
# "families" would pair a row with a diagonal (a grid cell seen in perspective departs by a few
# per cent; on ViSP cube/'s ring of dots the best of six neighbours departed by 33 %)
MAX_DEFECT = 0.15
REPEAT_TOLERANCE = 0.3  # a third pair's points lie within this fraction of a side of the prediction
CANDIDATE_CELLS = 10   # the most compact cells among which the one with most third pairs is taken


def _ordered(xy: np.ndarray, quad: tuple[int, ...]) -> list[int]:
    """The four indices in order around their centroid (a convex cell p0 p1 p2 p3)."""
    c = xy[list(quad)].mean(axis=0)
    return sorted(quad, key=lambda i: float(np.arctan2(*(xy[i] - c)[::-1])))


def _cross(u: np.ndarray, v: np.ndarray) -> float:
    return float(u[0] * v[1] - u[1] * v[0])


def _cell_score(xy: np.ndarray, cell: list[int]) -> float | None:
    """Diameter x (1 + departure from a parallelogram), None when three points are near one line
    or it is too far from a parallelogram (MAX_DEFECT)."""
    p = xy[cell]
    diameter = max(float(np.linalg.norm(a - b)) for a, b in combinations(p, 2))
    if diameter == 0:
        return None
    smallest = min(abs(_cross(b - a, c - a)) / 2 for a, b, c in combinations(p, 3))
    if smallest / diameter ** 2 < MIN_SHAPE:
        return None
    defect = float(np.linalg.norm((p[1] - p[0]) - (p[2] - p[3]))) / diameter
    if defect > MAX_DEFECT:
        return None
    return diameter * (1 + PARALLELOGRAM_WEIGHT * defect)


def example_cell(xy: np.ndarray, usable: np.ndarray) -> list[int] | None:
    """Indices of the example O_1..O_4 (among ``usable`` points), None when no four will do:
    of the CANDIDATE_CELLS best cells, the one whose grid repeats on most sides (its families
    then get their third pair), the best first."""
    idx = np.flatnonzero(usable)
    if len(idx) < 4:
        return None
    pts = xy[idx]
    scored: dict[tuple[int, ...], float] = {}
    scored_cells: dict[tuple[int, ...], list[int]] = {}
    for k in range(len(idx)):
        near = np.argsort(np.linalg.norm(pts - pts[k], axis=1))[1: NEIGHBOURS + 1]
        for three in combinations(near, 3):
            cell = _ordered(pts, (k, *three))
            score = _cell_score(pts, cell)
            key = tuple(sorted(cell))
            if score is not None and key not in scored:
                scored[key] = score
                scored_cells[key] = cell
    if not scored:
        return None
    ranked = sorted(scored, key=scored.__getitem__)[:CANDIDATE_CELLS]
    ones = np.ones(len(idx), bool)
    best = max(ranked, key=lambda key: (sum(map(len, example_families(pts, ones, scored_cells[key]))),
                                        -scored[key]))
    return [int(idx[i]) for i in scored_cells[best]]


def _repeat(xy: np.ndarray, free: set[int], a: int, b: int, step: np.ndarray) -> tuple[int, int] | None:
    """The pair of free points where (a, b) moved by ``step`` puts them, or None."""
    side = float(np.linalg.norm(xy[b] - xy[a]))
    found = []
    for i in (a, b):
        want = xy[i] + step
        cand = sorted(free, key=lambda j: float(np.linalg.norm(xy[j] - want)))
        if not cand or np.linalg.norm(xy[cand[0]] - want) > REPEAT_TOLERANCE * side:
            return None
        found.append(cand[0])
    return (found[0], found[1]) if found[0] != found[1] else None


def example_families(xy: np.ndarray, usable: np.ndarray, cell: list[int]) -> list[list[tuple[int, int]]]:
    """Two example families of pairs (indices) from the cell: its two pairs of opposite sides,
    each with a third pair where the grid repeats, when the points have one."""
    p0, p1, p2, p3 = cell
    free = set(np.flatnonzero(usable).tolist()) - set(cell)
    families = []
    for (a, b), (c, d) in (((p0, p1), (p3, p2)), ((p0, p3), (p1, p2))):
        pairs = [(a, b), (c, d)]
        for base, step in (((c, d), xy[c] - xy[a]), ((a, b), xy[a] - xy[c])):
            third = _repeat(xy, free, *base, step)
            if third is not None:
                pairs.append(third)
                free -= set(third)
                break
        families.append(pairs)
    return families


def example_lines(names: list[str], xy: np.ndarray, usable: np.ndarray) -> list[str]:
    """The commented example lines of the template (YAML once uncommented)."""
    cell = example_cell(np.asarray(xy, float), np.asarray(usable, bool))
    if cell is None:
        return ["# coplanar_points: [NAME, NAME, NAME, NAME]   # four of the points above, on one plane",
                "# vanishing_families:   # each: two or more [a, b] pairs on lines parallel in 3-D",
                "#   - [[NAME, NAME], [NAME, NAME]]", "#   - ..."]
    fams = example_families(np.asarray(xy, float), np.asarray(usable, bool), cell)
    lines = ["# for example (four neighbours that look like one cell of a grid: check on the PNG that",
             "# they are on one plane, and that each family's pairs lie on lines parallel in 3-D):",
             f"# coplanar_points: [{', '.join(names[i] for i in cell)}]", "# vanishing_families:"]
    lines += ["#   - [" + ", ".join(f"[{names[a]}, {names[b]}]" for a, b in f) + "]" for f in fams]
    return lines + ["#   - ..."]
