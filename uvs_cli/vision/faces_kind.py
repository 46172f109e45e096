"""A ``kind: faces`` target in the replay: its tracked faces as corners, and their measurement.

``FacesCornerTracker`` runs vision.faces' FaceTracker and gives each frame as ``FaceCorners``:
one pseudo-board a face, its GRID x GRID lattice through the face's homography H (what the
camera fit of vision.camera reads, as it reads a board), with H itself and each face's state.

``measure_faces`` (SPEC §2, §4) measures R̄, α and O_1..O_4 of a frame against the desired one:

- each family's vanishing point is H (d, 0) of its face (vision.faces.face_vanishing_point),
  in both images, and the conditioning test is the ChArUco one (features.vp_conditioning);
  when no direction lies off the plane of the others (a single face, parallel faces) the
  refusal says so (vision.target.PLANAR_DIRECTIONS);
- R̄: ``pinhole`` (what ``best`` runs) is the two-view pinhole fit of the faces as boards
  (vision.pinhole, each face's lattice at the nominal σ LATTICE_SIGMA_PX); with a known camera
  (vision.camera: ``calibration: causal`` once Â is determined) the pinhole model with A held.
  Where the two views leave A undetermined, or that fit fails, the faces' homographies as one
  rigid body (``rigid``: vision.mlfit, H_b ~ R̄ H*_b + a e3ᵀ, no A) measure the frame, started
  from the DLT of (11)–(16) on the vanishing points; the DLT itself (``paper``) only where the
  rigid fit does not hold either (quality ``rigid_fallback``, ``dlt_fallback``);
- α from G = H_cur H_des⁻¹ of the coplanar face (exact for the face's plane), O_1..O_4 its
  corners.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from uvs_cli.geometry.arrays import unique
from uvs_cli.geometry.depth import depth_ratios, rigid_transfer_px
from uvs_cli.geometry.homography import normalize_h
from uvs_cli.geometry.rbar import rbar_from_vanishing_points
from uvs_cli.status import Estimator, Status
from uvs_cli.vision.detect import BoardCorners, FrameCorners, as_gray
from uvs_cli.vision.faces import FacesFrame, FaceTrack, FaceTracker
from uvs_cli.vision.faces_view import corners_of, face_vanishing_point
from uvs_cli.vision.faces_prepass import FacesSeed
from uvs_cli.vision.faces_structure import LATTICE_SIGMA_PX, lattice
from uvs_cli.vision.faces_target import GRID, FacesTarget
from uvs_cli.vision.features import all_in_one_plane, similarity, vp_conditioning
from uvs_cli.vision.measurement import ALL_ESTIMATORS, VP_CONDITIONING_MIN, VisionResult
from uvs_cli.vision.mlfit import ML_SIMILARITY_WEIGHT, ml_rbar
from uvs_cli.vision.pinhole import known_camera_start, pinhole_solve, pinhole_start
from uvs_cli.vision.points import image_key
from uvs_cli.vision.target import PLANAR_DIRECTIONS

__all__ = ["FaceCorners", "FacesCornerTracker", "face_corners", "faces_estimator", "measure_faces",
           "faces_reason", "faces_lost", "RIGID_MAX_PX"]

FIT_MAX_RMS_PX = 1.0      # a pinhole fit of the lattices worse than this does not hold
# a face's corners further than this from where the rigid motion of R̄ carries them: not the
# same rigid object (rendered faces tracked through a 60° turn: 0.45 px at most; real faces,
# whose texture is not quite flat, 0.2–4 px where R̄ is right to within 1–2° of a reference)
RIGID_MAX_PX = 5.0


@dataclass(frozen=True)
class FaceCorners(FrameCorners):
    """One frame's faces: ``boards[k]`` face k's lattice (empty when lost), ``homs[k]`` its
    homography H (metres -> pixels) or None, ``state``/``lost`` as vision.faces' FaceTrack."""

    homs: tuple[Any, ...] = ()
    state: tuple[str, ...] = ()
    lost: tuple[str, ...] = ()
    rigid: tuple[bool, ...] = ()            # each face's H the faces' rigid body's (vision.faces_rigid)
    rigid_offset: float | None = None       # FacesFrame.rigid_offset
    rigid_misfit: float | None = None       # FacesFrame.rigid_misfit

    @property
    def homographies(self) -> list[tuple[np.ndarray, float] | None]:
        """(H, σ) of each face as board_homographies gives a board's: the lattice is exact on
        H, so σ is the nominal LATTICE_SIGMA_PX."""
        return [None if H is None else (H, LATTICE_SIGMA_PX) for H in self.homs]


