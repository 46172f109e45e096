"""``kind: faces`` targets (SPEC §4): planar textured patches of a real object.

A face is four pixel corners given in one frame of the log (``frame``: first, last or seconds
from the log start) and its size in metres along corners 0->1 and 1->2. Its metric frame puts
corner 0 at (0, 0), corner 1 at (w, 0), corner 2 at (w, h) and corner 3 at (0, h), so the
homography H of the face maps metres (x, y, 1) to pixels. Families are in-plane directions of
one face (``rows`` 0->1, ``cols`` 1->2, ``diag`` 0->2, ``antidiag`` 3->1), whose vanishing
points are H (d, 0) (vision.faces.face_vanishing_point); O_1..O_4 are one face's corners.

A ``FaceSpec`` also serves as the metric grid of a "board" for the estimators that take boards
(``corner_xy``): a face is a board whose corners are texture points.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import numpy as np

from uvs_cli.errors import TargetError, first_key, shown, unknown_key
from uvs_cli.status import TargetKindName
from uvs_cli.vision.target_file import PLANAR_DIRECTIONS, read_target_file

AXES = ("rows", "cols", "diag", "antidiag")
GRID = 3     # virtual "board corners" of a face: a GRID x GRID lattice including its corners
KEYS = {"kind", "frame", "faces", "coplanar_points", "vanishing_families"}
FACE_KEYS = {"name", "corners", "size"}


@dataclass(frozen=True)
class FaceSpec:
    """One face: its given pixel corners (4,2) in the target's frame and its size (w, h) m."""

    name: str
    corners: tuple[tuple[float, float], ...]
    size: tuple[float, float]

    @property
    def corners_px(self) -> np.ndarray:
        return np.array(self.corners, float).reshape(4, 2)

    @property
    def corners_m(self) -> np.ndarray:
        """(4,2) the corners in the face's metric frame, in the given order."""
        w, h = self.size
        return np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])

    def axis_direction(self, axis: str) -> np.ndarray:
        """Metric in-plane direction (2,) of a family: rows 0->1, cols 1->2, diag 0->2,
        antidiag 3->1 (the corner-to-corner vectors, so a diagonal of a non-square face is its
        real diagonal)."""
        w, h = self.size
        return {"rows": np.array([w, 0.0]), "cols": np.array([0.0, h]),
                "diag": np.array([w, h]), "antidiag": np.array([w, -h])}[axis]

    # -- the face as a board of GRID x GRID texture points (ids row-major) -------------------
    @property
    def n_corners(self) -> int:
        return GRID * GRID

    def corner_xy(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(k,2) metres of virtual grid point ids (row-major over a GRID x GRID lattice spanning
        the face, corners included)."""
        ids = np.arange(self.n_corners) if ids is None else np.asarray(ids, int)
        w, h = self.size
        row, col = ids // GRID, ids % GRID
        return np.stack([col * w / (GRID - 1), row * h / (GRID - 1)], axis=1)


class FaceFamily(NamedTuple):
    """A set of parallel 3-D lines: direction ``axis`` of face ``face_index``."""

    face_index: int
    axis: str


@dataclass(frozen=True, eq=False)
class FacesTarget:
    path: str
    faces: tuple[FaceSpec, ...]
    frame: str | float                 # "first" | "last" | seconds from the log start
    coplanar: int                      # face whose corners are O_1..O_4
    families: tuple[FaceFamily, ...]
    sha256: str
    # the replay tracker's seed (vision.faces_prepass.FacesSeed), when ``frame`` is not the first
    start: Any = field(default=None, repr=False)
    # per face, from when (s) it has stayed lost on the way from the given frame to the desired
    # one (the pre-pass's), and whether that way runs back in time
    desired_lost_since: tuple[float | None, ...] = field(default=(), repr=False)
    desired_lost_back: bool = field(default=False, repr=False)

    kind: ClassVar[str] = TargetKindName.FACES
    boards: ClassVar[tuple] = ()       # no ChArUco boards
    metric_plane: ClassVar[bool] = True   # faces of known size: the camera can be calibrated
    detected: ClassVar[bool] = False      # tracked from the frame they were given in
    named_points: ClassVar[bool] = False

    @property
    def planes(self) -> tuple[FaceSpec, ...]:
        """The metric planes (each with ``corner_xy``, its lattice): the faces."""
        return self.faces

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.faces)

    def face_index(self, name: str) -> int:
        return list(self.names).index(name)


def _fail(path: str, key: str, problem: str) -> TargetError:
    return TargetError(f"{path}: {key}: {problem}")


def _number(v: object) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and bool(np.isfinite(v))


def _pixel_collinear(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> bool:
    """Three pixels within a pixel (or 1 % of the triangle's longest side) of one line."""
    longest = max(np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c))
    if longest == 0:
        return True
    area2 = abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))
    return area2 / longest <= max(1.0, 0.01 * longest)


def _convex(q: np.ndarray) -> bool:
    """The quadrilateral q (4,2), in order, is convex (every turn the same way): a face seen in
    perspective always is, so anything else is corners out of order."""
    e = np.roll(q, -1, axis=0) - q
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    return bool(np.all(cross > 0) or np.all(cross < 0))


