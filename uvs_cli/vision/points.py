"""Tracking the named points of a ``kind: points`` target through a log (issue #8).

The points are given once, in one frame, and there each is pulled onto the nearest corner within
``CLICK_MAX_PX`` (``snap_to_corners``); a point with no corner that near, or two about as near,
is refused with a ValueError naming it. From there each point is carried frame to frame by
pyramidal Lucas–Kanade (cv2.calcOpticalFlowPyrLK) and checked:

- forward–backward: tracking the result back to the previous frame must land within
  ``FB_MAX_PX`` of where it started (LK's own failure flag counts as this failure too);
- it must stay inside the image (``BORDER_PX`` from the edge, room for the re-centring window);
- appearance: the patches around it in both frames must correlate (NCC >= ``NCC_MIN``);
- on the structure: every point must stay within ``STRUCT_MAX_PX`` of where the rigid structure
  of the others puts it (``Structure``: plane + parallax against the frame the points were given
  in): a coplanar point through the homography of the coplanar points (RANSAC, five or more),
  any other through that homography plus its parallax along the epipole, its parallax
  constant ρ learnt while it was tracked. Drift against the given frame therefore cannot build
  up past that bound, and a point that slid onto an occluding edge or the background is caught
  however alike the patches look.

A point that passes is re-centred on the nearest corner (cv2.cornerSubPix in a small window) and
then re-anchored: its look in the frame it was given in, warped to the current view (through G
for a coplanar point, through the local affine map of its nearest tracked points otherwise), is
found again near it by LK (``reanchor``). Tracking against the given frame instead of the
previous one is what keeps real texture from drifting: on the castel tower's front face (30 real
frames), the homography RMS of 13 tracked points stays at 0.13–0.7 px, against up to 2.3 px
(max 5.2 px) tracking frame to frame only. A point that fails is lost, with the reason. Every frame a lost
point is predicted from the others — through the homography of its plane (coplanar points) or the
most common motion of all tracked points since it was last seen (the median displacement) — and
tracked again from the last frame it was seen in, starting at the prediction; it is recovered
when it passes the same checks and lands near the prediction.

``Tracker`` (vision.track) runs a ``PointTracker`` for a points target, so the pipeline's
sequential loop needs nothing new; ``vision.points_prepass.prepare_points`` is the pre-pass that
finds the desired positions (from the frame the points are given in) and the state the replay's
tracker starts from.
"""

from __future__ import annotations

import copy
import zlib
from dataclasses import dataclass, field

import cv2
import numpy as np

from uvs_cli.status import LostReason, PointState
from uvs_cli.vision.detect import BoardCorners, FrameCorners, as_gray
from uvs_cli.vision.target import PointsTarget

_LK = dict(winSize=(21, 21), maxLevel=3,
           criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
_SUBPIX_CRIT = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.001)
SUBPIX_HALF_MAX = 5      # cornerSubPix window half-size (11x11), smaller where points crowd
FB_MAX_PX = 1.0          # forward–backward disagreement above this: LK lost the point
NCC_MIN = 0.7            # patch correlation below this: it is not the same thing any more
PATCH = 11               # side of the correlated patch (pixels)
BORDER_PX = 7            # closer to the edge than this: the point has left the image
SUBPIX_MAX_SHIFT = 2.0   # a re-centring moving further than this found another corner: keep LK
PLANE_MAX_PX = 2.0       # coplanar point further than this from its plane's prediction: outlier
RECOVER_PLANE_PX = 3.0   # a recovered point must land this close to its prediction ...
RECOVER_MOTION_PX = 8.0  # ... or this close when predicted by the common motion
REDETECT_SNAP_PX = 1.5   # a corner this close to the structure's prediction ...
REDETECT_NCC_MIN = 0.8   # ... that correlates this well with the point as given: found again

CLICK_MAX_PX = 8.5       # a given point is pulled onto a corner at most this far away ...
CLICK_AMBIGUOUS_PX = 2.0 # ... refused when a second corner is within this much of as near
CORNER_QUALITY = 0.001   # a corner: min-eigenvalue response >= this x the frame's strongest
_PEAK_SUBPIX_CRIT = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.001)
SUBPIX_HALF_MAX = 5      # cornerSubPix window half-size (11x11), smaller where points crowd

REASONS = tuple(LostReason)
STATES = tuple(PointState)


@dataclass(frozen=True)
class PointCorners(FrameCorners):
    """Tracked points of one frame as a FrameCorners with one pseudo-board: ids are point
    indices (target order) of the points tracked in this frame; ``lost[i]`` says why point i is
    not ("" when tracked); ``state[i]`` is "tracked" (carried from the previous frame),
    "redetected" (found again this frame, where the others put it) or "lost"."""

    lost: tuple[str, ...] = ()
    state: tuple[str, ...] = ()

    @property
    def points(self) -> BoardCorners:
        return self.boards[0]

    def positions(self, n: int) -> np.ndarray:
        """(n,2) every point's position, NaN where lost."""
        out = np.full((n, 2), np.nan)
        b = self.boards[0]
        out[b.ids] = b.xy
        return out


@dataclass
class _Point:
    xy: np.ndarray | None            # current position; None while lost
    reason: str = ""                 # why lost
    state: PointState = PointState.TRACKED
    ref_gray: np.ndarray | None = None   # the last frame it was tracked in ...
    ref_xy: np.ndarray | None = None     # ... its position there
    ref_all: np.ndarray | None = None    # ... and every point's position there (NaN = lost)
    anchor_gray: np.ndarray | None = None  # the frame it was given in, and its position there
    anchor_xy: np.ndarray | None = None


