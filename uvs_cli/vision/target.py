"""Target model of SPEC §4: ChArUco boards, the coplanar points O_1..O_4, vanishing families.

A ``Target`` is a plain, picklable record (it crosses into detection worker processes); the
OpenCV board objects are built on demand and cached per process by ``cv_board``.

A target file may instead be ``kind: points`` (issue #8): named pixel points given once in one
frame of the log, tracked through it (vision.points), with the vanishing families given as point
pairs on lines parallel in 3-D. ``load_target`` returns a ``PointsTarget`` for those.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from itertools import combinations
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple

import cv2
import numpy as np

from uvs_cli.geometry.homography import DltSource, dlt_source
from uvs_cli.geometry.validity import SIGMA_PRIOR_PX
from uvs_cli.errors import TargetError, first_key, unknown_key
from uvs_cli.vision.target_file import PLANAR_DIRECTIONS, read_target_file
from uvs_cli.status import DesiredKind, TargetKindName

if TYPE_CHECKING:
    from uvs_cli.vision.faces_target import FacesTarget

AXES = ("rows", "cols", "diag", "antidiag")


@dataclass(frozen=True)
class BoardSpec:
    """One ChArUco board; marker ids ``first_marker_id .. first_marker_id + n_markers - 1``."""

    name: str
    squares: tuple[int, int]
    square_length: float
    marker_length: float
    first_marker_id: int
    dictionary: str

    @property
    def n_markers(self) -> int:
        return (self.squares[0] * self.squares[1]) // 2

    @property
    def n_corners(self) -> int:
        return (self.squares[0] - 1) * (self.squares[1] - 1)

    @property
    def size_m(self) -> tuple[float, float]:
        """Board extent (width, height) in metres."""
        return (self.squares[0] * self.square_length, self.squares[1] * self.square_length)

    def corner_row_col(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """SPEC §4: corner id k lies at row k // (sx-1), column k % (sx-1)."""
        ids = np.asarray(ids, dtype=int)
        return ids // (self.squares[0] - 1), ids % (self.squares[0] - 1)

    def corner_xy(self, ids: np.ndarray | None = None) -> np.ndarray:
        """(k,2) board-frame metres of chessboard corners (OpenCV board frame, origin top-left):
        rows of the board's table of every corner (_corner_table; a fresh array), the same
        numbers as computing them, for a fraction of the cost (a frame asks some twenty times)."""
        table = _corner_table(self)
        if ids is None:
            return table.copy()
        ids = np.asarray(ids, dtype=int)
        if ids.size and (ids.min() < 0 or ids.max() >= len(table)):   # not a corner of the board
            row, col = self.corner_row_col(ids)
            return np.stack([(col + 1) * self.square_length, (row + 1) * self.square_length], axis=1)
        return table[ids]

    def line_index(self, ids: np.ndarray, axis: str) -> np.ndarray:
        """Which line of family ``axis`` each corner lies on (equal index = same 3-D line)."""
        row, col = self.corner_row_col(ids)
        return {"rows": row, "cols": col, "diag": col - row, "antidiag": col + row}[axis]

    def axis_direction(self, axis: str) -> np.ndarray:
        """Board-frame direction (2,) of a family's lines, oriented towards increasing corner id
        order along a line (rows: +x, cols: +y, diag: +x+y, antidiag: +x-y)."""
        return {"rows": np.array([1.0, 0.0]), "cols": np.array([0.0, 1.0]),
                "diag": np.array([1.0, 1.0]), "antidiag": np.array([1.0, -1.0])}[axis]

    def dlt_source(self, ids: np.ndarray) -> DltSource:
        """The grid side of a homography DLT from these corners (n >= 4; geometry.homography
        .dlt_from), kept for the next frame that sees the same corners: every tracked frame of
        a segment does, and fits each board's homography three or four times."""
        return _dlt_source(self, np.asarray(ids, dtype=np.int64).tobytes())