def face_corners(target: FacesTarget, frame: FacesFrame) -> FaceCorners:
    boards = tuple(lattice(spec, f.H) if f.H is not None else BoardCorners.empty()
                   for spec, f in zip(target.faces, frame.faces))
    return FaceCorners(boards, (int(frame.size[0]), int(frame.size[1])), (),
                       tuple(None if f.H is None else np.asarray(f.H, float) for f in frame.faces),
                       tuple(f.state for f in frame.faces), tuple(f.reason for f in frame.faces),
                       tuple(f.rigid for f in frame.faces), frame.rigid_offset, frame.rigid_misfit)


class FacesCornerTracker:
    """The faces through a sequence (vision.faces.FaceTracker). Without a seed the first frame
    given is the one the target gives them in. With the target's ``start`` (a
    vision.faces_prepass.FacesSeed) the frames are the log's from its first: a frame before the
    given one gets the faces followed back from the given frame, the given frame its faces
    exactly, and the frames after it are tracked forwards from it."""

    def __init__(self, target: FacesTarget) -> None:
        self.target = target
        self.reset()

    def reset(self) -> None:
        self._seed: FacesSeed | None = self.target.start
        self._tracker: FaceTracker | None = None if self._seed is not None else FaceTracker(self.target)

    def update(self, gray: np.ndarray, detected: Any = None) -> FaceCorners:
        seed = self._seed
        g = as_gray(np.asarray(gray))
        if seed is not None:
            key = image_key(g)
            if key == seed.given_key:
                self._tracker = seed.given.clone()
                return face_corners(self.target, seed.given_frame)
            known = seed.before.get(key)
            if known is not None:
                return face_corners(self.target, known)
            if self._tracker is None:
                # before the given frame, a frame the pre-pass did not see: nothing known
                size = (int(g.shape[1]), int(g.shape[0]))
                return face_corners(self.target, FacesFrame(tuple(FaceTrack(f.name, "lost", "not_seen")
                                                                  for f in self.target.faces), size))
        assert self._tracker is not None
        return face_corners(self.target, self._tracker.update(g))


def faces_estimator(estimator: str) -> Estimator:
    """What a faces target runs for a config/CLI name: ``paper`` for the vanishing-point
    estimators, ``pinhole`` for the rest; ValueError for unknown names."""
    if estimator not in ALL_ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; choose from {[str(e) for e in ALL_ESTIMATORS]}")
    vp_only = (Estimator.PAPER, Estimator.PAPER_FILTERED, Estimator.NAIVE, Estimator.HOMOGRAPHY)
    return Estimator.PAPER if estimator in vp_only else Estimator.PINHOLE


def _homs(corners: Any, n: int) -> list[Any]:
    """Each face's H (None when not tracked); none for corners that are not FaceCorners."""
    homs = getattr(corners, "homs", ())
    return list(homs) if len(homs) == n else [None] * n


def _line_points(spec: Any, H: np.ndarray, axis: str) -> list[np.ndarray]:
    """The lattice's lines along ``axis`` (two points or more each), in pixels, ordered along
    the family's direction: what the validity rules read of a family's lines."""
    ids = np.arange(GRID * GRID)
    row, col = ids // GRID, ids % GRID
    key = {"rows": row, "cols": col, "diag": col - row, "antidiag": col + row}[axis]
    along = {"rows": col, "cols": row, "diag": col, "antidiag": col}[axis]
    xy = lattice(spec, H).xy
    out = []
    for k in unique(key):
        on = np.flatnonzero(key == k)
        if len(on) >= 2:
            out.append(xy[on[np.argsort(along[on])]])
    return out


def family_names(target: FacesTarget, fams: list[int]) -> list[str]:
    return [f"{target.faces[target.families[k].face_index].name} {target.families[k].axis}" for k in fams]