@dataclass
class TrackState:
    """Everything a PointTracker carries from one frame to the next (copyable)."""

    prev: np.ndarray | None = None
    points: list[_Point] = field(default_factory=list)
    structure: "Structure | None" = None

    def clone(self) -> "TrackState":
        return TrackState(self.prev, [copy.copy(p) for p in self.points],
                          self.structure.clone() if self.structure is not None else None)


ImageKey = tuple[tuple[int, ...], int]


def image_key(gray: np.ndarray) -> ImageKey:
    """A grey image's shape and CRC-32: how a frame the pre-pass tracked is known again."""
    g = np.ascontiguousarray(gray)
    return (tuple(g.shape), zlib.crc32(g.data.cast("B")))


@dataclass
class Seed:
    """Where a PointTracker starts when the points were tracked from the desired frame by the
    pre-pass (vision.points_prepass): the state on the desired frame (``given``, whose image has
    the key ``given_key``), and the points of the frames before it, tracked back from it
    (``before``, by image key). A frame with one of these keys gets those points; the frames
    after the desired one are tracked forwards from ``given``."""

    given: TrackState
    given_key: ImageKey
    before: dict[ImageKey, PointCorners] = field(default_factory=dict)


def _inside(xy: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    xy = np.asarray(xy, float).reshape(-1, 2)
    return (np.isfinite(xy).all(axis=1) & (xy[:, 0] >= BORDER_PX) & (xy[:, 1] >= BORDER_PX)
            & (xy[:, 0] <= w - 1 - BORDER_PX) & (xy[:, 1] <= h - 1 - BORDER_PX))


def _ncc(g0: np.ndarray, p0: np.ndarray, g1: np.ndarray, p1: np.ndarray) -> float:
    a = cv2.getRectSubPix(g0, (PATCH, PATCH), (float(p0[0]), float(p0[1]))).astype(np.float64)
    b = cv2.getRectSubPix(g1, (PATCH, PATCH), (float(p1[0]), float(p1[1]))).astype(np.float64)
    a, b = a - a.mean(), b - b.mean()
    d = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / d) if d > 0 else 0.0


def _lk(g0: np.ndarray, g1: np.ndarray, p0: np.ndarray, guess: np.ndarray | None = None
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p1 (k,2), ok (k,), fb (k,)): forward LK g0 -> g1 (from ``guess`` when given) and back."""
    q0 = p0.astype(np.float32).reshape(-1, 1, 2)
    if guess is None:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(g0, g1, q0, None, **_LK)
    else:
        p1, st, _ = cv2.calcOpticalFlowPyrLK(g0, g1, q0, guess.astype(np.float32).reshape(-1, 1, 2).copy(),
                                             flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **_LK)
    pb, stb, _ = cv2.calcOpticalFlowPyrLK(g1, g0, p1, q0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **_LK)
    fb = np.linalg.norm((pb - q0).reshape(-1, 2), axis=1)
    ok = (st.ravel() == 1) & (stb.ravel() == 1) & np.isfinite(fb)
    return p1.reshape(-1, 2).astype(np.float64), ok, fb


def half_windows(xy: np.ndarray) -> np.ndarray:
    """Per point, the cornerSubPix window half-size: SUBPIX_HALF_MAX, or less where another
    point is nearer than two windows (a neighbouring corner inside the window pulls the
    refinement off), at least 2."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    np.fill_diagonal(d, np.inf)
    d = np.where(np.isfinite(d), d, np.inf).min(axis=1) if len(xy) > 1 else np.full(len(xy), np.inf)
    return np.clip(np.floor((d - 1) / 2), 2, SUBPIX_HALF_MAX).astype(int)


def _subpix(gray: np.ndarray, xy: np.ndarray, half) -> np.ndarray:
    xy = np.asarray(xy, float).reshape(-1, 2)
    half = np.broadcast_to(np.asarray(half, int), (len(xy),))
    out = xy.copy()
    for h in np.unique(half):
        sel = half == h
        ref = cv2.cornerSubPix(gray, xy[sel].astype(np.float32).reshape(-1, 1, 2).copy(),
                               (int(h), int(h)), (-1, -1), _SUBPIX_CRIT)
        out[sel] = ref.reshape(-1, 2)
    return out


