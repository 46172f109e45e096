"""The log's own camera: one A estimated from the views seen so far, and frames measured with it.

A is the same in every frame of a log (one camera, not refocused), so the views accumulate:
``CameraEstimate.add(view)`` takes each image's boards in time order (the desired image first)
and refits A (vision.selfcal: Zhang's model over every view, the boards as one rig) on a
schedule that depends only on the data. The estimate at frame k comes from the desired image
and frames ≤ k only (causal: what a controller running online could know).

Refits: the information the views carry on A is tracked as they arrive (each new view's pose
fitted under the current A and rig and marginalised, vision.selfcal.view_information), and A
is refitted over all the views (or MAX_FIT_VIEWS of them spread over the log, fit_views) when
the trace of its marginal covariance has fallen by REFIT_FACTOR since the last fit (about each
doubling of the information), until Â is settled (SETTLED_SIGMA): from then on a view changes
nothing, so none is taken in. Before the first
fit, a fit is tried on each view until Zhang's closed form exists. Nothing depends on timing,
the number of workers or the order in which anything but the views arrived.

The controller never sees Â: ``measure_with_camera`` returns, like every estimator, R̄ = Â R̂ Â⁻¹
(R̂ from the poses of the current and desired views fitted under Â in one problem), α and the
four points, checked by the same SPEC §2 validity rules.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from uvs_cli.geometry.arrays import unique
from uvs_cli.vision.detect import FrameCorners
from uvs_cli.vision.estimators import KNOWN_CAMERA, measure_many
from uvs_cli.vision.features import board_homographies
from uvs_cli.vision.measurement import VisionResult
from uvs_cli.vision.pinhole import board_weights
from uvs_cli.vision.selfcal import (CameraView, SelfCalFit, ViewBoard, WarmStart, a_covariance, selfcal_fit,
                                    view_information, view_informations)
from uvs_cli.vision.target import Target

__all__ = ["CameraModel", "CameraEstimate", "CameraView", "camera_view", "measure_with_camera",
           "measure_many_with_camera", "whole_log_estimate",
           "fit_views", "REFIT_FACTOR", "DETERMINED_SIGMA", "SETTLED_SIGMA", "FIT_MAX_RMS_PX", "MAX_FIT_VIEWS"]

MIN_CORNERS = 6          # a board with fewer corners (2n − 8 < 4 degrees of freedom) is left out
REFIT_FACTOR = 2.0       # refit when tr Cov(Â) has fallen by this factor since the last fit
# A refit uses at most this many views, spread evenly over the log so far (the desired image and
# the newest view always among them): its cost and memory then stop growing with the log (a fit
# over 850 views took 2.3 s and 100 MB more than one over 190), while 200 well-spread views
# leave Â's error far below what R̄ feels (R̄'s relative rotation cancels most of it)
MAX_FIT_VIEWS = 200
# Â is used for measuring once the 1σ of each of its five parameters is below this share of the
# focal length. The current and desired views are fitted under Â in one problem, so most of an
# error of Â cancels in their relative rotation: on 12-frame logs of the ChArUco families (starts
# 3–30° away) Â used from 2 % on measured 0.79–0.86× calibrated PnP's median under 1° and
# 0.93–1.01× over all frames, where 0.3 % left most frames of small boards to the per-frame fit
# (2.0× PnP under 1°; bench/results/camera.md)
DETERMINED_SIGMA = 0.02
# ... and once its views fit one camera and one rigid rig to this RMS (px) or better: what a
# detector or tracker delivers on a real image is a few tenths of a pixel (validity's
# SIGMA_PRIOR_PX), so a worse fit means the model does not hold (faces not the rectangles they
# were given as, or not one rigid body), and then neither do Â and its σ: on ViSP castel and
# rbt/sequence the faces' rigs fitted to 0.86 and 1.6 px with Â 30–260 px from the calibration
# at a 1σ of 2–15 px
FIT_MAX_RMS_PX = 0.5
# Â is settled once the 1σ of each of its five parameters is below this share of the focal
# length: no later view is taken in (no view information, no refit). Â then moves R̄ by far less
# than the corners' noise does: on bench_replay's 900-frame log, settling at 0.03 % (0.3 px at
# f = 1000, reached at frame 308) left R̄'s median error at 0.0115° against 0.0113° refitting to
# the end, and saved a fifth of the replay's CPU; at 0.1 % it rose to 0.0127°
SETTLED_SIGMA = 3e-4
PARAMETERS = ("fx", "fy", "skew", "cx", "cy")


@dataclass(frozen=True)
class CameraModel:
    """One estimate of A (what measure_with_camera needs; pickles to workers)."""
    A: np.ndarray              # (3,3), A[2,2] = 1
    sigma: np.ndarray          # (5,) 1σ of fx, fy, skew, cx, cy in px (inf: not determined)
    n_views: int               # views the fit used
    version: int               # 1 for the first fit, +1 at each refit
    converged: bool
    rms_px: float

    def within(self, share: float) -> bool:
        """Whether the fit converged with every 1σ below ``share`` of the focal length."""
        f = 0.5 * (self.A[0, 0] + self.A[1, 1])
        return bool(self.converged and np.all(np.isfinite(self.sigma)) and np.max(self.sigma) <= share * f)

    @property
    def determined(self) -> bool:
        """Whether Â is good enough to measure with (DETERMINED_SIGMA, FIT_MAX_RMS_PX)."""
        return self.within(DETERMINED_SIGMA) and self.rms_px <= FIT_MAX_RMS_PX

    def describe(self) -> dict[str, float]:
        """{fx, fy, skew, cx, cy, their sigma_*, and the fit's rms_px} in px, for the quality
        record."""
        a = (self.A[0, 0], self.A[1, 1], self.A[0, 1], self.A[0, 2], self.A[1, 2])
        out = {k: float(v) for k, v in zip(PARAMETERS, a)}
        out.update({f"sigma_{k}": float(s) for k, s in zip(PARAMETERS, self.sigma)})
        out["rms_px"] = float(self.rms_px)
        return out


def camera_view(target: Target, corners: FrameCorners,
                homs: Sequence[tuple[np.ndarray, float] | None] | None = None) -> CameraView:
    """One image's boards for the camera fit: each board with MIN_CORNERS corners or more, its
    homography (board_homographies', or ``homs`` when already computed) and the 1σ of its
    corners (vision.pinhole.board_weights, from the homography residuals). The boards are the
    target's metric planes (a faces target's faces, whose tracked corners carry their own
    homographies: ``corners.homographies``)."""
    planes = target.planes
    nb = len(planes)
    if homs is None:
        homs = getattr(corners, "homographies", None)
    if homs is None:
        homs = board_homographies([(planes[i], corners.boards[i]) for i in range(nb)])
    seen = [i for i in range(nb) if homs[i] is not None and len(corners.boards[i]) >= MIN_CORNERS]
    w = board_weights([corners.boards[i] for i in seen], [homs[i][1] for i in seen]) if seen else ()
    out = []
    for i, wt in zip(seen, w):
        c = corners.boards[i]
        g = np.column_stack([planes[i].corner_xy(c.ids), np.zeros(len(c))])
        out.append(ViewBoard(i, g, np.asarray(c.xy, float), homs[i][0], float(wt)))
    return CameraView(tuple(out))


class CameraEstimate:
    """The causal estimate of A over a log's views (module docstring). ``add`` the desired
    image's view first, then each frame's in time order; ``current`` is the estimate to measure
    that frame with (None before the first fit)."""

    def __init__(self, refit_factor: float = REFIT_FACTOR, max_views: int = MAX_FIT_VIEWS) -> None:
        self.refit_factor = refit_factor
        self.max_views = max_views
        self.views: list[CameraView] = []
        self.fit: SelfCalFit | None = None
        self.current: CameraModel | None = None
        self._info: np.ndarray | None = None        # information on θ of every view so far
        self._trace_at_fit = np.inf                 # tr Cov(Â) at the last fit
        self.refits: list[int] = []                 # the number of views at each fit
        # per view, its pose under the last fit's A and rig (or None): where the next refit
        # starts it (selfcal.WarmStart), so a refit starts next to its optimum
        self._poses: list[tuple | None] = []

    def add(self, view: CameraView) -> bool:
        """Take one more view; True when A was refitted (``current`` changed)."""
        if self.fit is None or not view.boards:
            return self._add(view, None)
        return self._add(view, *view_information(self.fit, view))

    def add_many(self, views: Sequence[CameraView]) -> list[CameraModel | None]:
        """``add`` of each view in turn, with the same result: ``current`` after each; the
        information of the views up to the next refit computed together
        (vision.selfcal.view_informations)."""
        out: list[CameraModel | None] = []
        while len(out) < len(views):
            rest = views[len(out):]
            if self.fit is None:
                self._add(rest[0], None)
                out.append(self.current)
                continue
            if self.settled:
                out.extend([self.current] * len(rest))
                break
            fit = self.fit
            infos = view_informations(fit, rest)
            for view, (info, pose) in zip(rest, infos):
                self._add(view, info, pose)
                out.append(self.current)
                if self.fit is not fit:     # refitted: the rest's information is at the new fit
                    break
        return out

    @property
    def settled(self) -> bool:
        """Whether Â measures (determined) and is known well enough that no later view can move
        R̄ measurably (SETTLED_SIGMA): an Â its views do not fit keeps being refitted."""
        m = self.current
        return m is not None and m.determined and m.within(SETTLED_SIGMA)

    def _add(self, view: CameraView, info: np.ndarray | None, pose: tuple | None = None) -> bool:
        """``add``, with the view's information at the current fit (None: it adds none) and its
        pose there."""
        if self.settled:
            return False
        self.views.append(view)
        self._poses.append(pose)
        if not view.boards:
            return False
        if self.fit is None:
            return self.refit()
        if info is not None:
            self._info = info if self._info is None else self._info + info
        # a discrete decision on a quantity of the data: each view moves the trace by percents,
        # so rounding (another CPU's BLAS) flips it only for a view landing within ~1e-12 of
        # the threshold
        if self.trace() <= self._trace_at_fit / self.refit_factor:
            return self.refit()
        return False

    def trace(self) -> float:
        """tr Cov(Â) (px²) of the views so far, at the last fit's A and rig."""
        if self._info is None or self.fit is None:
            return float("inf")
        return float(np.trace(a_covariance(self._info, self.fit.f0)))

    def refit(self) -> bool:
        """Fit A over every view so far (also what a whole-log estimate calls at the end);
        False when Zhang's closed form is not available yet."""
        views, scale = fit_views(self.views, self.max_views)
        self._poses += [None] * (len(self.views) - len(self._poses))   # views set, not added
        warm = None
        if self.fit is not None:
            pose_of = {id(v): p for v, p in zip(self.views, self._poses)}
            warm = WarmStart(self.fit, tuple(pose_of.get(id(v)) for v in views))
        fit = selfcal_fit(views, warm=warm)
        if fit is None:
            return False
        if fit.converged:
            index = {id(v): k for k, v in enumerate(self.views)}
            for v, pose in zip(views, fit.poses):
                if pose is not None and id(v) in index:
                    self._poses[index[id(v)]] = pose
        self.refits.append(len(self.views))
        # the information of every view so far, for the schedule: the fitted views' scaled by
        # how many views they stand for (exactly theirs while every view is fitted)
        info = fit.info * scale
        if not fit.converged and self.current is not None and self.current.converged:
            # keep measuring with the last converged estimate; the schedule moves on all the
            # same (the next refit waits for the information to grow again), so a fit that
            # does not converge is not retried on every frame
            self._trace_at_fit = float(np.trace(a_covariance(info, fit.f0)))
            return False
        self.fit = fit
        self._info = info
        self._trace_at_fit = self.trace()
        sigma = np.sqrt(np.diag(fit.covariance_A()))
        self.current = CameraModel(fit.A, sigma, sum(p is not None for p in fit.poses), len(self.refits),
                                   fit.converged, fit.rms_px)
        return True


def fit_views(views: Sequence[CameraView], most: int = MAX_FIT_VIEWS) -> tuple[list[CameraView], float]:
    """The views a fit of A uses: every one, or ``most`` of those with boards at evenly spaced
    places (the first and the last among them: a function of their count only, so the same on
    any machine and for any --jobs); and how many views each fitted one stands for."""
    seen = [v for v in views if v.boards]
    if len(seen) <= most:
        return list(views), 1.0
    pick = unique(np.round(np.linspace(0, len(seen) - 1, most)).astype(int))
    return [seen[i] for i in pick], len(seen) / len(pick)


def whole_log_estimate(views: Sequence[CameraView]) -> CameraModel | None:
    """One fit over every view of a log (offline analysis, not causal); None when Zhang's
    closed form is not available on them."""
    est = CameraEstimate(max_views=max(1, len(views)))     # the caller chose the views already
    est.views = list(views)
    est.refit()
    return est.current


def measure_with_camera(target: Target, corners: FrameCorners, desired: FrameCorners,
                        camera: CameraModel | CameraEstimate | None,
                        fallback: str = "best") -> VisionResult:
    """R̄, α and the four points of one frame measured with a known camera (SPEC §2's rules
    applied as for every estimator): R̂ from the poses of the boards in the current and the
    desired image fitted under Â in one problem (vision.pinhole's model with A held), R̄ =
    Â R̂ Â⁻¹, α from the pixel homography and R̄ as always. Where there is no camera yet, or it is
    not determined, today's ``fallback`` estimator measures the frame; the quality record says
    which (``camera_used`` 1 or 0, ``camera_undetermined`` 1 when it was not determined) and
    gives Â with its 1σ. A points target (no metric plane) is always measured by ``fallback``
    (``camera_no_metric_plane``)."""
    return measure_many_with_camera(target, [corners], desired, camera, fallback)[0]


def measure_many_with_camera(target: Target, frames: Sequence[FrameCorners], desired: FrameCorners,
                             camera: CameraModel | CameraEstimate | None,
                             fallback: str = "best", homs: Sequence | None = None) -> list[VisionResult]:
    """measure_with_camera of each of ``frames`` with the same camera, their fits run at once
    (estimators.measure_many: each frame takes the steps it takes alone, so the numbers are the
    same as one by one, for a fraction of the interpreter's work). ``homs``: each frame's
    board_homographies, when computed already."""
    model = camera.current if isinstance(camera, CameraEstimate) else camera
    points = not target.metric_plane     # named points: no metric plane
    described = {f"camera_{k}": v for k, v in model.describe().items()} if model is not None else {}
    if points or model is None or not model.determined:
        out = []
        for res in measure_many(target, frames, desired, fallback, homs=homs):
            q = dict(res.quality, camera_used=0.0, camera_undetermined=float(not points))
            if points:
                q["camera_no_metric_plane"] = 1.0
            q.update(described)
            out.append(_with_quality(res, q))
        return out
    return [_with_quality(res, dict(res.quality, camera_used=1.0, camera_undetermined=0.0, **described))
            for res in measure_many(target, frames, desired, KNOWN_CAMERA, camera=model.A, homs=homs)]


def _with_quality(res: VisionResult, quality: dict) -> VisionResult:
    return replace(res, quality=quality)