@lru_cache(maxsize=64)
def _corner_table(spec: BoardSpec) -> np.ndarray:
    """(n_corners, 2) board metres of every chessboard corner of ``spec``, read-only."""
    row, col = spec.corner_row_col(np.arange(spec.n_corners))
    table = np.stack([(col + 1) * spec.square_length, (row + 1) * spec.square_length], axis=1)
    table.flags.writeable = False
    return table


@lru_cache(maxsize=256)
def _dlt_source(spec: BoardSpec, ids: bytes) -> DltSource:
    xy = spec.corner_xy(np.frombuffer(ids, dtype=np.int64))
    source = dlt_source(np.column_stack([xy, np.ones(len(xy))]))
    for a in (source.src, source.T, source.unit, source.S):
        a.flags.writeable = False             # shared by every caller
    return source


class Coplanar(NamedTuple):
    """O_1..O_4 of the paper: four chessboard corners of one board."""

    board_index: int
    corner_ids: tuple[int, int, int, int]


class Family(NamedTuple):
    """A set of lines parallel in 3-D: the lines of equal ``axis`` index on one board."""

    board_index: int
    axis: str


@dataclass(frozen=True)
class Target:
    path: str
    boards: tuple[BoardSpec, ...]
    coplanar: Coplanar
    families: tuple[Family, ...]
    sha256: str

    kind: ClassVar[str] = TargetKindName.CHARUCO
    # what the replay asks of a target kind (vision.target_kind.TargetKind)
    metric_plane: ClassVar[bool] = True      # boards of known size: the camera can be calibrated
    detected: ClassVar[bool] = True          # found in each image on its own (no given frame)
    named_points: ClassVar[bool] = False     # per-point states (tracked / redetected / lost)

    @property
    def planes(self) -> tuple[BoardSpec, ...]:
        """The metric planes (each with ``corner_xy``): the boards."""
        return self.boards

    def board_index(self, name: str) -> int:
        return [b.name for b in self.boards].index(name)

    def cv_board(self, i: int) -> cv2.aruco.CharucoBoard:
        return cv_board(self.boards[i])


@lru_cache(maxsize=64)
def cv_board(spec: BoardSpec) -> cv2.aruco.CharucoBoard:
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    ids = np.arange(spec.first_marker_id, spec.first_marker_id + spec.n_markers, dtype=np.int32)
    return cv2.aruco.CharucoBoard(spec.squares, spec.square_length, spec.marker_length,
                                  dictionary, ids)


@lru_cache(maxsize=64)
def dictionary_size(name: str) -> int:
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    return int(d.bytesList.shape[0])


def _fail(path: str, key: str, problem: str) -> TargetError:
    return TargetError(f"{path}: {key}: {problem}")


def _dictionary(path: str, key: str, value: object) -> str:
    if not isinstance(value, str) or not value.startswith("DICT_") or not hasattr(cv2.aruco, value):
        raise _fail(path, key, f"unknown cv2.aruco predefined dictionary {value!r}")
    return value


