"""Where a face that is not tracked should be: the rigid layout of a target's faces, from the
faces that are (vision.faces picks a face up with this once it comes into view).

Every face is a metric plane: H_f = λ A [r1 r2 t]_f. The camera matrix A and the camera's
motion (R, t) since the frame the target was given in come from the faces tracked now, seen
there and here: by the two-view pinhole fit of vision.pinhole where the views determine A (two
faces or more), else by Zhang's closed form over the given and some tracked homographies
(geometry.zhang.zhang_intrinsics: three or more, of planes not all parallel or of views that
differ) and a pose fit of the tracked faces. With A, a face's given homography gives its pose
in the given frame's camera, and a face that is not tracked is predicted as
H_f = A [R r1_f, R r2_f, R t_f + t].
A enters only the prediction, never a measurement: what is measured of a face is its own
texture once it has been picked up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from uvs_cli.geometry.se3 import nearest_rotation
from uvs_cli.geometry.zhang import plane_pose, zhang_intrinsics
from uvs_cli.vision.detect import BoardCorners
from uvs_cli.vision.faces_target import FaceSpec
from uvs_cli.vision.pinhole import pinhole_fit

KEYFRAMES = 24          # tracked frames kept for the calibration (the latest, spaced out)
KEY_SPACING = 3         # frames between kept frames
# nominal σ (px) of a tracked face's lattice points for the pinhole fit's gate (bench_faces
# measures 0.05–0.3 px corner errors); the points are exact on H, so no residual says it
LATTICE_SIGMA_PX = 0.1


def image_conditioning(size: tuple[int, int]) -> np.ndarray:
    """The similarity that centres an image of ``size`` (w, h) and scales its longer side to
    [-1, 1] (the conditioning of Zhang's closed form, geometry.zhang.zhang_intrinsics)."""
    w, h = size
    s = 2.0 / max(w, h)
    return np.array([[s, 0, -s * w / 2], [0, s, -s * h / 2], [0, 0, 1.0]])


@dataclass
class FaceStructure:
    """The given homographies H0 (per face, metres -> pixels of the given frame) and a few
    tracked frames' homographies ({face: H}), for ``predict``."""

    given: list[np.ndarray]
    size: tuple[int, int]
    specs: list[FaceSpec]
    frames: list[dict[int, np.ndarray]] = field(default_factory=list)
    _count: int = 0

    def add(self, tracked: dict[int, np.ndarray]) -> None:
        """Remember a frame's tracked homographies (every KEY_SPACING-th frame, the last
        KEYFRAMES of them)."""
        self._count += 1
        if not tracked or self._count % KEY_SPACING:
            return
        self.frames.append(dict(tracked))
        if len(self.frames) > KEYFRAMES:
            del self.frames[0]

    def camera(self, now: dict[int, np.ndarray]) -> np.ndarray | None:
        """A (A[2,2] = 1) by Zhang's closed form over the given, kept and current homographies;
        None when they do not determine it."""
        Hs = list(self.given) + [H for f in self.frames for H in f.values()] + list(now.values())
        return zhang_intrinsics(Hs, image_conditioning(self.size))

    def _motion(self, A: np.ndarray, now: dict[int, np.ndarray], poses0: dict, R: np.ndarray,
                t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The camera's motion since the given frame fitted to every tracked face at once: the
        reprojection error of each face's corner lattice (its pixels through the tracked H),
        the lattice placed by the face's given pose (cv2.solvePnP, Levenberg–Marquardt from
        (R, t), on A⁻¹-normalised pixels so that A's skew is honoured). One face's pose from
        its homography alone is poorly determined about its own normal when seen obliquely;
        together the faces pin each other's. (R, t) unchanged when the fit fails."""
        obj, img = [], []
        Ai = np.linalg.inv(A)
        for k, H in now.items():
            m = self.specs[k].corner_xy()
            Rf, tf = poses0[k]
            P = np.column_stack([m, np.zeros(len(m))]) @ Rf.T + tf
            q = np.column_stack([m, np.ones(len(m))]) @ H.T
            x = q @ Ai.T
            obj.append(P)
            img.append(x[:, :2] / x[:, 2:3])
        obj, img = np.vstack(obj), np.vstack(img)
        rvec, _ = cv2.Rodrigues(R)
        ok, rvec, tvec = cv2.solvePnP(obj, img, np.eye(3), None, rvec.copy(), t.reshape(3, 1).copy(),
                                      useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok or not np.all(np.isfinite(tvec)):
            return R, t
        return cv2.Rodrigues(rvec)[0], tvec.ravel()

    def _pinhole(self, now: dict[int, np.ndarray]):
        """The two-view pinhole fit (vision.pinhole) of the faces tracked now against the given
        frame, as boards: (A, R, t) when the views determine A and the fit converged, else None.
        Where it holds it is the better of the two (maximum likelihood over both views, where
        Zhang's closed form weighs every homography alike)."""
        ids = sorted(now)
        if len(ids) < 2:
            return None
        specs = [self.specs[k] for k in ids]
        fit = pinhole_fit(specs, [lattice(s, now[k]) for s, k in zip(specs, ids)],
                          [lattice(s, self.given[k]) for s, k in zip(specs, ids)],
                          [(now[k], LATTICE_SIGMA_PX) for k in ids],
                          [(self.given[k], LATTICE_SIGMA_PX) for k in ids])
        if fit is None or not (fit.determined and fit.converged):
            return None
        return fit.A, fit.R, fit.x_f

    def predict(self, now: dict[int, np.ndarray], faces: list[int], pinhole_only: bool = False,
                closed_form: bool = False) -> dict[int, np.ndarray]:
        """Predicted homographies (metres -> current pixels) of ``faces`` from the faces tracked
        ``now`` ({face: H}); {} when nothing is tracked or A is not determined. The camera and
        its motion come from the pinhole fit where the views determine it, else (unless
        ``pinhole_only``) from Zhang's A and a pose fit of the tracked faces (``_motion``);
        ``closed_form``: that one only (a fifth of the cost, for a first look)."""
        if not now or not faces:
            return {}
        fit = None if closed_form else self._pinhole(now)
        if fit is not None:
            A, R, t = fit
        elif pinhole_only:
            return {}
        else:
            A = self.camera(now)
            if A is None:
                return {}
            R, t = self._zhang_motion(A, now)
        out = {}
        for k in faces:
            Rf, tf = plane_pose(A, self.given[k])
            H = A @ np.column_stack([R @ Rf[:, 0], R @ Rf[:, 1], R @ tf + t])
            out[k] = H / np.linalg.norm(H[:, :2])
        return out

    def _zhang_motion(self, A: np.ndarray, now: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        poses0 = {k: plane_pose(A, self.given[k]) for k in now}
        Rs, ts = [], []
        for k, H in now.items():
            Rc, tc = plane_pose(A, H)
            R0, t0 = poses0[k]
            Rs.append(Rc @ R0.T)
            ts.append((tc, t0))
        R = nearest_rotation(sum(Rs))
        t = np.mean([tc - R @ t0 for tc, t0 in ts], axis=0)
        return self._motion(A, now, poses0, R, t)


def lattice(spec: FaceSpec, H: np.ndarray) -> BoardCorners:
    """The face's GRID x GRID lattice of points (FaceSpec.corner_xy) through H, as a board's
    corners."""
    ids = np.arange(spec.n_corners)
    q = np.column_stack([spec.corner_xy(ids), np.ones(len(ids))]) @ np.asarray(H, float).T
    return BoardCorners(ids, q[:, :2] / q[:, 2:3], np.ones(len(ids), bool))
