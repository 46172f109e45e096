"""R̄ = A R A⁻¹, the depth ratios α_i and the four points from the corners of two images.

``measure(target, cur, des, estimator)`` is stateless (it runs in worker processes). Estimators
of the same R̄, all selectable by name (see bench/results/vision.md for their accuracy):

- ``paper``: one vanishing point per target family, each the least-squares common point of the
  family's fitted lines, then the DLT of (11)–(16).
- ``naive``: the hand-written way, for comparison: ordinary least-squares lines y = m x + c (or
  x = m y + c) through every row and column of every board, their intersection by inhomogeneous
  least squares, then the same DLT.
- ``homography``: the family vanishing points read off each board's plane-to-image homography
  (fitted through all its corners), then the DLT (11)–(16).
- ``combined``: both boards' homographies combined linearly with their relative scale: the
  columns of H_b = λ_b A [r1 r2 t] satisfy [h1 h2]_cur = μ_b R̄ [h1 h2]_des, one unknown μ_b per
  board; one homogeneous least-squares system in (R̄, μ_1..μ_n), then (16).
- ``refined``: maximum likelihood over every corner of both images, started from ``combined``:
  the reprojection error of all corners under the model p* ~ H*_b b, p ~ [μ_b R̄ h*_b1,
  μ_b R̄ h*_b2, h_b3] b (Gauss–Newton with Levenberg damping, analytic Jacobian), subject to
  R̄ being similar to a rotation (sum of principal 2×2 minors = trace when det = 1), which
  every A R A⁻¹ satisfies: 7 degrees of freedom instead of the DLT's 8.
- ``rigid``: ``refined`` with the boards moving as one rigid body, so each board's third
  homography column is tied to R̄ as well: H_b ~ R̄ H*_b + (A x_f) e3ᵀ with one a = A x_f for
  all boards (exact for X = R X* + x_f). Needs no A and no rig geometry.
- ``pinhole``: maximum likelihood of the physical two-view model (vision.pinhole): one
  upper-triangular A for both images, each board's pose, the motion; R̄ = Â R̂ Â⁻¹. Falls back
  to ``rigid`` with fewer than two boards, where the two views leave A undetermined (close to
  the goal), or when its fit does not hold.
- ``best`` (default): ``pinhole``, the most accurate on bench/bench_scenes.py's random scene
  families (1.1–1.5× calibrated PnP with the true A, against 1.8–2.7× for ``rigid``), with its
  per-frame fallback to ``rigid`` where the views do not determine A (near the goal).
- ``known_camera`` (internal, not a configuration choice): ``pinhole``'s model with A known
  (``measure_many(..., camera=A)``, used by vision.camera.measure_with_camera once the log's
  own camera estimate is determined): only the poses are fitted, from one board up.
- ``paper_filtered`` / ``refined_filtered`` / ``rigid_filtered``: the same per-frame estimate, then the causal
  alpha–beta filter ``RbarFilter`` (past frames only). ``measure`` is stateless, so for these
  names the pipeline holds ``filter_for(name)`` and calls its ``update(result, t)`` on the
  frames in time order; ``filter_for`` returns None for the unfiltered names. On the benchmark's
  converging motion the filter's lag cancels its noise reduction (see the results table).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Callable, Generator, Sequence

import numpy as np

from uvs_cli.geometry.arrays import intersect, unique
from uvs_cli.geometry.batched import drive
from uvs_cli.geometry.depth import (RankOneRequest, RankOneScale, alpha_of, depth_system,
                                    rank_one_scale_many)
from uvs_cli.geometry.homography import DltSource, dlt_from, dlt_source, normalize_h
from uvs_cli.geometry.rbar import rbar_from_vanishing_points
from uvs_cli.status import Estimator, Status, TargetKindName
from uvs_cli.vision.detect import BoardCorners, FrameCorners
from uvs_cli.vision.features import (board_homographies, board_homography, fit_families, fit_family,
                                     homogeneous, homography_vp, similarity, vp_conditioning)
from uvs_cli.vision.measurement import (ALL_ESTIMATORS, ESTIMATORS, FILTERED, VP_CONDITIONING_MIN,
                                       VisionResult, rbar_conditioned, validated_many)
from uvs_cli.vision.measurement import similarity_defect as _similarity_defect
from uvs_cli.vision.mlfit import ML_SIMILARITY_WEIGHT, ml_rbar
from uvs_cli.vision.pinhole import (KnownCameraProblem, PinholeFit, PinholeStart, known_camera_starts, pinhole_solve,
                                   pinhole_start)
from uvs_cli.vision.target import Target

BEST = Estimator.PINHOLE   # what "best" runs on a ChArUco rig (bench/results/scenes.md)
# internal, not a config choice: the pinhole model with a known A (vision.camera), falling back
# to ``rigid`` like ``pinhole`` when its fit does not hold
KNOWN_CAMERA = "known_camera"

# the weight of the "similar to a rotation" invariant in ``refined`` (vision.mlfit)
SIMILARITY_WEIGHT = ML_SIMILARITY_WEIGHT
ML_MAX_RMS_PX = 1.0       # refined/rigid fits worse than this fall back to ``combined``


def _fail(status: Status, quality: dict, estimator: str, lines=None, points=None, points_des=None,
          vps=None) -> VisionResult:
    return VisionResult(status, None, None, points, points_des, vps, lines or [], quality, estimator)


def _four_points(target: Target, corners: BoardCorners, H: np.ndarray | None) -> np.ndarray | None:
    """O_1..O_4 as detected; a hidden one is read off the board homography when there is one."""
    bi, ids = target.coplanar
    mask, xy = corners.lookup(np.array(ids))
    if mask.all():
        return xy
    if H is None or len(corners) < 8:
        return None
    spec = target.boards[bi]
    p = homogeneous(spec.corner_xy(np.array(ids))) @ H.T
    out = p[:, :2] / p[:, 2:3]
    out[mask] = xy
    return out


def _naive_vp(corners: BoardCorners, spec, axis: str) -> np.ndarray | None:
    idx = spec.line_index(corners.ids, axis)
    lines = []
    for k in unique(idx):
        pts = corners.xy[idx == k]
        if len(pts) < 2:
            continue
        dx, dy = np.ptp(pts[:, 0]), np.ptp(pts[:, 1])
        if dx >= dy:
            m, c = np.polyfit(pts[:, 0], pts[:, 1], 1)      # y = m x + c
            lines.append([m, -1.0, c])
        else:
            m, c = np.polyfit(pts[:, 1], pts[:, 0], 1)      # x = m y + c
            lines.append([-1.0, m, c])
    if len(lines) < 2:
        return None
    L = np.array(lines)
    x, *_ = np.linalg.lstsq(L[:, :2], -L[:, 2], rcond=None)
    return normalize_h(np.array([x[0], x[1], 1.0]))


def _combined_rbar(Hs_cur: list[np.ndarray], Hs_des: list[np.ndarray], T_cur: np.ndarray,
                   T_des: np.ndarray) -> tuple[np.ndarray, float]:
    """Homogeneous LS for X = T_cur R̄ T_des⁻¹ and per-board scales s_b with
    s_b T_cur h_bk = X T_des h*_bk (k = 1, 2). Returns R̄ (det 1) and σ_min/σ_next (conditioning)."""
    nb = len(Hs_cur)
    M = np.zeros((nb, 2, 3, 9 + nb))       # rows (board b, column k, entry i), in that order
    for b, (Hc, Hd) in enumerate(zip(Hs_cur, Hs_des)):
        Ac, Ad = T_cur @ Hc[:, :2], T_des @ Hd[:, :2]
        nc, nd = np.linalg.norm(Ac), np.linalg.norm(Ad)
        Ac, Ad = Ac / nc, Ad / nd
        for i in range(3):
            M[b, :, i, 3 * i:3 * i + 3] = Ad.T     # (X hd)_i
        M[b, :, :, 9 + b] = -Ac.T                  # - s_b hc_i
    M = M.reshape(-1, 9 + nb)
    _, sv, vt = np.linalg.svd(M)
    X = vt[-1, :9].reshape(3, 3)
    R = np.linalg.solve(T_cur, X @ T_des)
    R = R / np.cbrt(np.linalg.det(R))
    cond = float(sv[-1] / sv[-2]) if len(sv) >= 2 and sv[-2] > 0 else 1.0
    return R, cond


def _refined_rbar(specs, cur_boards, des_boards, Hs_cur, Hs_des, rbar0, T_cur, T_des,
                  iterations: int = 50, similar_weight: float = 0.0,
                  rigid: bool = False) -> tuple[np.ndarray, float]:
    """Maximum-likelihood R̄ from every corner of both images (vision.mlfit): R̄ (det 1) and
    the RMS reprojection error in px. ``iterations`` caps the Levenberg–Marquardt iterations;
    the fit normally stops earlier, on its convergence test.

    ``rigid``: the boards move as one body, so H_b ~ R̄ H*_b + (A x_f) e3ᵀ with one a = A x_f
    for all boards (X = R X* + x_f, SPEC §1) instead of a free third column h_b3 each.
    """
    fit = ml_rbar(specs, cur_boards, des_boards, Hs_cur, Hs_des, rbar0, T_cur, T_des,
                  similar_weight, rigid, max_iterations=iterations)
    return fit.rbar, fit.rms_px


@dataclass
class _Desired:
    """What every frame measures against and that depends on the desired image alone: its
    board homographies and family fits, and (``memo``) whatever else a frame asks of it, each
    computed once per process. The values are shared by every frame's result: read-only."""
    Hd: list
    fits: list
    _memo: dict = field(default_factory=dict)

    def memo(self, key: Any, make: Callable[[], Any]) -> Any:
        if key not in self._memo:
            value = make()
            for a in (value if isinstance(value, tuple) else (value,)):
                if isinstance(a, np.ndarray):
                    a.flags.writeable = False
            self._memo[key] = value
        return self._memo[key]