def _fail(status: str, quality: dict, est: str, pts: Any = None, pts_des: Any = None, vps: Any = None,
          reason: str = "") -> VisionResult:
    return VisionResult(status, None, None, pts, pts_des, vps, [], quality, est, reason=reason)  # type: ignore[arg-type]


def measure_faces(target: FacesTarget, cur: Any, des: Any, estimator: str = Estimator.BEST,
                  camera: np.ndarray | None = None) -> VisionResult:
    """R̄, α and O_1..O_4 of the current frame's faces against the desired frame's (module
    docstring), before the validity rules; ``camera``: a known A (vision.camera).

    The faces must move as one rigid object (_rigid_check). When one does not, R̄ is measured
    again without it, if the faces left still give four families in general position and then
    all move rigidly (quality ``rigid_dropped_face``: its index + 1); else the frame is refused
    (``bad_fit``, naming the face). The coplanar face, which gives α and O_1..O_4, is never
    dropped."""
    est: str = faces_estimator(estimator) if camera is None else "known_camera"
    n = len(target.faces)
    Hc, Hd = _homs(cur, n), _homs(des, n)
    both = [k for k in range(n) if Hc[k] is not None and Hd[k] is not None]
    quality = {"n_faces": float(sum(H is not None for H in Hc)), "n_faces_des": float(sum(H is not None for H in Hd)),
               "n_faces_rigid": float(sum(getattr(cur, "rigid", ())))}
    if getattr(cur, "rigid_offset", None) is not None:
        quality["faces_rigid_offset_px"] = float(cur.rigid_offset)
        quality["faces_rigid_misfit"] = float(cur.rigid_misfit)
    cop = target.coplanar
    spec_o = target.faces[cop]
    pts = corners_of(Hc[cop], spec_o) if Hc[cop] is not None else None
    pts_des = corners_of(Hd[cop], spec_o) if Hd[cop] is not None else None
    vps = np.zeros((len(target.families), 3))
    for k, f in enumerate(target.families):
        if f.face_index in both:
            vps[k] = normalize_h(face_vanishing_point(target.faces[f.face_index], Hc[f.face_index], f.axis)[None])[0]
    if pts is None or pts_des is None:
        return _fail(Status.NO_TARGET, quality, est, pts, pts_des, vps)
    first = _measure_on(target, both, Hc, Hd, est, camera, dict(quality), pts, pts_des, vps)
    off = first.quality.get("rigid_transfer_px", 0.0)
    if first.status != Status.OK or not off > RIGID_MAX_PX:
        return first
    # leave one face out: the subset whose faces then move most nearly as one rigid body
    best: VisionResult | None = None
    for k in both:
        if k == cop:
            continue
        vr = _measure_on(target, [j for j in both if j != k], Hc, Hd, est, camera, dict(quality), pts, pts_des, vps)
        if vr.status == Status.OK and (best is None or vr.quality["rigid_transfer_px"] < best.quality["rigid_transfer_px"]):
            best, dropped = vr, k
    if best is not None and best.quality["rigid_transfer_px"] <= RIGID_MAX_PX:
        best.quality["rigid_dropped_face"] = float(dropped + 1)
        best.quality["rigid_transfer_all_px"] = off
        return best
    worst = int(first.quality["rigid_worst_face"])
    return _fail(Status.BAD_FIT, first.quality, est, pts, pts_des, vps,
                 f"face {target.faces[worst].name} does not move with the others as one rigid object: "
                 f"its corners are up to {_over(off, RIGID_MAX_PX)} px from where R̄ carries them "
                 f"(at most {RIGID_MAX_PX:g} px allowed)")


def _over(value: float, limit: float) -> str:
    """``value`` (> limit) with as many decimals as it takes to read as more than ``limit``."""
    for digits in range(1, 6):
        if round(value, digits) > limit:
            return f"{value:.{digits}f}"
    return f"{value:.6g}"