def _number(path: str, key: str, value: object, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise _fail(path, key, f"must be a number, got {value!r}")
    if positive and value <= 0:
        raise _fail(path, key, f"must be > 0, got {value!r}")
    return float(value)


def _integer(path: str, key: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail(path, key, f"must be an integer, got {value!r}")
    if value < minimum:
        raise _fail(path, key, f"must be >= {minimum}, got {value!r}")
    return value


def _board(path: str, i: int, raw: object, default_dict: str | None) -> BoardSpec:
    key = f"boards[{i}]"
    if not isinstance(raw, dict):
        raise _fail(path, key, "must be a mapping")
    # an unknown key first: a misspelt key is missing too, and its "did you mean" says more
    allowed = {"name", "squares", "square_length", "marker_length", "first_marker_id", "dictionary"}
    unknown = set(raw) - allowed
    if unknown:
        raise _fail(path, f"{key}.{first_key(unknown)}", unknown_key(unknown, allowed))
    for k in ("name", "squares", "square_length", "marker_length", "first_marker_id"):
        if k not in raw:
            raise _fail(path, f"{key}.{k}", "missing")
    name = raw["name"]
    if not isinstance(name, (str, int)) or str(name) == "":
        raise _fail(path, f"{key}.name", f"must be a non-empty string, got {name!r}")
    sq = raw["squares"]
    if not isinstance(sq, list) or len(sq) != 2:
        raise _fail(path, f"{key}.squares", f"must be [squares_x, squares_y], got {sq!r}")
    squares = (_integer(path, f"{key}.squares", sq[0], 3), _integer(path, f"{key}.squares", sq[1], 3))
    square = _number(path, f"{key}.square_length", raw["square_length"])
    marker = _number(path, f"{key}.marker_length", raw["marker_length"])
    if marker >= square:
        raise _fail(path, f"{key}.marker_length", f"must be < square_length ({square}), got {marker}")
    first = _integer(path, f"{key}.first_marker_id", raw["first_marker_id"], 0)
    if "dictionary" in raw:
        dname = _dictionary(path, f"{key}.dictionary", raw["dictionary"])
    elif default_dict is None:
        raise _fail(path, "dictionary", "missing (needed by board " + str(name) + ")")
    else:
        dname = default_dict
    spec = BoardSpec(str(name), squares, square, marker, first, dname)
    if first + spec.n_markers > dictionary_size(dname):
        raise _fail(path, f"{key}.first_marker_id",
                    f"ids {first}..{first + spec.n_markers - 1} exceed {dname} "
                    f"({dictionary_size(dname)} markers)")
    return spec


def _collinear(pts: np.ndarray, tol: float) -> bool:
    a, b, c = pts
    cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    return abs(cross) <= tol


def _coplanar(path: str, raw: object, boards: tuple[BoardSpec, ...]) -> Coplanar:
    if not isinstance(raw, dict):
        raise _fail(path, "coplanar_points", "missing or not a mapping")
    names = [b.name for b in boards]
    if str(raw.get("board")) not in names:
        raise _fail(path, "coplanar_points.board", f"unknown board {raw.get('board')!r} (boards: {names})")
    bi = names.index(str(raw["board"]))
    ids = raw.get("corner_ids")
    if not isinstance(ids, list) or len(ids) != 4:
        raise _fail(path, "coplanar_points.corner_ids", f"must be a list of 4 corner ids, got {ids!r}")
    n = boards[bi].n_corners
    for k in ids:
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < n:
            raise _fail(path, "coplanar_points.corner_ids",
                        f"corner id {k!r} out of range 0..{n - 1} of board {boards[bi].name}")
    if len(set(ids)) != 4:
        raise _fail(path, "coplanar_points.corner_ids", f"ids must be distinct, got {ids}")
    xy = boards[bi].corner_xy(np.array(ids))
    tol = 1e-9 * boards[bi].square_length ** 2
    for tri in combinations(range(4), 3):
        if _collinear(xy[list(tri)], tol):
            raise _fail(path, "coplanar_points.corner_ids",
                        f"corners {[ids[t] for t in tri]} are collinear: the pixel homography "
                        f"of O_1..O_4 would be undefined")
    return Coplanar(bi, tuple(int(k) for k in ids))


def _families(path: str, raw: object, boards: tuple[BoardSpec, ...]) -> tuple[Family, ...]:
    if not isinstance(raw, list) or not raw:
        raise _fail(path, "vanishing_families", "missing or not a list")
    names = [b.name for b in boards]
    fams: list[Family] = []
    for i, f in enumerate(raw):
        key = f"vanishing_families[{i}]"
        if not isinstance(f, dict):
            raise _fail(path, key, "must be a mapping {board, axis}")
        if str(f.get("board")) not in names:
            raise _fail(path, f"{key}.board", f"unknown board {f.get('board')!r} (boards: {names})")
        if f.get("axis") not in AXES:
            raise _fail(path, f"{key}.axis", f"must be one of {list(AXES)}, got {f.get('axis')!r}")
        fam = Family(names.index(str(f["board"])), f["axis"])
        if fam in fams:
            raise _fail(path, key, "duplicate family")
        fams.append(fam)
    # Directions of one plane share its vanishing line, so at most two per board can sit in a
    # set with no three collinear; four such vanishing points are the minimum of (11)-(16).
    per_board = [sum(1 for f in fams if f.board_index == b) for b in range(len(boards))]
    if len({f.board_index for f in fams}) == 1:
        raise _fail(path, "vanishing_families", f"{PLANAR_DIRECTIONS} (families: "
                    f"{', '.join(f'{boards[f.board_index].name} {f.axis}' for f in fams)})")
    if sum(min(c, 2) for c in per_board) < 4:
        raise _fail(path, "vanishing_families",
                    "need at least 4 families with no three on one board (a board's directions "
                    "have collinear vanishing points), e.g. rows+cols of two boards")
    return tuple(fams)


def load_target(path: str | Path) -> "Target | PointsTarget | FacesTarget":
    """Load and validate a SPEC §4 target file; every error names the file and the key.

    ``kind: charuco`` (the default) gives a ``Target``, ``kind: points`` a ``PointsTarget``,
    ``kind: dots`` a ``DotsTarget``, ``kind: faces`` a ``FacesTarget`` (vision.faces_target)."""
    p = str(path)
    raw, sha = read_target_file(path)
    kind = raw.get("kind", "charuco")
    if kind == TargetKindName.POINTS:
        return _points_target(p, raw, sha)
    if kind == TargetKindName.DOTS:
        return _dots_target(p, raw, sha)
    if kind == TargetKindName.FACES:
        from uvs_cli.vision.faces_target import parse_faces_target   # its modules only for a faces target

        return parse_faces_target(p, raw, sha)
    if kind != TargetKindName.CHARUCO:
        raise _fail(p, "kind", f"must be charuco, points, dots or faces, got {kind!r}")
    allowed = {"kind", "dictionary", "boards", "coplanar_points", "vanishing_families"}
    unknown = set(raw) - allowed
    if unknown:
        raise _fail(p, first_key(unknown), unknown_key(unknown, allowed))
    default_dict = _dictionary(p, "dictionary", raw["dictionary"]) if "dictionary" in raw else None
    braw = raw.get("boards")
    if not isinstance(braw, list) or not braw:
        raise _fail(p, "boards", "missing or not a non-empty list")
    boards = tuple(_board(p, i, b, default_dict) for i, b in enumerate(braw))
    names = [b.name for b in boards]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise _fail(p, f"boards[{i}].name", f"duplicate board name {n!r}")
    for i, j in combinations(range(len(boards)), 2):
        a, b = boards[i], boards[j]
        if a.dictionary == b.dictionary and (
                a.first_marker_id < b.first_marker_id + b.n_markers
                and b.first_marker_id < a.first_marker_id + a.n_markers):
            raise _fail(p, f"boards[{j}].first_marker_id",
                        f"marker ids overlap those of board {a.name} in {a.dictionary}")
    coplanar = _coplanar(p, raw.get("coplanar_points"), boards)
    families = _families(p, raw.get("vanishing_families"), boards)
    return Target(p, boards, coplanar, families, sha)


# ----------------------------------------------------------------------------------------------
# kind: points (issue #8)

PointPair = tuple[int, int]


@dataclass(frozen=True, eq=False)
class PointsTarget:
    """Named points given once in one frame (``frame``: "first", "last" or seconds from the log
    start).

    ``coplanar`` lists point indices on one 3-D plane: the first four are O_1..O_4 of the paper,
    any further ones join the fit of the pixel homography G (SPEC §2). Each family is a tuple of
    point-index pairs (a, b), each on a 3-D line, all lines of a family parallel in 3-D; a pair's
    order a -> b orients the family's direction. ``start`` is where tracking starts (a
    vision.points.Seed), set by the pre-pass that found the desired points
    (vision.points_prepass.prepare_points).
    """

    path: str
    names: tuple[str, ...]
    xy: tuple[tuple[float, float], ...]
    frame: str | float
    coplanar: tuple[int, ...]
    families: tuple[tuple[PointPair, ...], ...]
    sha256: str
    start: Any = field(default=None, repr=False)

    kind: ClassVar[str] = TargetKindName.POINTS
    sigma_prior_px: ClassVar[float] = SIGMA_PRIOR_PX   # a clicked point's σ against the true structure
    boards: ClassVar[tuple] = ()       # no ChArUco boards (config's simulation checks read this)
    planes: ClassVar[tuple] = ()       # no metric plane: pixels only
    metric_plane: ClassVar[bool] = False
    detected: ClassVar[bool] = False   # tracked from the frame it was given in
    named_points: ClassVar[bool] = True

    @property
    def n_points(self) -> int:
        return len(self.names)

    @property
    def points(self) -> np.ndarray:
        """(n,2) the given pixel positions, in ``names`` order."""
        return np.array(self.xy, float).reshape(-1, 2)

    @property
    def o_points(self) -> tuple[int, int, int, int]:
        """Indices of O_1..O_4."""
        return tuple(self.coplanar[:4])


def _pixel_collinear(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> bool:
    """Three pixels within a pixel (or 1 % of the triangle's longest side) of one line."""
    sides = [np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c)]
    longest = max(sides)
    if longest == 0:
        return True
    area2 = abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))
    return area2 / longest <= max(1.0, 0.01 * longest)