_DES_CACHE: dict[tuple, _Desired] = {}


def _desired(target: Target, des: FrameCorners) -> _Desired:
    """Board homographies and family fits of the desired image. The desired corners are the
    same for every frame of a replay, so they are computed once per process (keyed by content)."""
    key = (target.sha256, target.path) + tuple(
        (b.ids.tobytes(), np.ascontiguousarray(b.xy).tobytes()) for b in des.boards)
    hit = _DES_CACHE.get(key)
    if hit is None:
        Hd = [board_homography(target.boards[i], des.boards[i]) for i in range(len(target.boards))]
        fits_d = [fit_family(target.boards[f.board_index], des.boards[f.board_index], f.axis)
                  for f in target.families]
        if len(_DES_CACHE) >= 8:
            _DES_CACHE.clear()
        hit = _DES_CACHE[key] = _Desired(Hd, fits_d)
    return hit


_DES_SOURCES: dict[bytes, DltSource] = {}


def _desired_source(xy_d: np.ndarray) -> DltSource:
    """The desired side of G's DLT (geometry.homography.dlt_source): the desired corners are
    the same in every frame that sees the same ones, so conditioned once (keyed by content)."""
    key = np.ascontiguousarray(xy_d, float).tobytes()
    hit = _DES_SOURCES.get(key)
    if hit is None:
        if len(_DES_SOURCES) >= 32:
            _DES_SOURCES.clear()
        hit = _DES_SOURCES[key] = dlt_source(homogeneous(xy_d))
    return hit