def _measure_on(target: FacesTarget, both: list[int], Hc: list, Hd: list, est: str, camera: np.ndarray | None,
                quality: dict, pts: np.ndarray, pts_des: np.ndarray, vps: np.ndarray) -> VisionResult:
    """measure_faces on the faces ``both`` only (tracked in both images), its rigidity measured
    but not judged (quality ``rigid_transfer_px``, ``rigid_worst_face``)."""
    cop = target.coplanar
    fams = [k for k, f in enumerate(target.families) if f.face_index in both]
    if len(fams) < 4:
        return _fail(Status.NO_TARGET, quality, est, pts, pts_des, vps,
                     f"{len(fams)} of the families are on faces tracked in both images, 4 needed")
    specs = [target.faces[target.families[k].face_index] for k in fams]
    vp_c = normalize_h(np.array([face_vanishing_point(s, Hc[target.families[k].face_index], target.families[k].axis)
                                 for s, k in zip(specs, fams)]))
    vp_d = normalize_h(np.array([face_vanishing_point(s, Hd[target.families[k].face_index], target.families[k].axis)
                                 for s, k in zip(specs, fams)]))
    T_cur = similarity(np.vstack([corners_of(Hc[k], target.faces[k]) for k in both]))
    T_des = similarity(np.vstack([corners_of(Hd[k], target.faces[k]) for k in both]))
    cond = min(vp_conditioning(vp_c, T_cur), vp_conditioning(vp_d, T_des))
    quality["vp_conditioning"] = cond
    if cond < VP_CONDITIONING_MIN:
        planar = all_in_one_plane(vp_c, T_cur) or all_in_one_plane(vp_d, T_des)
        why = f"{PLANAR_DIRECTIONS} (families: {', '.join(family_names(target, fams))})" if planar else ""
        return _fail(Status.DEGENERATE_VANISHING_POINTS, quality, est, pts, pts_des, vps, why)
    rbar = _pinhole_rbar(target, both, Hc, Hd, camera, quality) if est != Estimator.PAPER else None
    if rbar is None:
        rbar = rbar_from_vanishing_points(vp_c, vp_d)
        if est != Estimator.PAPER:
            # where the two views leave A undetermined: the faces' homographies as one rigid
            # body (estimators' ``rigid``, which needs no A), from the DLT's R̄; the DLT alone
            # where that fit does not hold either
            fit = _rigid_rbar(target, both, Hc, Hd, rbar, T_des, quality)
            if fit is not None:
                rbar = fit
                quality["rigid_fallback"] = 1.0   # the frame's R̄ is the rigid fit's
            else:
                quality["dlt_fallback"] = 1.0     # the frame's R̄ is the DLT's: its estimator is paper
    if not np.all(np.isfinite(rbar)):
        return _fail(Status.DEGENERATE_VANISHING_POINTS, quality, est, pts, pts_des, vps)
    worst, quality["rigid_transfer_px"] = _rigid_check(target, both, Hc, Hd, rbar)
    quality["rigid_worst_face"] = float(worst)
    G = Hc[cop] @ np.linalg.inv(Hd[cop])
    alpha = depth_ratios(G, rbar, pts_des)
    if not np.all(np.isfinite(alpha)) or np.any(alpha <= 0):
        return VisionResult(Status.BAD_DEPTH, rbar, None, pts, pts_des, vps, [], quality, est, G)
    checks = {"vp_c": vp_c, "vp_d": vp_d,
              "lines_c": [_line_points(s, Hc[target.families[k].face_index], target.families[k].axis)
                          for s, k in zip(specs, fams)],
              "lines_d": [_line_points(s, Hd[target.families[k].face_index], target.families[k].axis)
                          for s, k in zip(specs, fams)],
              "T_c": T_cur, "T_d": T_des, "corner_residuals": np.zeros(0), "sigma_dof": 0,
              "names": family_names(target, fams), "sigma_floor": LATTICE_SIGMA_PX}
    return VisionResult(Status.OK, rbar, alpha, pts, pts_des, vps, [], quality, est, G, checks=checks)