def _face(path: str, i: int, raw: object) -> FaceSpec:
    key = f"faces[{i}]"
    if not isinstance(raw, dict):
        raise _fail(path, key, "must be a mapping {name, corners, size}")
    # an unknown key first: a misspelt key is missing too, and its "did you mean" says more
    unknown = set(raw) - FACE_KEYS
    if unknown:
        raise _fail(path, f"{key}.{first_key(unknown)}", unknown_key(unknown, FACE_KEYS))
    for k in sorted(FACE_KEYS):
        if k not in raw:
            raise _fail(path, f"{key}.{k}", "missing")
    name = raw["name"]
    if not isinstance(name, (str, int)) or isinstance(name, bool) or str(name) == "":
        raise _fail(path, f"{key}.name", f"must be a non-empty string, got {name!r}")
    c = raw["corners"]
    if not isinstance(c, list) or len(c) != 4 or any(
            not isinstance(p, (list, tuple)) or len(p) != 2 or not all(_number(v) for v in p) for p in c):
        raise _fail(path, f"{key}.corners", f"must be four [u, v] pixel corners in order, got {c!r}")
    q = np.array(c, float)
    for tri in combinations(range(4), 3):
        if _pixel_collinear(*q[list(tri)]):
            raise _fail(path, f"{key}.corners", f"corners {list(tri)} are collinear: the face's "
                        f"homography would be undefined")
    if not _convex(q):
        raise _fail(path, f"{key}.corners", "the corners do not go round the face in order "
                    "(the quadrilateral is not convex)")
    s = raw["size"]
    if not isinstance(s, list) or len(s) != 2 or not all(_number(v) and v > 0 for v in s):
        raise _fail(path, f"{key}.size", f"must be [width, height] in metres (> 0) along corners "
                    f"0->1 and 1->2, got {s!r}")
    return FaceSpec(str(name), tuple((float(u), float(v)) for u, v in q), (float(s[0]), float(s[1])))


def _frame(path: str, raw: object) -> str | float:
    if raw in ("first", "last"):
        return str(raw)
    if not _number(raw) or raw < 0:
        raise _fail(path, "frame", f"must be first, last or seconds >= 0 from the log start, got {raw!r}")
    return float(raw)


def _face_ref(path: str, key: str, raw: object, names: list[str], allowed: set[str]) -> int:
    """The face a mapping {face: NAME, ...} names; its keys other than ``allowed`` refused first
    (a misspelt face key is missing too, and the "did you mean" says more)."""
    if not isinstance(raw, dict):
        raise _fail(path, key, "must be a mapping {face: NAME" + (", axis: AXIS}" if "famil" in key else "}"))
    unknown = set(raw) - allowed
    if unknown:
        raise _fail(path, f"{key}.{first_key(unknown)}", unknown_key(unknown, allowed))
    if "face" not in raw:
        raise _fail(path, f"{key}.face", "missing")
    if str(raw["face"]) not in names:
        raise _fail(path, f"{key}.face", f"unknown face {shown(raw['face'])} (faces: {', '.join(names)})")
    return names.index(str(raw["face"]))


def _families(path: str, raw: object, names: list[str]) -> tuple[FaceFamily, ...]:
    if not isinstance(raw, list) or not raw:
        raise _fail(path, "vanishing_families", "missing or not a list")
    fams: list[FaceFamily] = []
    for i, f in enumerate(raw):
        key = f"vanishing_families[{i}]"
        fi = _face_ref(path, key, f, names, {"face", "axis"})
        if f.get("axis") not in AXES:
            raise _fail(path, f"{key}.axis", f"must be one of {', '.join(AXES)}, got {f.get('axis')!r}")
        fam = FaceFamily(fi, f["axis"])
        if fam in fams:
            raise _fail(path, key, "duplicate family")
        fams.append(fam)
    # a face's directions share its vanishing line: no three of the four vanishing points of
    # (11)-(16) may come from one face, so at most two count per face
    per_face = [sum(1 for f in fams if f.face_index == k) for k in range(len(names))]
    if len({f.face_index for f in fams}) == 1:
        raise _fail(path, "vanishing_families", f"{PLANAR_DIRECTIONS} (families: "
                    f"{', '.join(f'{names[f.face_index]} {f.axis}' for f in fams)})")
    if sum(min(c, 2) for c in per_face) < 4:
        raise _fail(path, "vanishing_families", "need at least 4 families with at most two counted "
                    "per face (a face's directions have collinear vanishing points), e.g. two "
                    "directions of each of two faces")
    return tuple(fams)


def parse_faces_target(path: str, raw: dict, sha256: str) -> FacesTarget:
    """Validate a ``kind: faces`` mapping (already read from YAML file ``path``); every error
    is one line naming the file and the key."""
    unknown = set(raw) - KEYS
    if unknown:
        raise _fail(path, first_key(unknown), unknown_key(unknown, KEYS, "kind: faces"))
    frame = _frame(path, raw.get("frame", "first"))
    fraw = raw.get("faces")
    if not isinstance(fraw, list) or not fraw:
        raise _fail(path, "faces", "missing or not a non-empty list of faces")
    faces = tuple(_face(path, i, f) for i, f in enumerate(fraw))
    names = [f.name for f in faces]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise _fail(path, f"faces[{i}].name", f"duplicate face name {shown(n)}")
    craw = raw.get("coplanar_points")
    if craw is None:
        raise _fail(path, "coplanar_points", "missing (give {face: NAME}: its corners are O_1..O_4)")
    cop = _face_ref(path, "coplanar_points", craw, names, {"face"})
    families = _families(path, raw.get("vanishing_families"), names)
    return FacesTarget(path, faces, frame, cop, families, sha256)


def load_faces_target(path: str | Path) -> FacesTarget:
    """Read and validate a ``kind: faces`` target file."""
    p = str(path)
    raw, sha = read_target_file(path)
    if raw.get("kind") != "faces":
        raise _fail(p, "kind", f"must be faces, got {raw.get('kind')!r}")
    return parse_faces_target(p, raw, sha)