def measure(target: Target, cur: FrameCorners, des: FrameCorners,
            estimator: str = Estimator.BEST) -> VisionResult:
    """R̄, α and O_1..O_4 of the current image against the desired one (SPEC §2), for either
    target kind, checked by the validity rules of SPEC §2 (measurement.validated)."""
    return measure_many(target, [cur], des, estimator)[0]


def measure_many(target: Target, frames: Sequence[FrameCorners], des: FrameCorners,
                 estimator: str = Estimator.BEST, camera: np.ndarray | None = None,
                 homs: Sequence[Sequence[Any]] | None = None) -> list[VisionResult]:
    """``measure`` of each of ``frames`` against the same desired image, each frame on its own
    (the results do not depend on which frames go together), with the family lines, board
    homographies, pinhole fits and validity rules of all of them run at once (fit_families,
    board_homographies, pinhole_solve, validated_many: each frame takes the steps it takes
    alone, only the arithmetic is shared). For the frames of a replay segment this saves most
    of the interpreter's overhead, which is most of their cost. ``camera``: the known A that
    the internal estimator KNOWN_CAMERA measures with (vision.camera.measure_with_camera).
    ``homs``: each frame's board_homographies, when computed already (the same numbers)."""
    # the other kinds' modules only when a target of theirs is measured: a ChArUco replay's
    # start-up (its first frame) does not wait on their import
    if target.named_points:
        from uvs_cli.vision.vanishing import measure_points

        return validated_many([measure_points(target, cur, des, estimator) for cur in frames])
    if target.kind == TargetKindName.FACES:
        from uvs_cli.vision.faces_kind import measure_faces

        held = camera if estimator == KNOWN_CAMERA else None
        return validated_many([measure_faces(target, cur, des, estimator, held) for cur in frames])
    # every frame's family lines and board homographies in one pass each
    nf, nb = len(target.families), len(target.boards)
    fits = fit_families([(target.boards[f.board_index], cur.boards[f.board_index], f.axis)
                         for cur in frames for f in target.families])
    if homs is None:
        flat = board_homographies([(target.boards[b], cur.boards[b]) for cur in frames for b in range(nb)])
    else:
        flat = [h for frame_homs in homs for h in frame_homs]
    runs = [_measure_charuco(target, cur, des, estimator, fits[nf * i:nf * (i + 1)], flat[nb * i:nb * (i + 1)],
                             camera)
            for i, cur in enumerate(frames)]
    results = drive(runs, _answer)
    return validated_many(results)  # type: ignore[arg-type]


