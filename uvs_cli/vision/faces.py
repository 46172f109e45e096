"""Tracking the faces of a ``kind: faces`` target (SPEC §4) by their texture.

Each face is followed frame to frame in four steps:

1. **KLT**: up to ``FEATURES`` corners inside the face (cv2.goodFeaturesToTrack in its inset
   mask) are carried by pyramidal Lucas–Kanade, each checked forward–backward (``FB_MAX_PX``);
2. **RANSAC**: a homography of the previous frame to this one through them
   (cv2.findHomography, ``RANSAC_PX``), which predicts the face's warp;
3. **refinement** against the face's own template, the face as first seen
   (vision.faces_align: inverse-compositional Gauss–Newton on a subset of its pixels, with
   gain, bias and Tukey weights). Tracking against the template rather than the previous frame
   is what keeps the corners from drifting; the template is taken again only when the face is
   seen much larger or much less obliquely than in it (``REGRAB_SCALE``,
   ``REGRAB_FORESHORTENING``);
4. **checks**: the refined face must correlate with its template (NCC >= ``NCC_MIN`` over the
   samples that match, at least ``MATCH_MIN`` of them), keep half of itself inside the image,
   and not be seen too obliquely: the foreshortening of its homography at its centre (smaller
   over larger singular value of the metre-to-pixel Jacobian; cos of the viewing angle for
   square pixels) below ``DROP_FORESHORTENING`` drops it (``oblique``). Taking a face needs
   more than keeping it (``PICKUP_FORESHORTENING``, ``INSIDE_PICKUP``, ``PICKUP_AREA_FACTOR``:
   hysteresis on every test).

When the inliers run out, a face is found again where the faces still tracked predict it, or,
lacking that, by SIFT descriptors matched against its template (``reacquired``; SIFT rather
than ORB: ORB found 8 consistent matches where SIFT found 88 on the rendered box 18° of turn
from the template). A face that was never seen well enough (too oblique to be kept, below
``DROP_FORESHORTENING``, or out of view in the frame the target was given in; a face seen well
enough to be kept is taken there, its corners being given) is picked up once the faces tracked
predict it in good view
(vision.faces_structure); its template is then taken from that frame (``picked_up``). Where
its corners are, in that template, is the mean of the predictions of its first
``ANCHOR_FRAMES`` frames (``_anchor``): one prediction carries the noise of the other faces'
poses (a few tenths of a pixel at an oblique face); on the rendered turn of bench_faces the
entering face then stays within 0.3 px of the truth.

The first image given to ``FaceTracker.update`` must be the frame the corners were given in.
When that very image comes again (a target given in the last frame, tracked back to the first
and then forwards; a log played twice), the faces taken there are put back where they were
given, lost or not: there they are known exactly.
Output per face: its homography H (metres -> pixels, scaled so that its points have a positive
third coordinate and ‖[h1 h2]‖ = 1), its four corners, its state and, when lost, the reason.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from uvs_cli.geometry.homography import dlt
from uvs_cli.vision.detect import as_gray
from uvs_cli.vision.faces_align import Template, align, corner_information, face_mask, make_template, match_at
from uvs_cli.vision.faces_rigid import RigidFaces
from uvs_cli.vision.faces_structure import FaceStructure
from uvs_cli.vision.faces_target import FaceSpec, FacesTarget
from uvs_cli.vision.faces_view import (DROP_FORESHORTENING, INSIDE_MIN, PICKUP_FORESHORTENING,
                                       centre_offset, corners_of, foreshortening, given_homography,
                                       near_corners, normalized, quad_area, visibility)
from uvs_cli.vision.points import image_key

LK_WIN, LK_LEVELS = (15, 15), 3
LK_MARGIN = 80              # px around the KLT corners' bounding box that LK is given
_LK = dict(winSize=LK_WIN, maxLevel=LK_LEVELS,
           criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))
FEATURES = 40               # KLT corners kept per face ...
FEATURES_MIN = 20           # ... detected again below this many
FEATURE_QUALITY = 0.01
FEATURE_SPACING = 7
FB_MAX_PX = 1.0             # forward–backward disagreement above this: the corner is lost
RANSAC_PX = 1.5
MIN_INLIERS = 12            # fewer KLT inliers: the face is looked for by descriptors
NCC_MIN = 0.75              # refined face against its template (the samples that match) ...
MATCH_MIN = 0.5             # ... and the fraction of them that must match (the rest: covered)
ANCHOR_ML_ENOUGH = 3        # ... of which, once this many come from the pinhole fit, no others
ANCHOR_FRAMES = 24          # a picked-up face's metric frame: the mean of this many predictions
REGRAB_SCALE = 1.6          # seen this much larger (linear) than in its template, or ...
REGRAB_FORESHORTENING = 0.1  # ... this much less foreshortened: its template is taken again
DESCRIPTOR_RATIO = 0.8      # Lowe's ratio test of the SIFT matches
DESCRIPTOR_MIN_INLIERS = 15
DESCRIPTOR_EVERY = 3        # after DESCRIPTOR_EVERY failed descriptor searches, one every this
                            # many frames (each costs the frame's SIFT keypoints, several times
                            # a tracked frame)
REACQUIRE_MAX_PX = 8.0      # a face found by descriptors must be this near its prediction (when
                            # there is one), corner by corner, unless ...
# the faces' rigid body (vision.faces_rigid) is left when the faces' own tracks leave it, at a
# face's centre, by more than this share of how far the faces have moved since the given frame
# (rendered box, a face given 15 % too wide: 0.38–1.3; 5 %: 0.13–0.65; 2 %: 0.05–0.25; true
# sizes 0.00; ViSP castel and rbt/sequence, whose textures are not quite flat: at most 0.09) ...
RIGID_OFF_SHARE = 0.15
RIGID_ON_SHARE = 0.10       # ... and taken again below this (hysteresis)
RIGID_MOTION_FLOOR_PX = 10.0  # the share's denominator at least this: a view hardly moved from
                              # the given one says little either way
REACQUIRE_NCC = 0.9         # ... it correlates with its template this well: the prediction rests
                            # on the other faces' tracks and sizes (rbt/sequence: a roughly measured
                            # cube put the tag block pixels off, and vetoed it from frame 84 on)

STATES = ("tracked", "picked_up", "reacquired", "lost")
REASONS = ("oblique", "out_of_image", "too_small", "few_inliers", "appearance", "not_seen")


@dataclass(frozen=True)
class FaceTrack:
    """One face in one frame. ``H``/``corners`` are None when lost; ``reason`` says why."""

    name: str
    state: str
    reason: str = ""
    H: np.ndarray | None = None
    corners: np.ndarray | None = None
    n_inliers: int = 0
    ncc: float = 0.0
    foreshortening: float = 0.0
    rigid: bool = False         # H is the faces' rigid motion's (vision.faces_rigid), not its own track

    @property
    def ok(self) -> bool:
        return self.state != "lost"


@dataclass(frozen=True)
class FacesFrame:
    faces: tuple[FaceTrack, ...]
    size: tuple[int, int]
    # per face, from when (s) it has stayed lost on the way to this frame (None: tracked here),
    # and whether that way ran back in time; set by vision.faces_prepass on the desired frame only
    lost_since: tuple[float | None, ...] = ()
    lost_back: bool = False
    # the largest offset (px) between a face's own track and the faces' rigid body, at its
    # centre (vision.faces_rigid); None where there is no body or no fit this frame
    rigid_offset: float | None = None
    rigid_misfit: float | None = None           # ... over how far the faces moved (RIGID_OFF_SHARE)

    def homographies(self) -> list[np.ndarray | None]:
        return [f.H for f in self.faces]


@dataclass
class _Face:
    spec: FaceSpec
    template: Template | None = None
    keys: tuple | None = None                # (keypoints xy (n,2), descriptors) of the template
    H: np.ndarray | None = None              # current (None while lost)
    reason: str = "not_seen"
    state: str = "lost"
    pts: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))   # KLT corners, last frame
    n_inliers: int = 0
    ncc: float = 0.0
    template_fs: float = 0.0                 # foreshortening where the template was taken
    anchor: list = field(default_factory=list)   # a picked-up face's corners in its template
                                                  # as predicted frame by frame (ANCHOR_FRAMES)
    anchor_ml: int = 0                           # how many of them from the pinhole fit
    misses: int = 0                              # descriptor searches failed in a row


class FaceTracker:
    """Tracks every face of a FacesTarget; ``update(gray)`` per frame, the first one being the
    frame the corners were given in."""

    def __init__(self, target: FacesTarget):
        self.target = target
        self.faces = [_Face(s) for s in target.faces]
        self.given = [given_homography(s) for s in target.faces]
        self.prev: np.ndarray | None = None
        self.structure: FaceStructure | None = None
        self._sift = cv2.SIFT_create()
        self._frame_keys: tuple | None = None    # this frame's SIFT keypoints, once computed
        self._n = 0                              # frames seen
        self._given_key: tuple | None = None     # image_key of the frame the corners were given in
        self._given_taken: list[int] = []        # the faces whose templates were taken there
        self.rigid: RigidFaces | None = None     # the faces as one rigid body (3 faces or more)
        self._rigid_now: set[int] = set()        # the faces that took its H this frame
        self._rigid_on = True                    # whether the body holds (hysteresis)
        self.rigid_offset: float | None = None   # this frame's largest track-to-body offset, px
        self.rigid_misfit: float | None = None   # ... over how far the faces moved (RIGID_OFF_SHARE)

    def clone(self) -> "FaceTracker":
        """An independent copy of the tracker's state (templates, which never change, shared)."""
        new = copy.copy(self)
        new.faces = [replace(f, anchor=list(f.anchor)) for f in self.faces]
        if self.structure is not None:
            new.structure = replace(self.structure, frames=list(self.structure.frames))
        new._frame_keys = None
        new.rigid = self.rigid.copy() if self.rigid is not None else None
        new._rigid_now = set(self._rigid_now)
        return new

    # -- per frame -----------------------------------------------------------------------------
    def update(self, image: np.ndarray) -> FacesFrame:
        gray = as_gray(np.asarray(image))
        size = (gray.shape[1], gray.shape[0])
        key = image_key(gray)
        if self.prev is None:
            self._given_key = key
            self._begin(gray, size)
        else:
            live = [f for f in self.faces if f.H is not None]
            for f, F in zip(live, self._klt(live, gray)):
                self._track(f, F, gray, size)
            carried = [k for k, f in enumerate(self.faces) if f.H is not None]
            self._find_lost(gray, size)
            if key == self._given_key:
                self._regiven(gray)
            for f in self.faces:
                if f.H is not None and len(f.pts) < FEATURES_MIN:
                    f.pts = self._features(gray, f)
            self._anchor()
            if key != self._given_key:       # where the faces were given they are exact
                self._fuse(gray)
            self._regrab(gray, carried)
        tracked = {k: f.H for k, f in enumerate(self.faces) if f.H is not None}
        if self.structure is not None:
            self.structure.add(tracked)
        self.prev = gray
        self._n += 1
        return self.frame(size)

    def frame(self, size: tuple[int, int]) -> FacesFrame:
        out = []
        for k, f in enumerate(self.faces):
            if f.H is None:
                out.append(FaceTrack(f.spec.name, "lost", f.reason))
            else:
                out.append(FaceTrack(f.spec.name, f.state, "", f.H.copy(), corners_of(f.H, f.spec),
                                     f.n_inliers, f.ncc, foreshortening(f.H, f.spec),
                                     k in self._rigid_now))
        return FacesFrame(tuple(out), size, rigid_offset=self.rigid_offset, rigid_misfit=self.rigid_misfit)

    # -- the frame the corners were given in ---------------------------------------------------
    def _begin(self, gray: np.ndarray, size: tuple[int, int]) -> None:
        self.structure = FaceStructure(list(self.given), size, list(self.target.faces))
        for k, (f, H) in enumerate(zip(self.faces, self.given)):
            # a face seen well enough to be kept is taken here, where its corners are given:
            # its template needs no prediction (which needs a camera), and is taken again as
            # the face turns into better view (REGRAB_FORESHORTENING)
            why = visibility(H, f.spec, size, DROP_FORESHORTENING)
            if why:
                # no template from a view this poor: the face is picked up from the faces
                # tracked once they predict it in good view, its template taken there
                f.H, f.reason, f.state = None, why, "lost"
                continue
            self._take(f, gray, H, "tracked")
            if f.H is None:
                f.reason = "appearance"
            else:
                self._given_taken.append(k)
        self.rigid = RigidFaces.from_given(list(self.target.faces), self.given, list(range(len(self.given))), size)

    def _regiven(self, gray: np.ndarray) -> None:
        """The frame the corners were given in, seen again: the faces taken there are where
        they were given, whether tracking kept them, found them again or lost them."""
        for k in self._given_taken:
            f = self.faces[k]
            if f.H is None:
                f.state = "reacquired"
            f.H, f.reason, f.ncc = self.given[k], "", 1.0
            f.pts = self._features(gray, f)
            f.n_inliers = len(f.pts)
        if self.rigid is not None:
            self.rigid.R, self.rigid.t = np.eye(3), np.zeros(3)
            self._rigid_now, self._rigid_on, self.rigid_offset, self.rigid_misfit = set(), True, 0.0, 0.0

    def _take(self, f: _Face, gray: np.ndarray, H: np.ndarray, state: str) -> None:
        """Start (or restart) tracking f at H in this frame, with a template taken here."""
        t = make_template(gray, H, corners_of(H, f.spec))
        if t is None:
            f.H = None
            return
        f.template, f.H, f.state, f.reason, f.ncc = t, H, state, "", 1.0
        f.template_fs = foreshortening(H, f.spec)
        f.anchor = [t.corners.copy()] if state == "picked_up" else []
        f.anchor_ml = 0
        f.keys = self._keys_of(t.gray, face_mask(t.gray.shape, t.corners, 0.0))
        f.pts = self._features(gray, f)
        f.n_inliers = len(f.pts)

    def _anchor(self) -> None:
        """A face picked up from a prediction is where its texture says it went since, but its
        metric frame (which template pixels its corners are) is the prediction's: one frame's
        prediction carries that frame's noise of the other faces' poses (a few tenths of a pixel
        at an oblique face), so the frame is the mean of the predictions of its first
        ANCHOR_FRAMES frames, each moved back into the template by the tracked warp."""
        todo = [k for k, f in enumerate(self.faces) if f.H is not None and 0 < len(f.anchor) < ANCHOR_FRAMES]
        if not todo:
            return
        now = {k: f.H for k, f in enumerate(self.faces) if f.H is not None and k not in todo}
        if self.structure is None:
            return
        best = self.structure.predict(now, todo, pinhole_only=True)
        pred = best or self.structure.predict(now, todo)
        for k in todo:
            f = self.faces[k]
            if k not in pred:
                continue
            if best:
                f.anchor_ml += 1
            elif f.anchor_ml >= ANCHOR_ML_ENOUGH:
                continue            # the closed-form predictions would only add their bias
            t = f.template
            W = f.H @ np.linalg.inv(t.H)                  # template px -> image px (tracked)
            f.anchor.append(corners_of(np.linalg.solve(W, pred[k]), f.spec))
            mean = np.mean(f.anchor, axis=0)
            Ht = dlt(np.column_stack([f.spec.corners_m, np.ones(4)]), np.column_stack([mean, np.ones(4)]))
            f.template = replace(t, H=Ht)
            f.H = normalized(W @ Ht, f.spec)

    def _fuse(self, gray: np.ndarray) -> None:
        """The faces tracked, fused into one rigid motion (vision.faces_rigid). Every face takes
        the body's H while the faces' own tracks agree with it: their largest offset from it at
        a face's centre (the point a texture pins best, even where it hardly pins the
        perspective) within RIGID_OFF_SHARE of how far the faces have moved; once left, within
        RIGID_ON_SHARE. A body that does not fit the object (a face given the wrong size, or
        not on it) disagrees in proportion to the motion, and is so left: every face then keeps
        its own track, which the measurement's rigidity check judges."""
        self._rigid_now, self.rigid_offset, self.rigid_misfit = set(), None, None
        if self.rigid is None:
            return
        tracks = {}
        for k, f in enumerate(self.faces):
            if f.H is None or f.template is None or 0 < len(f.anchor) < ANCHOR_FRAMES:
                continue            # (a picked-up face's metric frame is still being settled)
            info = corner_information(f.template, gray, f.H @ np.linalg.inv(f.template.H))
            if info is not None:
                tracks[k] = (corners_of(f.H, f.spec), info)
        if self.rigid.fit(tracks) is None:
            return
        fused = {k: normalized(self.rigid.homography(k), self.faces[k].spec) for k in tracks}
        self.rigid_offset = max(centre_offset(self.faces[k].H, H, self.faces[k].spec) for k, H in fused.items())
        moved = max(centre_offset(self.faces[k].H, self.given[k], self.faces[k].spec) for k in fused)
        self.rigid_misfit = self.rigid_offset / max(moved, RIGID_MOTION_FLOOR_PX)
        self._rigid_on = self.rigid_misfit <= (RIGID_OFF_SHARE if self._rigid_on else RIGID_ON_SHARE)
        if not self._rigid_on:
            return
        for k, H in fused.items():
            f = self.faces[k]
            f.H, f.ncc = H, match_at(f.template, gray, H @ np.linalg.inv(f.template.H))
            self._rigid_now.add(k)

    def _features(self, gray: np.ndarray, f: _Face) -> np.ndarray:
        c = corners_of(f.H, f.spec)
        h, w = gray.shape
        x0, y0 = (min(max(0, int(np.floor(v))), n - 1) for v, n in zip(c.min(axis=0), (w, h)))
        x1, y1 = (min(n, max(0, int(np.ceil(v)) + 1)) for v, n in zip(c.max(axis=0), (w, h)))
        if x1 - x0 < 8 or y1 - y0 < 8:
            return np.zeros((0, 2))
        crop = gray[y0:y1, x0:x1]
        mask = face_mask(crop.shape, c - [x0, y0])
        p = cv2.goodFeaturesToTrack(crop, FEATURES, FEATURE_QUALITY, FEATURE_SPACING, mask=mask)
        return np.zeros((0, 2)) if p is None else p.reshape(-1, 2).astype(np.float64) + [x0, y0]

    def _keys_of(self, gray: np.ndarray, mask: np.ndarray | None) -> tuple | None:
        kp, des = self._sift.detectAndCompute(gray, mask)
        if des is None or len(kp) < DESCRIPTOR_MIN_INLIERS:
            return None
        return np.array([k.pt for k in kp], np.float64), des

    # -- carrying a tracked face ---------------------------------------------------------------
    def _klt(self, faces: list[_Face], gray: np.ndarray) -> list[np.ndarray | None]:
        """Per face, the previous-frame -> this-frame homography of its KLT corners (RANSAC;
        None: too few inliers). The corners of every face go through LK together."""
        counts = [len(f.pts) for f in faces]
        if sum(counts) == 0:
            return [None] * len(faces)
        p0 = np.vstack([f.pts for f in faces]).astype(np.float32).reshape(-1, 1, 2)
        # LK builds both images' pyramids on every call: on the corners' bounding box only
        h, w = gray.shape
        x0, y0 = (max(0, int(v) - LK_MARGIN) for v in p0.reshape(-1, 2).min(axis=0))
        x1, y1 = (int(v) + LK_MARGIN for v in p0.reshape(-1, 2).max(axis=0))
        x1, y1 = min(w, x1), min(h, y1)
        a_img, b_img = self.prev[y0:y1, x0:x1], gray[y0:y1, x0:x1]
        off = np.array([x0, y0], np.float32)
        q0 = p0 - off
        q1, st, _ = cv2.calcOpticalFlowPyrLK(a_img, b_img, q0, None, **_LK)
        qb, stb, _ = cv2.calcOpticalFlowPyrLK(b_img, a_img, q1, q0.copy(),
                                              flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **_LK)
        p1 = q1 + off
        fb = np.linalg.norm((qb - q0).reshape(-1, 2), axis=1)
        ok = (st.ravel() == 1) & (stb.ravel() == 1) & (fb <= FB_MAX_PX)
        out, start = [], 0
        for f, n in zip(faces, counts):
            sel = slice(start, start + n)
            start += n
            a, b = p0.reshape(-1, 2)[sel][ok[sel]], p1.reshape(-1, 2)[sel][ok[sel]]
            f.pts, f.n_inliers = b.astype(np.float64), len(b)
            if len(a) < MIN_INLIERS:
                out.append(None)
                continue
            F, inl = cv2.findHomography(a, b, cv2.RANSAC, RANSAC_PX)
            if F is None or int(inl.sum()) < MIN_INLIERS:
                out.append(None)
                continue
            keep = inl.ravel() > 0
            f.pts, f.n_inliers = b[keep].astype(np.float64), int(keep.sum())
            out.append(F)
        return out

    def _refine(self, f: _Face, gray: np.ndarray, H0: np.ndarray, size: tuple[int, int],
                threshold: float) -> tuple[np.ndarray | None, str]:
        """Refine H0 against f's template; (H, "") or (None, why not)."""
        t = f.template
        al = align(t, gray, H0 @ np.linalg.inv(t.H))
        if al.inside < INSIDE_MIN:
            return None, "out_of_image"
        if not (al.ncc >= NCC_MIN and al.inliers >= MATCH_MIN):
            return None, "appearance"
        H = normalized(al.W @ t.H, f.spec)
        why = visibility(H, f.spec, size, threshold)
        if why:
            return None, why
        f.ncc = al.ncc
        return H, ""

    def _track(self, f: _Face, F: np.ndarray | None, gray: np.ndarray, size: tuple[int, int]) -> None:
        if F is None:
            f.H, f.reason, f.state = None, "few_inliers", "lost"
            return
        H, why = self._refine(f, gray, F @ f.H, size, DROP_FORESHORTENING)
        if H is None:
            f.H, f.reason, f.state = None, why, "lost"
            return
        f.H, f.state = H, "tracked"

    def _regrab(self, gray: np.ndarray, tracked: list[int]) -> None:
        """A template seen more obliquely or smaller than the face is now has too few pixels
        across it for the view it is compared with: taken again, at the face's H of this
        frame (after the rigid body's fusion, so that the new template does not carry the
        face's own drift)."""
        for k in tracked:
            f = self.faces[k]
            if f.H is None or f.state != "tracked" or 0 < len(f.anchor) < ANCHOR_FRAMES:
                continue                # (a metric frame still being settled in its template)
            if (_scale(f.template, f.H, f.spec) > REGRAB_SCALE
                    or foreshortening(f.H, f.spec) > f.template_fs + REGRAB_FORESHORTENING):
                self._take(f, gray, f.H, "tracked")

    # -- faces not tracked ---------------------------------------------------------------------
    def _find_lost(self, gray: np.ndarray, size: tuple[int, int]) -> None:
        """Look for every face not tracked; a face found lets the others be predicted, so the
        search is run again while it finds faces."""
        self._frame_keys = None
        while True:
            lost = [k for k, f in enumerate(self.faces) if f.H is None]
            self._look_for(lost, gray, size)
            if all(self.faces[k].H is None for k in lost):
                return

    def _look_for(self, lost: list[int], gray: np.ndarray, size: tuple[int, int]) -> None:
        if not lost:
            return
        now = {k: f.H for k, f in enumerate(self.faces) if f.H is not None}
        pred = {}
        if self.structure is not None:
            # a first look in closed form; the faces it puts in good view are predicted again
            # by the pinhole fit, the better prediction where it holds
            pred = self.structure.predict(now, lost, closed_form=True)
            near = [k for k in lost if k in pred and not visibility(pred[k], self.faces[k].spec, size,
                                                                      PICKUP_FORESHORTENING)]
            pred.update(self.structure.predict(now, near) if near else {})
        for k in lost:
            f, Hp = self.faces[k], pred.get(k)
            if Hp is not None:
                why = visibility(Hp, f.spec, size, PICKUP_FORESHORTENING)
                if why:
                    f.reason = why          # predicted out of good view: not looked for
                    continue
            if f.template is None:
                if Hp is not None:
                    self._take(f, gray, Hp, "picked_up")
                continue
            H = self._reacquire(f, gray, size, Hp)
            if H is not None:
                f.H, f.state = H, "reacquired"
                f.pts = self._features(gray, f)
                f.n_inliers = len(f.pts)

    def _reacquire(self, f: _Face, gray: np.ndarray, size: tuple[int, int],
                   Hp: np.ndarray | None) -> np.ndarray | None:
        """f found again: from the prediction when there is one, else (or when that fails) by
        SIFT descriptors matched against its template, each refined against the template."""
        if Hp is not None:
            H, _ = self._refine(f, gray, Hp, size, PICKUP_FORESHORTENING)
            if H is not None and near_corners(H, Hp, f.spec, REACQUIRE_MAX_PX):
                return H
        if f.keys is None or (f.misses >= DESCRIPTOR_EVERY and self._n % DESCRIPTOR_EVERY):
            return None
        H = self._by_descriptors(f, gray, size, Hp)
        f.misses = 0 if H is not None else f.misses + 1
        return H

    def _by_descriptors(self, f: _Face, gray: np.ndarray, size: tuple[int, int],
                        Hp: np.ndarray | None) -> np.ndarray | None:
        if self._frame_keys is None:            # once a frame, for every face looked for
            self._frame_keys = self._keys_of(gray, None) or ()
        if not self._frame_keys:
            return None
        xy, des = self._frame_keys
        matches = cv2.BFMatcher(cv2.NORM_L2).knnMatch(f.keys[1], des, k=2)
        good = [m[0] for m in matches if len(m) == 2 and m[0].distance < DESCRIPTOR_RATIO * m[1].distance]
        if len(good) < DESCRIPTOR_MIN_INLIERS:
            return None
        src = np.array([f.keys[0][m.queryIdx] for m in good])
        dst = np.array([xy[m.trainIdx] for m in good])
        W, inl = cv2.findHomography(src, dst, cv2.RANSAC, 3.0)
        if W is None or int(inl.sum()) < DESCRIPTOR_MIN_INLIERS:
            return None
        H, _ = self._refine(f, gray, W @ f.template.H, size, PICKUP_FORESHORTENING)
        if H is None or (Hp is not None and not near_corners(H, Hp, f.spec, REACQUIRE_MAX_PX) and not f.ncc >= REACQUIRE_NCC):
            return None
        return H


def _scale(t: Template, H: np.ndarray, spec: FaceSpec) -> float:
    """How much larger (linear) the face is seen through H than in its template."""
    return float(np.sqrt(quad_area(corners_of(H, spec)) / max(quad_area(t.corners), 1e-9)))