def recentre(gray: np.ndarray, xy: np.ndarray, half=SUBPIX_HALF_MAX) -> np.ndarray:
    """Re-centre on the nearest corner (cv2.cornerSubPix, window half-size ``half`` per point);
    a point whose refinement runs off further than SUBPIX_MAX_SHIFT keeps its position (it did
    not sit on a corner)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if len(xy) == 0:
        return xy
    ref = _subpix(gray, xy, half)
    moved = np.linalg.norm(ref - xy, axis=1)
    return np.where((moved <= SUBPIX_MAX_SHIFT)[:, None] & np.isfinite(ref), ref, xy)


def _corner_peaks(lam: np.ndarray, xy: np.ndarray, floor: float) -> np.ndarray:
    """(k,2) pixel positions of the local maxima of the corner response ``lam`` within
    CLICK_MAX_PX of ``xy`` and at least ``floor``."""
    h, w = lam.shape
    r = int(np.ceil(CLICK_MAX_PX)) + 1
    x0, y0 = int(round(xy[0])), int(round(xy[1]))
    ya, yb, xa, xb = max(0, y0 - r), min(h, y0 + r + 1), max(0, x0 - r), min(w, x0 + r + 1)
    win = lam[ya:yb, xa:xb]
    ys, xs = np.mgrid[ya:yb, xa:xb]
    peak = (win >= cv2.dilate(win, np.ones((3, 3), np.uint8))) & (win >= floor)
    peak &= np.hypot(xs - xy[0], ys - xy[1]) <= CLICK_MAX_PX
    return np.column_stack([xs[peak], ys[peak]]).astype(np.float64)


def snap_to_corners(gray: np.ndarray, xy: np.ndarray, half=None) -> tuple[np.ndarray, list[str]]:
    """Pull each given point onto the nearest corner within CLICK_MAX_PX: ((k,2) positions,
    per point "" or why it was refused).

    A corner is a local maximum of the min-eigenvalue response (cv2.cornerMinEigenVal) of at
    least CORNER_QUALITY x the frame's strongest, refined by cv2.cornerSubPix in the
    re-centring's window (``half``: per point, default ``half_windows``); maxima converging to
    within 1.5 px are one corner. A point with no corner that near, or with two corners within
    CLICK_AMBIGUOUS_PX of equally near, is refused rather than guessed."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    half = np.broadcast_to(np.asarray(half_windows(xy) if half is None else half, int), (len(xy),))
    lam = cv2.cornerMinEigenVal(gray, 5, 3)
    floor = CORNER_QUALITY * float(lam.max())
    out, why = xy.copy(), []
    for k, p in enumerate(xy):
        peaks = _corner_peaks(lam, p, floor)
        if len(peaks) == 0:
            why.append(f"no corner within {CLICK_MAX_PX:g} px; give the point on a corner")
            continue
        ref = _subpix(gray, peaks, half[k])
        ref = ref[np.isfinite(ref).all(axis=1) & (np.linalg.norm(ref - p, axis=1) <= CLICK_MAX_PX + 1.0)]
        if len(ref):
            # a corner at least a quarter as strong as the strongest near the click counts
            # (weaker maxima are the flanks of an edge or noise)
            lam_ref = np.array([float(cv2.getRectSubPix(lam, (1, 1), (float(x), float(y)))[0, 0]) for x, y in ref])
            ref = ref[lam_ref >= 0.25 * lam_ref.max()]
        corners: list[np.ndarray] = []
        for q in ref[np.argsort(np.linalg.norm(ref - p, axis=1))]:
            if all(np.linalg.norm(q - c) > 1.5 for c in corners):
                corners.append(q)
        if not corners:
            why.append(f"no corner within {CLICK_MAX_PX:g} px; give the point on a corner")
            continue
        d = [float(np.linalg.norm(c - p)) for c in corners]
        if len(d) > 1 and d[1] - d[0] < CLICK_AMBIGUOUS_PX:
            a, b = corners[0], corners[1]
            why.append(f"two corners about as near, at ({a[0]:.1f}, {a[1]:.1f}) and ({b[0]:.1f}, {b[1]:.1f}); "
                       f"give the point closer to the one you mean")
            continue
        out[k] = corners[0]
        why.append("")
    return out, why


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


# ----------------------------------------------------------------------------------------------
# the rigid structure of the points: plane + parallax against one base frame

STRUCT_MAX_PX = 2.0      # a tracked point further than this from where the structure puts it: off
BOOT_PARALLAX_PX = 4.0   # median parallax of the off-plane points that starts the structure (ρ's
BOOT_MIN_POINTS = 3      # gauge; at least this many of them), and a point's ρ predicts it once
                         # it has been seen in a frame with that much parallax
FREEZE_PARALLAX_PX = 15.0  # ... and ρ is learnt no further once seen with this much: a track
                           # that drifts slowly would otherwise teach its ρ the drift