def _corner_residuals(target: Target, H: list, frame: FrameCorners) -> tuple[list, int]:
    """Each corner's distance (px) to where its board's homography puts it, per board with more
    than four corners, and their degrees of freedom (2n − 8 a board)."""
    res, dof = [], 0
    for i, h in enumerate(H):
        n = len(frame.boards[i])
        if h is not None and n > 4:
            p = homogeneous(target.boards[i].corner_xy(frame.boards[i].ids)) @ h[0].T
            res.append(np.linalg.norm(p[:, :2] / p[:, 2:3] - frame.boards[i].xy, axis=1))
            dof += 2 * n - 8
    return res, dof


def _answer(requests: list[Any]) -> list[Any]:
    """What measure_many's frames ask for, each kind answered for all of them at once: pinhole
    fits (pinhole_solve; a known camera's starts set up first, known_camera_starts) and the
    rank-one scale of α (rank_one_scale_many)."""
    out: list[Any] = [None] * len(requests)
    starts = {i: r for i, r in enumerate(requests) if isinstance(r, PinholeStart)}
    known = [i for i, r in enumerate(requests) if isinstance(r, KnownCameraProblem)]
    for i, st in zip(known, known_camera_starts([requests[i] for i in known]) if known else []):
        if st is not None:      # else no board seen in both images: no fit, the answer None
            starts[i] = st
    fits = sorted(starts)
    for i, fit in zip(fits, pinhole_solve([starts[i] for i in fits]) if fits else []):
        out[i] = fit
    scales = [i for i, r in enumerate(requests) if isinstance(r, RankOneRequest)]
    if scales:
        for i, sc in zip(scales, rank_one_scale_many(np.array([requests[i].M for i in scales]))):
            out[i] = sc
    return out


def _validity_evidence(target: Target, cur: FrameCorners, des: FrameCorners, fits_c: list,
                       fits_d: list, Hc: list, Hd: list, T_cur: np.ndarray,
                       T_des: np.ndarray) -> dict:
    """What measurement.validated reads: the oriented family vanishing points and line points
    of both images (families fitted in both), and every corner's residual against its board's
    homography (n corners, 2n − 8 degrees of freedom a board), which measure the corner noise."""
    use = [k for k in range(len(target.families)) if fits_c[k] is not None and fits_d[k] is not None]
    res_c, dof_c = _corner_residuals(target, Hc, cur)
    res_d, dof_d = _desired(target, des).memo("corner_residuals", lambda: _corner_residuals(target, Hd, des))
    res, dof = res_c + res_d, dof_c + dof_d
    return {"vp_c": np.array([fits_c[k].vp for k in use]).reshape(-1, 3),
            "vp_d": np.array([fits_d[k].vp for k in use]).reshape(-1, 3),
            "lines_c": [fits_c[k].line_points for k in use],
            "lines_d": [fits_d[k].line_points for k in use],
            "T_c": T_cur, "T_d": T_des,
            "corner_residuals": np.concatenate(res) if res else np.zeros(0), "sigma_dof": int(dof),
            "names": [f"{target.boards[target.families[k].board_index].name} "
                      f"{target.families[k].axis}" for k in use]}