def _rigid_check(target: FacesTarget, both: list[int], Hc: list, Hd: list, rbar: np.ndarray) -> tuple[int, float]:
    """(face, px): the face whose corners the rigid motion of R̄ carries worst from the desired
    image to this one, and by how much (geometry.depth.rigid_transfer_px on each face's own
    G = H_cur H_des⁻¹). The faces of one object move together: one tracked onto something
    else (a dark wall whose few features slide, a face seen edge-on) gives a G that no rigid
    motion with the others' R̄ explains, even where R̄ passes every rule (with two faces, the
    DLT of their four vanishing points fits them exactly, so no rule sees the disagreement)."""
    worst, off = both[0], 0.0
    for k in both:
        spec = target.faces[k]
        err = float(np.max(rigid_transfer_px(Hc[k] @ np.linalg.inv(Hd[k]), rbar,
                                             corners_of(Hd[k], spec), corners_of(Hc[k], spec))))
        if not err <= off:
            worst, off = k, err
    return worst, off


def _pinhole_rbar(target: FacesTarget, both: list[int], Hc: list, Hd: list, camera: np.ndarray | None,
                  quality: dict) -> np.ndarray | None:
    """R̄ of the pinhole fit of the faces in both images (A estimated, or ``camera`` held);
    None where it is not determined or does not hold (the quality record says which)."""
    specs = [target.faces[k] for k in both]
    cb = [lattice(target.faces[k], Hc[k]) for k in both]
    db = [lattice(target.faces[k], Hd[k]) for k in both]
    hc = [(Hc[k], LATTICE_SIGMA_PX) for k in both]
    hd = [(Hd[k], LATTICE_SIGMA_PX) for k in both]
    start = (pinhole_start(specs, cb, db, hc, hd) if camera is None
             else known_camera_start(camera, specs, cb, db, hc, hd))
    if start is None:
        quality["pinhole_rejected"] = 1.0
        return None
    fit = pinhole_solve([start])[0]
    quality["pinhole_converged"] = float(fit.converged)
    quality["pinhole_rms_px"] = fit.rms_px
    ok = fit.converged and fit.rms_px < FIT_MAX_RMS_PX and (camera is not None or fit.determined)
    if not ok:
        quality["pinhole_rejected"] = 1.0
        return None
    return np.asarray(fit.rbar, float)


def _rigid_rbar(target: FacesTarget, both: list[int], Hc: list, Hd: list, rbar0: np.ndarray,
                T: np.ndarray, quality: dict) -> np.ndarray | None:
    """R̄ of the faces in both images moving as one rigid body (vision.mlfit with ``rigid``:
    H_b ~ R̄ H*_b + a e3ᵀ, R̄ similar to a rotation; no A), from ``rbar0``; None where the fit
    does not hold (its RMS above FIT_MAX_RMS_PX, or not usable); the quality record says which."""
    specs = [target.faces[k] for k in both]
    fit = ml_rbar(specs, [lattice(target.faces[k], Hc[k]) for k in both],
                  [lattice(target.faces[k], Hd[k]) for k in both], [Hc[k] for k in both],
                  [Hd[k] for k in both], rbar0, T, T, ML_SIMILARITY_WEIGHT, True)
    quality["ml_iterations"] = float(fit.iterations)
    quality["ml_converged"] = float(fit.converged)
    quality["refined_rms_px"] = fit.rms_px
    if fit.usable and fit.rms_px < FIT_MAX_RMS_PX:
        return np.asarray(fit.rbar, float)
    quality["ml_rejected"] = 1.0
    return None


def faces_lost(target: FacesTarget, corners: Any) -> list[str]:
    """"face <name>: lost (<why>)" for each face not tracked in ``corners``."""
    lost = getattr(corners, "lost", ()) or ()
    state = getattr(corners, "state", ()) or ()
    return [f"face {spec.name}: lost ({lost[k] or 'not seen'})" for k, spec in enumerate(target.faces)
            if k < len(state) and state[k] == "lost"]


def faces_reason(target: FacesTarget, corners: Any, vr: VisionResult) -> str:
    """Which faces are lost and why, and a degenerate set of directions, in words ("" when
    there is nothing to say)."""
    bits = faces_lost(target, corners)
    if vr.status == Status.DEGENERATE_VANISHING_POINTS and "vp_conditioning" in vr.quality:
        bits.append(f"vanishing-point conditioning {vr.quality['vp_conditioning']:.3g} < "
                    f"{VP_CONDITIONING_MIN:g} (three directions nearly coplanar)")
    return "; ".join(bits)