@dataclass
class Structure:
    """Plane + parallax of every point against a base frame: p_i ~ G p°_i + ρ_i e (homogeneous,
    pixels scaled by ``scale`` about the image centre), G the homography of the coplanar points
    from the base frame to the current one, e the epipole scaled by the camera's translation,
    ρ_i a constant of point i (its height over the plane over its depth, in a gauge fixed by the
    first frame with parallax). The points of one rigid object keep their ρ: a point that
    leaves its prediction has left the object (occluded, slid onto the background)."""

    base: np.ndarray            # (n,2) positions in the base frame, NaN unknown
    centre: np.ndarray          # (2,) and scale of the pixel conditioning
    scale: float
    rho_num: np.ndarray         # Σ w μ and Σ w per point: ρ = num / den, least squares over the
    rho_den: np.ndarray         # frames (w = the squared sensitivity of the pixel to ρ)
    seen: np.ndarray            # largest median parallax (px) of the frames it was learnt in

    def clone(self) -> "Structure":
        return Structure(self.base.copy(), self.centre, self.scale, self.rho_num.copy(),
                         self.rho_den.copy(), self.seen.copy())

    @property
    def rho(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            ok = (self.seen >= BOOT_PARALLAX_PX) & (self.rho_den > 0)
            return np.where(ok, self.rho_num / np.where(ok, self.rho_den, 1.0), np.nan)

    def _h(self, xy: np.ndarray) -> np.ndarray:
        return np.column_stack([(np.asarray(xy, float).reshape(-1, 2) - self.centre) / self.scale,
                                np.ones(len(np.asarray(xy).reshape(-1, 2)))])

    def _px(self, q: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return q[:, :2] / q[:, 2:3] * self.scale + self.centre


@dataclass
class StructureFit:
    pred: np.ndarray            # (n,2) where the structure puts every point, NaN where it cannot
    Gn: np.ndarray | None       # base -> current homography (conditioned coordinates)
    e: np.ndarray | None        # scaled epipole (conditioned), None before the gauge is set


def new_structure(base: np.ndarray, size: tuple[int, int]) -> Structure:
    n = len(base)
    return Structure(np.asarray(base, float).copy(), np.array([size[0] / 2, size[1] / 2], float),
                     max(size) / 2.0, np.zeros(n), np.zeros(n), np.zeros(n))


def _homography(src: np.ndarray, dst: np.ndarray, robust: bool) -> tuple[np.ndarray | None, np.ndarray]:
    """(H, inlier mask): RANSAC with STRUCT_MAX_PX, then least squares on the inliers."""
    inl = np.ones(len(src), bool)
    if robust and len(src) >= 5:
        H, m = cv2.findHomography(src, dst, cv2.RANSAC, STRUCT_MAX_PX)
        if H is None:
            return None, ~inl
        inl = m.ravel().astype(bool)
        if inl.sum() < 4:
            return None, ~inl
    H, _ = cv2.findHomography(src[inl], dst[inl], 0)
    return H, inl


def fit_structure(S: Structure, cur: np.ndarray, plane: np.ndarray) -> StructureFit:
    """Where the structure puts every point given the current positions ``cur`` (n,2; NaN where
    not tracked): G robustly from the coplanar points, e robustly (pairs, RANSAC) from the
    off-plane points whose ρ is known. Points on neither get NaN."""
    n = len(cur)
    pred = np.full((n, 2), np.nan)
    known = np.isfinite(S.base).all(axis=1)
    here = known & np.isfinite(cur).all(axis=1)
    on_plane = np.zeros(n, bool)
    on_plane[plane] = True
    sel = np.flatnonzero(here & on_plane)
    if len(sel) < 4:
        return StructureFit(pred, None, None)
    bn, cn = S._h(S.base), S._h(np.where(np.isfinite(cur), cur, 0.0))
    H, _ = _homography(S.base[sel].astype(np.float64), cur[sel].astype(np.float64), True)
    if H is None:
        return StructureFit(pred, None, None)
    T = np.array([[1 / S.scale, 0, -S.centre[0] / S.scale], [0, 1 / S.scale, -S.centre[1] / S.scale], [0, 0, 1]])
    Gn = T @ H @ np.linalg.inv(T)
    h = bn @ Gn.T                                    # G p°_i of every point
    pred[known & on_plane] = S._px(h[known & on_plane])
    rho = S.rho
    off = np.flatnonzero(here & ~on_plane & np.isfinite(rho))
    if len(off) < 2:
        return StructureFit(pred, Gn, None)
    # each point: rho_i [c_i]x e = -[c_i]x G p°_i; normal equations per point, summed per pair
    K = np.array([_skew(cn[i]) for i in off])                       # (k,3,3)
    a_ = np.einsum("kij,kj->ki", K, h[off])
    BtB = rho[off, None, None] ** 2 * np.einsum("kji,kjl->kil", K, K)
    BtA = rho[off, None] * np.einsum("kji,kj->ki", K, a_)

    def predict(e: np.ndarray, idx) -> np.ndarray:
        return S._px(h[idx] + rho[idx, None] * e[None])

    pa, pb = np.triu_indices(len(off), 1)
    if len(pa) > 150:
        keep = np.random.default_rng(0).choice(len(pa), 150, replace=False)
        pa, pb = pa[keep], pb[keep]
    M = BtB[pa] + BtB[pb]
    ok = np.abs(np.linalg.det(M)) > 1e-18
    if not ok.any():
        return StructureFit(pred, Gn, None)
    E = np.linalg.solve(M[ok], -(BtA[pa] + BtA[pb])[ok][..., None])[..., 0]      # (P,3)
    q = h[off][None] + rho[off][None, :, None] * E[:, None, :]                    # (P,k,3)
    with np.errstate(invalid="ignore", divide="ignore"):
        px = q[..., :2] / q[..., 2:3] * S.scale + S.centre
    err = np.linalg.norm(px - cur[off][None], axis=2)
    inl = err < STRUCT_MAX_PX
    score = inl.sum(axis=1) - np.where(inl, err, 0).sum(axis=1) / (STRUCT_MAX_PX * len(off) + 1)
    best_in = inl[int(np.argmax(score))]
    if best_in.sum() < 2:
        return StructureFit(pred, Gn, None)
    sel = np.flatnonzero(best_in)
    Msum, rsum = BtB[sel].sum(axis=0), BtA[sel].sum(axis=0)
    e = np.linalg.lstsq(Msum, -rsum, rcond=None)[0]
    idx = np.flatnonzero(known & ~on_plane & np.isfinite(rho))
    pred[idx] = predict(e, idx)
    # a point that helped fit e is predicted by the e of the others (leave one out): a point
    # with a large ρ would otherwise pull e, and so its own prediction, after itself
    if len(sel) >= 3:
        Ms = Msum[None] - BtB[sel]
        well = np.linalg.cond(Ms) < 1e12
        if well.any():
            Es = np.linalg.solve(Ms[well], -(rsum[None] - BtA[sel])[well][..., None])[..., 0]
            ks = off[sel[well]]
            pred[ks] = S._px(h[ks] + rho[ks, None] * Es)
    return StructureFit(pred, Gn, e)


def learn_structure(S: Structure, fit: StructureFit, cur: np.ndarray, plane: np.ndarray) -> None:
    """Add this frame's evidence on ρ of the off-plane points at ``cur`` (those that passed every
    check). Before the gauge is set, the first frame where BOOT_MIN_POINTS of them show
    BOOT_PARALLAX_PX sets it: e there is the unit epipole direction of their parallax lines."""
    if fit.Gn is None:
        return
    n = len(cur)
    on_plane = np.zeros(n, bool)
    on_plane[plane] = True
    idx = np.flatnonzero(np.isfinite(S.base).all(axis=1) & np.isfinite(cur).all(axis=1) & ~on_plane)
    if len(idx) == 0:
        return
    h = S._h(S.base[idx]) @ fit.Gn.T
    c = S._h(cur[idx])
    par = np.linalg.norm(S._px(h) - cur[idx], axis=1)
    strength = float(np.median(par))
    e = fit.e
    if e is None:
        if np.any(S.seen > 0):
            return        # the gauge is set, but too few known points agree this frame
        if len(idx) < BOOT_MIN_POINTS or strength < BOOT_PARALLAX_PX:
            return
        lines = np.cross(c, h)
        lines = lines / np.maximum(np.linalg.norm(lines, axis=1, keepdims=True), 1e-12)
        e = np.linalg.svd(lines * par[:, None])[2][-1]
    for k, i in enumerate(idx):
        if S.seen[i] >= FREEZE_PARALLAX_PX:
            continue
        a = _skew(c[k]) @ h[k]
        b = _skew(c[k]) @ e
        bb = float(b @ b)
        if bb <= 0:
            continue
        S.rho_num[i] += -float(a @ b)        # w μ with w = |b|², μ = -(a·b)/|b|²
        S.rho_den[i] += bb
        S.seen[i] = max(S.seen[i], strength)


# ----------------------------------------------------------------------------------------------
# re-anchoring: the given frame's look of a point, warped to the current view

ANCHOR_HALF = 15          # half-size of the warped template / current crop (31x31)
ANCHOR_NCC_MIN = 0.8      # the warped template must correlate this well where it lands
ANCHOR_LOCAL_POINTS = 6   # nearest tracked points that give an off-plane point's local affine map
ANCHOR_LOCAL_RMS_PX = 0.5 # ... if they fit one to this RMS
_LK_ANCHOR = dict(winSize=(15, 15), maxLevel=1,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))


def _warp_patch(img: np.ndarray, W: np.ndarray, centre: np.ndarray, half: int) -> np.ndarray | None:
    """(2h+1)² patch of the view W maps ``img`` to (W: img pixels -> view pixels), centred on
    view pixel ``centre``; None when W is singular."""
    T = np.array([[1.0, 0, half - centre[0]], [0, 1.0, half - centre[1]], [0, 0, 1.0]])
    M = T @ W
    if not np.all(np.isfinite(M)) or abs(np.linalg.det(M)) < 1e-12:
        return None
    side = 2 * half + 1
    return cv2.warpPerspective(img, M, (side, side), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def reanchor(anchor: np.ndarray, gray: np.ndarray, anchor_xy: np.ndarray, warps: list,
             guess: np.ndarray, half: int = ANCHOR_HALF) -> tuple[np.ndarray, np.ndarray]:
    """Find each point's given-frame look, warped by its homography ``warps[k]`` (given frame ->
    current), in the current image near ``guess[k]``: ((k,2) positions, (k,) ok). All points in
    one LK call over a mosaic of patch pairs; ok needs the forward–backward check, a landing
    within ``half`` / 2 of the guess and NCC >= ANCHOR_NCC_MIN there."""
    k = len(guess)
    out, ok = np.full((k, 2), np.nan), np.zeros(k, bool)
    side = 2 * half + 1
    tiles_t, tiles_c, where = [], [], []
    for j in range(k):
        W = warps[j]
        if W is None or not np.all(np.isfinite(guess[j])):
            continue
        q = W @ np.array([anchor_xy[j][0], anchor_xy[j][1], 1.0])
        if not q[2] > 0:
            continue
        q = q[:2] / q[2]                       # where the warp puts the given point
        t = _warp_patch(anchor, W, q, half)
        if t is None:
            continue
        c = cv2.getRectSubPix(gray, (side, side), (float(guess[j][0]), float(guess[j][1])))
        tiles_t.append(t)
        tiles_c.append(c)
        where.append(j)
    if not where:
        return out, ok
    pad = side + 8                              # tiles apart, so no window sees two
    mt = np.zeros((pad, pad * len(where)), np.uint8)
    mc = np.zeros_like(mt)
    for m, (t, c) in enumerate(zip(tiles_t, tiles_c)):
        mt[4:4 + side, m * pad + 4:m * pad + 4 + side] = t
        mc[4:4 + side, m * pad + 4:m * pad + 4 + side] = c
    p0 = np.array([[m * pad + 4 + half, 4 + half] for m in range(len(where))], np.float32).reshape(-1, 1, 2)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(mt, mc, p0, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **_LK_ANCHOR)
    pb, sb, _ = cv2.calcOpticalFlowPyrLK(mc, mt, p1, p0.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **_LK_ANCHOR)
    d = (p1 - p0).reshape(-1, 2).astype(np.float64)
    fb = np.linalg.norm((pb - p0).reshape(-1, 2), axis=1)
    for m, j in enumerate(where):
        if not (st[m, 0] == 1 and sb[m, 0] == 1 and fb[m] <= FB_MAX_PX and np.linalg.norm(d[m]) <= half / 2):
            continue
        centre = np.array([m * pad + 4 + half, 4 + half], float)
        if _ncc(mt, centre, mc, centre + d[m]) < ANCHOR_NCC_MIN:
            continue
        out[j], ok[j] = guess[j] + d[m], True
    return out, ok


def local_warps(base: np.ndarray, cur: np.ndarray) -> list:
    """Per point, the given frame -> current affine map (as a 3x3) of the ANCHOR_LOCAL_POINTS
    points nearest it in the given frame (tracked in both, itself left out): the local look of
    an off-plane point. None where fewer than four such points exist, or where they fit no
    affine map to ANCHOR_LOCAL_RMS_PX (two faces, a silhouette)."""
    n = len(base)
    out: list = [None] * n
    ok = np.isfinite(base).all(axis=1) & np.isfinite(cur).all(axis=1)
    idx = np.flatnonzero(ok)
    if len(idx) < 5:
        return out
    d = np.linalg.norm(base[:, None] - base[idx][None], axis=2)
    d[idx, np.arange(len(idx))] = np.inf
    want = np.flatnonzero(np.isfinite(base).all(axis=1))
    m = min(ANCHOR_LOCAL_POINTS, len(idx) - 1)
    near = idx[np.argsort(d[want], axis=1)[:, :m]]                 # (w,m)
    X = np.concatenate([base[near], np.ones(near.shape + (1,))], axis=2)   # (w,m,3)
    Y = cur[near]                                                   # (w,m,2)
    XtX = np.einsum("wmi,wmj->wij", X, X)
    good = np.abs(np.linalg.det(XtX)) > 1e-9
    if not good.any():
        return out
    P = np.linalg.solve(XtX[good], np.einsum("wmi,wmj->wij", X[good], Y[good]))   # (g,3,2)
    rms = np.sqrt(np.mean(np.sum((np.einsum("gmi,gij->gmj", X[good], P) - Y[good]) ** 2, axis=2), axis=1))
    for k, i in enumerate(want[good]):
        if rms[k] <= ANCHOR_LOCAL_RMS_PX:
            out[i] = np.vstack([P[k].T, [0.0, 0.0, 1.0]])
    return out


class PointTracker:
    """Track a PointsTarget's points; call ``update(gray)`` on every frame in time order.

    The first frame given is the target's frame (its ``xy``), unless the target carries a
    ``start`` Seed from ``prepare_points`` (then the frames are the log's, from its first), or
    ``begin_at`` started it on a frame with known positions.
    """

    def __init__(self, target: PointsTarget, start: Seed | None = None):
        self.target = target
        self.n = target.n_points
        self.plane = np.array(target.coplanar, int)
        self._seed_at: Seed | None = start if start is not None else getattr(target, "start", None)
        self.state = TrackState()
        self._last_all: np.ndarray | None = None   # every position in the previous frame

    def reset(self) -> None:
        self.state = TrackState()
        self._last_all = None

    # -- per frame -----------------------------------------------------------------------------
    def update(self, gray: np.ndarray) -> PointCorners:
        gray = as_gray(np.asarray(gray))
        size = (gray.shape[1], gray.shape[0])
        st = self.state
        if st.prev is not None and st.prev.shape != gray.shape:
            self.reset()
            st = self.state
        if self._seed_at is not None:
            key = image_key(gray)
            if key == self._seed_at.given_key:
                # the desired frame: its points exactly (the error vanishes there), and the
                # frames after it are tracked on from them
                self.state = self._seed_at.given.clone()
                self._last_all = self._all()
                return self.corners(size)
            known = self._seed_at.before.get(key)
            if known is not None:
                return self._known(gray, known)
            if not st.points:
                # before the desired frame, a frame the pre-pass did not see: nothing known
                return PointCorners((BoardCorners.empty(),), size, (), (LostReason.NOT_SEEN,) * self.n,
                                    (PointState.LOST,) * self.n)
        if st.prev is None:
            self._begin(gray, size)
        else:
            self._carry(gray, size)
            self._reanchor(gray, size, None)
            fit = self._structure_check()
            self._reanchor(gray, size, fit)
            self._recover(gray, size, fit)
            if self.state.structure is not None:
                learn_structure(self.state.structure, fit, self._all(), self.plane)
        self._remember(gray)
        return self.corners(size)

    def corners(self, size: tuple[int, int]) -> PointCorners:
        pts = self.state.points
        ids = np.array([i for i, p in enumerate(pts) if p.xy is not None], int)
        xy = np.array([pts[i].xy for i in ids], float).reshape(-1, 2)
        return PointCorners((BoardCorners(ids, xy, np.ones(len(ids), bool)),), size, (),
                            tuple("" if p.xy is not None else p.reason for p in pts),
                            tuple(p.state if p.xy is not None else PointState.LOST for p in pts))

    def _known(self, gray: np.ndarray, known: PointCorners) -> PointCorners:
        """A frame the pre-pass tracked: its points; a tracker already under way (a frame after
        the desired one that repeats an earlier image) goes on from them."""
        if self.state.points:
            xy = known.positions(self.n)
            for p, q, why, st in zip(self.state.points, xy, known.lost, known.state):
                if np.all(np.isfinite(q)):
                    p.xy, p.reason, p.state = q.copy(), "", PointState(st)
                else:
                    p.xy, p.reason = None, why
            self._remember(gray)
        return known

    def _begin(self, gray: np.ndarray, size: tuple[int, int]) -> None:
        xy = self.target.points
        inside = _inside(xy, size)
        ref = xy.copy()
        if inside.any():
            idx = np.flatnonzero(inside)
            half = half_windows(xy)[idx]
            snapped, why = snap_to_corners(gray, xy[idx], half)
            for k, i in enumerate(idx):
                if why[k]:
                    u, v = xy[i]
                    raise ValueError(f"point {self.target.names[i]!r} at ({u:.1f}, {v:.1f}): {why[k]}")
            ref[idx] = recentre(gray, snapped, half)
        self._seed(gray, ref, inside, size)

    def begin_at(self, gray: np.ndarray, xy: np.ndarray) -> PointCorners:
        """Start on ``gray`` with the points at ``xy`` ((n,2), NaN where not there) as they
        are, not pulled onto corners (they were found by tracking): this frame becomes the one
        the points are given in."""
        gray = as_gray(np.asarray(gray))
        size = (gray.shape[1], gray.shape[0])
        xy = np.asarray(xy, float).reshape(self.n, 2)
        self.reset()
        self._seed_at = None
        self._seed(gray, xy, _inside(xy, size), size)
        self._remember(gray)
        return self.corners(size)

    def _seed(self, gray: np.ndarray, ref: np.ndarray, inside: np.ndarray, size: tuple[int, int]) -> None:
        """The points at ``ref`` in the frame they are given in (``inside``: in the image)."""
        self.state.points = [_Point(ref[i].copy()) if inside[i]
                             else _Point(None, LostReason.OUT_OF_IMAGE, PointState.LOST)
                             for i in range(self.n)]
        self.state.structure = new_structure(np.where(inside[:, None], ref, np.nan), size)
        for p in self.state.points:
            if p.xy is not None:
                p.anchor_gray, p.anchor_xy = gray, p.xy.copy()

    def _carry(self, gray: np.ndarray, size: tuple[int, int]) -> None:
        pts, prev = self.state.points, self.state.prev
        idx = [i for i, p in enumerate(pts) if p.xy is not None]
        if not idx:
            return
        p0 = np.array([pts[i].xy for i in idx])
        p1, ok, fb = _lk(prev, gray, p0)
        inside = _inside(p1, size)
        good = np.zeros(len(idx), bool)
        for k, i in enumerate(idx):
            if not inside[k]:
                reason = LostReason.OUT_OF_IMAGE
            elif not ok[k] or fb[k] > FB_MAX_PX:
                reason = LostReason.FORWARD_BACKWARD
            elif _ncc(prev, p0[k], gray, p1[k]) < NCC_MIN:
                reason = LostReason.APPEARANCE
            else:
                good[k] = True
                continue
            pts[i].xy, pts[i].reason = None, reason
        if good.any():
            near = self._all()
            near[idx] = np.where(good[:, None], p1, np.nan)
            p1[good] = recentre(gray, p1[good], half_windows(near)[np.array(idx)[good]])
            for k in np.flatnonzero(good):
                pts[idx[k]].xy, pts[idx[k]].state = p1[k], PointState.TRACKED

    def _warps(self, fit: StructureFit | None, cur: np.ndarray) -> list:
        """Per point, the given frame -> current map of its neighbourhood: G for a coplanar
        point, the local affine map of its nearest tracked points otherwise."""
        S = self.state.structure
        on_plane = set(self.plane.tolist())
        G = None
        if fit is not None and fit.Gn is not None:
            T = np.array([[1 / S.scale, 0, -S.centre[0] / S.scale], [0, 1 / S.scale, -S.centre[1] / S.scale],
                          [0, 0, 1]])
            G = np.linalg.inv(T) @ fit.Gn @ T
        local = local_warps(S.base, cur)
        return [G if (i in on_plane and G is not None) else local[i] for i in range(self.n)]

    def _reanchor(self, gray: np.ndarray, size: tuple[int, int], fit: StructureFit | None) -> None:
        """Drift correction: every tracked point is looked for again with its look in the frame
        it was given in, warped to the current view (``reanchor``), and moved there when that
        is found within SUBPIX_MAX_SHIFT; with ``fit``, a lost point the structure predicts is
        looked for at the prediction, and found again within STRUCT_MAX_PX of it."""
        S = self.state.structure
        pts = self.state.points
        if S is None:
            return
        cur = self._all()
        on_plane = set(self.plane.tolist())
        todo, guess = [], []
        for i, p in enumerate(pts):
            if p.anchor_gray is None:
                continue
            if fit is None and p.xy is not None:
                todo.append(i), guess.append(p.xy)
            elif fit is not None and p.xy is None and p.reason != LostReason.OUT_OF_IMAGE and i in on_plane \
                    and np.all(np.isfinite(fit.pred[i])) and _inside(fit.pred[i], size)[0]:
                # only through G: the neighbours left to a lost off-plane point may all be on
                # another face, whose local map would warp its look wrongly
                todo.append(i), guess.append(fit.pred[i])
        if not todo:
            return
        now = fit if fit is not None else self._fit_now()
        warps = self._warps(now, cur)
        anchor = pts[todo[0]].anchor_gray
        xy, ok = reanchor(anchor, gray, np.array([pts[i].anchor_xy for i in todo]), [warps[i] for i in todo],
                          np.array(guess))
        for k, i in enumerate(todo):
            if not ok[k] or not _inside(xy[k], size)[0]:
                continue
            p = pts[i]
            q = xy[k]
            if p.xy is not None:
                if np.linalg.norm(q - p.xy) <= SUBPIX_MAX_SHIFT:
                    p.xy = q
            elif np.linalg.norm(q - guess[k]) <= STRUCT_MAX_PX:
                p.xy, p.reason, p.state = q, "", PointState.REDETECTED

    def _fit_now(self) -> StructureFit | None:
        S = self.state.structure
        return fit_structure(S, self._all(), self.plane) if S is not None else None

    def _structure_check(self) -> StructureFit | None:
        """A tracked point the rigid structure puts more than STRUCT_MAX_PX elsewhere is lost:
        ``off_plane`` for a coplanar point (RANSAC on G needs five), ``off_structure`` for
        another. Returns the structure refitted without them (for the recovery)."""
        S = self.state.structure
        if S is None:
            return None
        pts = self.state.points
        fit = fit_structure(S, self._all(), self.plane)
        on_plane = set(self.plane.tolist())
        dropped = False
        for i, p in enumerate(pts):
            if p.xy is None or not np.all(np.isfinite(fit.pred[i])):
                continue
            if not np.linalg.norm(p.xy - fit.pred[i]) <= STRUCT_MAX_PX:
                p.xy, p.reason, dropped = None, LostReason.OFF_PLANE if i in on_plane else LostReason.OFF_STRUCTURE, True
        return fit_structure(S, self._all(), self.plane) if dropped else fit

    def _predict(self, i: int, cur_all: np.ndarray) -> tuple[np.ndarray | None, float]:
        """Where lost point i should be now, and how close a recovery must land."""
        p = self.state.points[i]
        then = p.ref_all
        both = np.isfinite(then).all(axis=1) & np.isfinite(cur_all).all(axis=1)
        both[i] = False
        if i in set(self.plane.tolist()):
            sel = [j for j in self.plane if both[j]]
            if len(sel) >= 4:
                H, _ = cv2.findHomography(then[sel], cur_all[sel], 0)
                if H is not None:
                    q = H @ np.array([p.ref_xy[0], p.ref_xy[1], 1.0])
                    if q[2] > 0:
                        return q[:2] / q[2], RECOVER_PLANE_PX
        if both.sum() >= 3:
            return p.ref_xy + np.median(cur_all[both] - then[both], axis=0), RECOVER_MOTION_PX
        return None, 0.0

    def _recover(self, gray: np.ndarray, size: tuple[int, int], fit: StructureFit | None) -> None:
        """Track each lost point again from the last frame it was seen in, starting where the
        structure (or, lacking it, the others) predicts it; it keeps its reason until it passes
        every check there."""
        pts = self.state.points
        cur_all = self._all()
        for i, p in enumerate(pts):
            if p.xy is not None or p.ref_gray is None:
                continue
            crowd = cur_all.copy()
            if fit is not None and np.all(np.isfinite(fit.pred[i])):
                pred, tol = fit.pred[i], STRUCT_MAX_PX
            else:
                pred, tol = self._predict(i, cur_all)
            if pred is None:
                continue
            if not _inside(pred, size)[0]:
                p.reason = LostReason.OUT_OF_IMAGE
                continue
            # from the last frame it was seen in, then (its look there may have been spoilt by
            # a grazing view or a part occlusion) from the frame it was given in
            for g0, x0 in ((p.ref_gray, p.ref_xy), (p.anchor_gray, p.anchor_xy)):
                if g0 is None:
                    continue
                p1, ok, fb = _lk(g0, gray, x0[None], pred[None])
                q = p1[0]
                if not (ok[0] and fb[0] <= FB_MAX_PX and _inside(q, size)[0]):
                    continue
                if np.linalg.norm(q - pred) > tol or _ncc(g0, x0, gray, q) < NCC_MIN:
                    continue
                crowd[i] = q
                p.xy, p.reason, p.state = recentre(gray, q[None], half_windows(crowd)[i])[0], "", PointState.REDETECTED
                break
            else:
                # the structure's prediction (sub-pixel on a rigid object) on a corner that
                # looks like the one given: found again even where LK cannot bridge the view
                crowd[i] = pred
                q = recentre(gray, pred[None], half_windows(crowd)[i])[0]
                if (p.anchor_gray is not None and fit is not None and tol == STRUCT_MAX_PX
                        and 0 < np.linalg.norm(q - pred) <= REDETECT_SNAP_PX
                        and _ncc(p.anchor_gray, p.anchor_xy, gray, q) >= REDETECT_NCC_MIN):
                    p.xy, p.reason, p.state = q, "", PointState.REDETECTED

    # -- bookkeeping -----------------------------------------------------------------------------
    def _all(self) -> np.ndarray:
        out = np.full((self.n, 2), np.nan)
        for i, p in enumerate(self.state.points):
            if p.xy is not None:
                out[i] = p.xy
        return out

    @property
    def _prev_all(self) -> np.ndarray:
        return self._last_all if self._last_all is not None else np.full((self.n, 2), np.nan)

    def _remember(self, gray: np.ndarray) -> None:
        cur_all = self._all()
        for p in self.state.points:
            if p.xy is not None:
                p.ref_gray, p.ref_xy, p.ref_all = gray, p.xy.copy(), cur_all
        self.state.prev = gray
        self._last_all = cur_all