def _name_list(path: str, key: str, raw: object, index: dict[str, int], minimum: int) -> list[int]:
    if raw is None:  # absent or empty: a template's key the user has yet to fill in
        raise _fail(path, key, f"not filled in (the template leaves it to you: at least {minimum} "
                               f"point names)")
    if not isinstance(raw, list) or len(raw) < minimum:
        raise _fail(path, key, f"must be a list of at least {minimum} point names, got {raw!r}")
    out = []
    for n in raw:
        if str(n) not in index:
            raise _fail(path, key, f"unknown point {n!r} (points: {', '.join(index)})")
        out.append(index[str(n)])
    if len(set(out)) != len(out):
        raise _fail(path, key, f"names must be distinct, got {raw}")
    return out


def _points_target(p: str, raw: dict, sha256: str, extra: frozenset[str] = frozenset()) -> PointsTarget:
    allowed = {"kind", "frame", "points", "coplanar_points", "vanishing_families"} | extra
    unknown = set(raw) - allowed
    if unknown:
        raise _fail(p, first_key(unknown), unknown_key(unknown, allowed, f"kind: {raw.get('kind')}"))
    frame = raw.get("frame", "first")
    if frame not in (DesiredKind.FIRST, DesiredKind.LAST):
        if isinstance(frame, bool) or not isinstance(frame, (int, float)) or not np.isfinite(frame) \
                or frame < 0:
            raise _fail(p, "frame", f"must be first, last or seconds >= 0 from the log start, got {frame!r}")
        frame = float(frame)
    pts = raw.get("points")
    if not isinstance(pts, dict) or len(pts) < 4:
        raise _fail(p, "points", "missing or not a mapping of at least 4 named points {name: [u, v]}")
    names, xy = [], []
    for n, v in pts.items():
        key = f"points.{n}"
        if not isinstance(v, (list, tuple)) or len(v) != 2 or any(
                isinstance(c, bool) or not isinstance(c, (int, float)) or not np.isfinite(c) for c in v):
            raise _fail(p, key, f"must be [u, v] pixels, got {v!r}")
        names.append(str(n))
        xy.append((float(v[0]), float(v[1])))
    index = {n: i for i, n in enumerate(names)}
    if len(index) != len(names):
        raise _fail(p, "points", "duplicate point name")
    cop = _name_list(p, "coplanar_points", raw.get("coplanar_points"), index, 4)
    P = np.array(xy)
    for tri in combinations(range(4), 3):
        if _pixel_collinear(*P[[cop[t] for t in tri]]):
            raise _fail(p, "coplanar_points", f"points {[names[cop[t]] for t in tri]} are collinear: "
                        f"the pixel homography of O_1..O_4 would be undefined")
    fraw = raw.get("vanishing_families")
    if fraw is None:
        raise _fail(p, "vanishing_families", "not filled in (the template leaves it to you: four or "
                                             "more families, each two or more [a, b] pairs of point names)")
    if not isinstance(fraw, list) or not fraw:
        raise _fail(p, "vanishing_families", "missing or not a list")
    fams: list[tuple[PointPair, ...]] = []
    for i, f in enumerate(fraw):
        key = f"vanishing_families[{i}]"
        if not isinstance(f, list) or len(f) < 2:
            raise _fail(p, key, f"needs two or more point pairs [[a, b], [c, d], ...], got {f!r}")
        pairs = []
        for j, pair in enumerate(f):
            pk = f"{key}[{j}]"
            if not isinstance(pair, list) or len(pair) != 2:
                raise _fail(p, pk, f"must be a pair of point names [a, b], got {pair!r}")
            a, b = _name_list(p, pk, pair, index, 2)
            pairs.append((a, b))
        if len({frozenset(q) for q in pairs}) != len(pairs):
            raise _fail(p, key, "the same pair twice")
        fams.append(tuple(pairs))
    # every line of every family joins points declared on one plane: every direction lies in
    # it, whatever the images (a flat plate of dots, one face's points), so no set of families
    # can give R̄ and adding families would not help
    if all(i in set(cop) for f in fams for pair in f for i in pair):
        names_f = ", ".join(f"{names[f[0][0]]}-{names[f[0][1]]}" for f in fams)
        raise _fail(p, "vanishing_families", f"{PLANAR_DIRECTIONS} (families: {names_f}; every point "
                    f"of them is in coplanar_points)")
    if len(fams) < 4:
        raise _fail(p, "vanishing_families", f"need at least 4 families (four vanishing points), "
                    f"got {len(fams)}")
    return PointsTarget(p, tuple(names), tuple(xy), frame, tuple(cop), tuple(fams), sha256)


