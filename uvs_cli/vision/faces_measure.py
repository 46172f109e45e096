"""R̄ from tracked faces (vision.faces), by the estimators that take boards.

A face is a board whose corners are texture points: its homography H (metres -> pixels) gives
the pixels of a lattice of points of the face (FaceSpec.corner_xy, face_board_corners), exact
functions of H, so any estimator that reads a board's metric grid and its pixels reads a face.
Two of them here, each on the faces tracked in both images:

- ``faces_pinhole``: the two-view pinhole fit (vision.pinhole: one A, each face's pose, the
  motion; R̄ = Â R̂ Â⁻¹). The lattice points are exact on H, so no residual measures their
  noise: every face is given the nominal σ ``LATTICE_SIGMA_PX`` (so they weigh alike, and the
  fit's gate on the σ of the focal lengths means what it says).
- ``faces_paper``: the paper's estimator (11)–(16): the target's families' vanishing points,
  each H (d, 0) (SPEC §4), then the DLT; refused when they are degenerate (three directions
  of one plane, features.vp_conditioning).
"""

from __future__ import annotations

import numpy as np

from uvs_cli.geometry.homography import normalize_h
from uvs_cli.geometry.rbar import rbar_from_vanishing_points
from uvs_cli.vision.faces import FacesFrame
from uvs_cli.vision.faces_view import face_board_corners, face_vanishing_point
from uvs_cli.vision.faces_structure import LATTICE_SIGMA_PX
from uvs_cli.vision.faces_target import FacesTarget
from uvs_cli.vision.features import similarity, vp_conditioning
from uvs_cli.vision.measurement import VP_CONDITIONING_MIN
from uvs_cli.vision.pinhole import PinholeFit, pinhole_fit


def common_faces(cur: FacesFrame, des: FacesFrame) -> list[int]:
    """Indices of the faces tracked in both frames."""
    return [k for k, (c, d) in enumerate(zip(cur.faces, des.faces)) if c.H is not None and d.H is not None]


def faces_pinhole(target: FacesTarget, cur: FacesFrame, des: FacesFrame) -> PinholeFit | None:
    """The pinhole fit of the faces tracked in both frames as boards; None with fewer than two
    (or no closed-form start). Check ``determined`` and ``converged`` before using its R̄."""
    ids = common_faces(cur, des)
    if len(ids) < 2:
        return None
    specs = [target.faces[k] for k in ids]
    cb = [face_board_corners(s, cur.faces[k].H) for s, k in zip(specs, ids)]
    db = [face_board_corners(s, des.faces[k].H) for s, k in zip(specs, ids)]
    return pinhole_fit(specs, cb, db, [(cur.faces[k].H, LATTICE_SIGMA_PX) for k in ids],
                       [(des.faces[k].H, LATTICE_SIGMA_PX) for k in ids])


def faces_paper(target: FacesTarget, cur: FacesFrame, des: FacesFrame) -> np.ndarray | None:
    """R̄ by (11)–(16) from the vanishing points of the target's families on faces tracked in
    both frames; None with fewer than four or when they are degenerate."""
    ids = set(common_faces(cur, des))
    fams = [f for f in target.families if f.face_index in ids]
    if len(fams) < 4:
        return None
    vc = normalize_h(np.array([face_vanishing_point(target.faces[f.face_index], cur.faces[f.face_index].H, f.axis)
                               for f in fams]))
    vd = normalize_h(np.array([face_vanishing_point(target.faces[f.face_index], des.faces[f.face_index].H, f.axis)
                               for f in fams]))
    Tc = similarity(np.vstack([cur.faces[k].corners for k in ids]))
    Td = similarity(np.vstack([des.faces[k].corners for k in ids]))
    if min(vp_conditioning(vc, Tc), vp_conditioning(vd, Td)) < VP_CONDITIONING_MIN:
        return None
    return rbar_from_vanishing_points(vc, vd)