def _measure_charuco(target: Target, cur: FrameCorners, des: FrameCorners,
                     estimator: str, fits_c: list, Hc: list, camera: np.ndarray | None = None
                     ) -> Generator[PinholeStart | KnownCameraProblem, PinholeFit, VisionResult]:
    """R̄, α and O_1..O_4 of a ChArUco target, before the validity rules, from the current
    image's family fits and board homographies (fit_families, board_homographies). A
    generator: it yields its pinhole fit's start (pinhole_start), or with a known camera the
    problem to start (KnownCameraProblem), and is sent the fit back (measure_many)."""
    if estimator == KNOWN_CAMERA and camera is None:
        raise ValueError(f"estimator {KNOWN_CAMERA!r} needs the camera matrix")
    if estimator not in ESTIMATORS and estimator not in FILTERED and estimator != KNOWN_CAMERA:
        raise ValueError(f"unknown estimator {estimator!r}; choose from {[str(e) for e in ESTIMATORS + tuple(FILTERED)]}")
    base = FILTERED.get(estimator, estimator)
    if base == Estimator.BEST:
        base = BEST
    nb = len(target.boards)
    quality: dict[str, float] = {
        "n_corners": float(cur.n_corners), "n_corners_des": float(des.n_corners),
        "n_tracked": float(sum(int(np.sum(b.tracked)) for b in cur.boards)),
    }
    dz = _desired(target, des)
    Hd, fits_d = dz.Hd, dz.fits
    for i in range(nb):
        if Hc[i] is not None:
            quality[f"homography_rms_px_{target.boards[i].name}"] = Hc[i][1]
    bi, ids = target.coplanar
    pts = _four_points(target, cur.boards[bi], None if Hc[bi] is None else Hc[bi][0])
    pts_des = dz.memo("points", lambda: _four_points(target, des.boards[bi], None if Hd[bi] is None else Hd[bi][0]))

    lines = [l for ff in fits_c if ff is not None for l in ff.lines]
    if any(ff is not None for ff in fits_c):
        quality["line_rms_px"] = float(max(ff.line_rms_px for ff in fits_c if ff is not None))
    if pts is not None:
        quality["n_points_from_homography"] = float(
            4 - int(cur.boards[bi].lookup(np.array(ids))[0].sum()))
    if pts is None or pts_des is None:
        return _fail(Status.NO_TARGET, quality, estimator, lines, pts, pts_des)

    fam_boards = [f.board_index for f in target.families]
    if base in (Estimator.PAPER,):
        if any(f is None for f in fits_c) or any(f is None for f in fits_d):
            return _fail(Status.NO_TARGET, quality, estimator, lines, pts, pts_des)
        vp_c = np.array([f.vp for f in fits_c])
        vp_d = np.array([f.vp for f in fits_d])
        quality["vp_rms"] = float(max(f.vp_rms for f in fits_c))
    elif base == Estimator.NAIVE:
        fams = [(b, a) for b in range(nb) for a in ("rows", "cols")]
        vc = [_naive_vp(cur.boards[b], target.boards[b], a) for b, a in fams]
        vd = [_naive_vp(des.boards[b], target.boards[b], a) for b, a in fams]
        if any(v is None for v in vc) or any(v is None for v in vd):
            return _fail(Status.NO_TARGET, quality, estimator, lines, pts, pts_des)
        vp_c, vp_d = np.array(vc), np.array(vd)
        fam_boards = [b for b, _ in fams]
    else:
        if any(Hc[f.board_index] is None or Hd[f.board_index] is None for f in target.families):
            return _fail(Status.NO_TARGET, quality, estimator, lines, pts, pts_des)
        vp_c = normalize_h(np.array([homography_vp(target.boards[f.board_index], Hc[f.board_index][0], f.axis)
                                     for f in target.families]))
        vp_d = dz.memo("vp_homography", lambda: normalize_h(np.array(
            [homography_vp(target.boards[f.board_index], Hd[f.board_index][0], f.axis) for f in target.families])))

    T_cur = similarity(np.vstack([b.xy for b in cur.boards if len(b)]))
    T_des = dz.memo("T", lambda: similarity(np.vstack([b.xy for b in des.boards if len(b)])))
    cond_d = dz.memo(("conditioning", base == Estimator.PAPER, base == Estimator.NAIVE),
                     lambda: vp_conditioning(vp_d, T_des, fam_boards))
    cond = min(vp_conditioning(vp_c, T_cur, fam_boards), cond_d)
    quality["vp_conditioning"] = cond
    vps_out = vp_c
    if base == Estimator.NAIVE:     # its own families are every row/col; report the target's families
        vps_out = None if any(f is None for f in fits_c) else np.array([f.vp for f in fits_c])
    if cond < VP_CONDITIONING_MIN:
        return _fail(Status.DEGENERATE_VANISHING_POINTS, quality, estimator, lines, pts, pts_des, vps_out)

    if base in (Estimator.PAPER, Estimator.NAIVE, Estimator.HOMOGRAPHY):
        rbar = rbar_from_vanishing_points(vp_c, vp_d)
    else:
        used = [i for i in range(nb) if Hc[i] is not None and Hd[i] is not None]
        rbar, c2 = _combined_rbar([Hc[i][0] for i in used], [Hd[i][0] for i in used], T_cur, T_des)
        quality["combined_conditioning"] = c2
        if base in (Estimator.REFINED, Estimator.RIGID, Estimator.PINHOLE, KNOWN_CAMERA):
            rbar, rms = yield from _refine(target, used, cur, des, Hc, Hd, rbar, T_des, base, quality, camera)
            quality["similarity_defect"] = abs(_similarity_defect(rbar_conditioned(rbar, T_des)))
            quality["refined_rms_px"] = rms
    if not np.all(np.isfinite(rbar)):
        return _fail(Status.DEGENERATE_VANISHING_POINTS, quality, estimator, lines, pts, pts_des, vps_out)

    res = yield from _with_depth(target, cur, des, rbar, pts, pts_des, vps_out, lines, quality, estimator)
    return replace(res, checks=_validity_evidence(target, cur, des, fits_c, fits_d, Hc, Hd,
                                                  T_cur, T_des))