@dataclass(frozen=True, eq=False)
class DotsTarget(PointsTarget):
    """``kind: dots``: a points target whose every point is a dot (a printed disc, a dot of a
    calibration plate) of one ``polarity`` (dark on a lighter ground, or bright), followed by its
    grey-level centroid (vision.dots) instead of as a corner. Given in any frame, as points are."""

    polarity: str = "dark"

    kind: ClassVar[str] = TargetKindName.DOTS
    # σ believed for a dot's centroid against the true structure (vision.vanishing's validity
    # floor): a printed disc's centre, measured by its grey-level moments (rendered dots within
    # 0.05 px; twice that for a slanted disc's centroid bias), where a clicked point's is a guess
    # (SIGMA_PRIOR_PX, 0.5 px). On ViSP's cube/ the same frames pass either way, with the
    # eigenvalue rule's tolerance 5x tighter.
    sigma_prior_px: ClassVar[float] = 0.1


def _dots_target(p: str, raw: dict, sha256: str) -> DotsTarget:
    polarity = raw.get("polarity", "dark")
    if polarity not in ("dark", "bright"):
        raise _fail(p, "polarity", f"must be dark or bright, got {polarity!r}")
    t = _points_target(p, raw, sha256, frozenset({"polarity"}))
    return DotsTarget(t.path, t.names, t.xy, t.frame, t.coplanar, t.families, t.sha256, polarity=polarity)