def _refine(target: Target, used: list[int], cur: FrameCorners, des: FrameCorners, Hc: list, Hd: list,
            rbar: np.ndarray, T_des: np.ndarray, base: str, quality: dict, camera: np.ndarray | None = None
            ) -> Generator[PinholeStart | KnownCameraProblem, PinholeFit | None, tuple[np.ndarray, float]]:
    """R̄ and its fit's RMS reprojection error (px) of the maximum-likelihood estimators, started
    from ``combined``'s R̄. A fit that explains the corners worse than a pixel means its model
    does not hold (a board moved on the rig, a bad corner), and a rigid fit that does not
    converge has run off to its degenerate boundary (no translation left to tie the boards'
    scales, see vision.mlfit): pinhole falls back to rigid, rigid to refined, refined to the
    linear estimate, and the quality record says so."""
    specs = [target.boards[i] for i in used]
    cur_b, des_b = [cur.boards[i] for i in used], [des.boards[i] for i in used]
    H_c, H_d = [Hc[i][0] for i in used], [Hd[i][0] for i in used]
    rms = float("nan")
    if base in (Estimator.PINHOLE, KNOWN_CAMERA):
        homs = ([Hc[i] for i in used], [Hd[i] for i in used])
        # the fit, by whoever drives us; a known camera's start is set up there too, with the
        # other frames' (known_camera_starts)
        ask = (pinhole_start(specs, cur_b, des_b, *homs) if base == Estimator.PINHOLE
               else KnownCameraProblem(camera, specs, cur_b, des_b, *homs))
        fit = (yield ask) if ask is not None else None
        if fit is not None:
            quality[f"{base}_iterations"] = float(fit.iterations)
            if base == "pinhole":
                quality["pinhole_sigma_f"] = fit.sigma_f
            quality[f"{base}_converged"] = float(fit.converged)
            quality[f"{base}_rms_px"] = fit.rms_px
        if fit is not None and fit.converged and fit.rms_px < ML_MAX_RMS_PX:
            return fit.rbar, fit.rms_px
        quality[f"{base}_rejected"] = 1.0
        base = Estimator.RIGID
    # one conditioning for both images, so that X = T R̄ T⁻¹ stays similar to R̄
    for rigid in ((True, False) if base == Estimator.RIGID else (False,)):
        fit = ml_rbar(specs, cur_b, des_b, H_c, H_d, rbar, T_des, T_des, SIMILARITY_WEIGHT, rigid)
        rms = fit.rms_px
        quality["ml_iterations"] = float(fit.iterations)
        quality["ml_converged"] = float(fit.converged)
        if rigid:
            quality["ml_scale_ratio"] = fit.scale_ratio
        if fit.usable and rms < ML_MAX_RMS_PX:
            return fit.rbar, rms
        quality["ml_rejected"] = quality.get("ml_rejected", 0.0) + 1.0
    return rbar, rms


def _with_depth(target, cur, des, rbar, pts, pts_des, vps, lines, quality, estimator
                ) -> Generator[RankOneRequest, RankOneScale, VisionResult]:
    """α_i from G fitted over every corner of the coplanar board seen in both images (SPEC §2):
    geometry.depth.depth_ratios, its λ asked for (RankOneRequest) and sent back by the driver."""
    bi, ids = target.coplanar
    c, d = cur.boards[bi], des.boards[bi]
    common = intersect(c.ids, d.ids)
    if len(common) < 4:
        return _fail(Status.NO_TARGET, quality, estimator, lines, pts, pts_des, vps)
    _, xy_c = c.lookup(common)
    _, xy_d = d.lookup(common)
    G = dlt_from(_desired_source(xy_d), homogeneous(xy_c))      # pixel_homography(xy_d, xy_c)
    p = homogeneous(xy_d) @ G.T
    quality["g_rms_px"] = float(np.sqrt(np.mean(np.sum((p[:, :2] / p[:, 2:3] - xy_c) ** 2, axis=1))))
    M, den = depth_system(G, rbar, pts_des)
    alpha = alpha_of((yield RankOneRequest(M)).lam, den)     # depth_ratios(G, rbar, pts_des)
    if not np.all(np.isfinite(alpha)) or np.any(alpha <= 0):
        return VisionResult(Status.BAD_DEPTH, rbar, None, pts, pts_des, vps, lines, quality, estimator, G)
    return VisionResult(Status.OK, rbar, alpha, pts, pts_des, vps, lines, quality, estimator, G)


# each estimator's fallback when its fit does not hold (_refine), to the linear estimate
FALLBACK: dict[str, Estimator] = {Estimator.PINHOLE: Estimator.RIGID, Estimator.RIGID: Estimator.REFINED,
                                  Estimator.REFINED: Estimator.COMBINED}


def estimator_used(estimator: str, quality: dict) -> str:
    """The estimator whose R̄ a frame carries: the run's (resolved) estimator, or the one its
    fallbacks ended at, as the frame's quality record says (pinhole_rejected, ml_rejected;
    for a faces frame rigid_fallback or dlt_fallback: measured by the faces' rigid-body fit, or by
    the DLT of their vanishing points)."""
    name = resolve_estimator(estimator) if estimator in ALL_ESTIMATORS else estimator
    base = FILTERED.get(name, name)
    if quality.get("dlt_fallback"):         # faces: the fit gave way to the DLT of (11)–(16)
        return Estimator.PAPER + ("_filtered" if name in FILTERED else "")
    if quality.get("rigid_fallback"):       # faces: the pose fit gave way to the rigid-body fit
        return Estimator.RIGID + ("_filtered" if name in FILTERED else "")
    if base in (Estimator.PINHOLE, KNOWN_CAMERA) and quality.get(f"{base}_rejected"):
        base = Estimator.RIGID
    for _ in range(int(quality.get("ml_rejected", 0.0))):
        base = FALLBACK.get(base, base)
    return base + ("_filtered" if name in FILTERED else "")


def resolve_estimator(estimator: str) -> str:
    """The concrete per-frame estimator behind a name ("best" -> BEST), for output metadata;
    a ``*_filtered`` name keeps its suffix. ValueError for an unknown name."""
    if estimator not in ALL_ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; choose from {[str(e) for e in ALL_ESTIMATORS]}")
    return BEST if estimator == Estimator.BEST else estimator
