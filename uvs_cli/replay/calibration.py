"""Where the camera matrix Â that measures R̄ comes from, frame by frame (``calibration:``).

- ``causal`` (default): the log's own camera learned as the log goes (vision.camera
  CameraEstimate): the desired image's boards, then each frame's, in frame order; frame k is
  measured with the Â of the desired image and frames ≤ k once Â is determined, and by the
  per-frame estimator before that (the quality record says why: ``camera_undetermined``).
  What a controller running online could know, so a live loop and the replay agree.
- ``whole-log``: one Â fitted over the desired image and the log's frames (a pre-pass,
  :func:`whole_log_camera`), used for every frame: offline analysis, not causal.
- ``per-frame``: no camera estimate; each frame measured on its own (the estimator's R̄).

The controller never sees Â: it receives R̄ = Â R̂ Â⁻¹ and α as from any estimator, and its
gains still come from the user's bounds (31). :func:`bounds_violations` says when Â (or its 3σ
box) leaves those bounds, where the guarantee of (31) does not hold for this camera.

Imports vision only (and the replay's frame functions for the pre-pass).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable

import numpy as np

from uvs_cli.status import CALIBRATION_MODES
from uvs_cli.vision.target_kind import kind_of
from uvs_cli.vision.camera import CameraEstimate, CameraModel, camera_view, measure_with_camera, whole_log_estimate

__all__ = ["CALIBRATION_MODES", "StepCamera", "learns_camera", "bounds_violations", "bounds_words", "whole_log_camera",
           "WHOLE_LOG_VIEWS", "BOUNDS_SIGMA"]

# at most this many frames (evenly spaced by index) in the whole-log fit: views of nearby frames
# repeat each other, and the fit's cost grows with their number
WHOLE_LOG_VIEWS = 200
BOUNDS_SIGMA = 3.0       # the box of Â ± 3σ is checked against the bounds
CURRENT: Any = object()  # StepCamera's methods: the Â current now (a frame's own, by default)


def learns_camera(target: Any, mode: str) -> bool:
    """Whether the step learns Â from the frames as they come (the causal estimate, which reads
    each frame's camera view): ``calibration: causal`` and a target with a metric plane."""
    return mode == "causal" and kind_of(target).metric_plane


class StepCamera:
    """The camera part of a ServoStep: ``add`` each frame's corners in frame order, then
    ``measure`` the frame (with Â once it is determined, else with ``per_frame()``)."""

    # the last Â judged against the bounds, with its verdicts (usable, camera_outside_bounds):
    # Â changes at a refit, a handful of times a log, and is judged for every frame
    _judged: tuple[Any, bool, str | None] | None = None

    def __init__(self, target: Any, desired: Any, mode: str, fixed: CameraModel | None = None,
                 bounds: Any = None) -> None:
        if mode not in CALIBRATION_MODES:
            raise ValueError(f"calibration must be one of {', '.join(CALIBRATION_MODES)}, got {mode!r}")
        self.target, self.desired, self.mode, self.bounds = target, desired, mode, bounds
        self.points = not kind_of(target).metric_plane   # no metric plane: measured frame by frame
        self.estimate = CameraEstimate() if learns_camera(target, mode) else None
        self.fixed = fixed if mode == "whole-log" else None
        self.refitted = False        # the last add() refitted Â
        self._told = 0               # the version of Â changed() last gave
        if self.estimate is not None:
            self.refitted = self.estimate.add(camera_view(target, desired))

    @property
    def active(self) -> bool:
        return self.mode != "per-frame"

    @property
    def model(self) -> CameraModel | None:
        """The Â this frame is measured with (None: not fitted yet, or per-frame)."""
        if self.estimate is not None:
            return self.estimate.current
        return self.fixed

    def add(self, corners: Any, view: Any = None) -> bool:
        """One frame's boards (causal mode); True when Â was refitted on them. ``view``: their
        camera_view, when a worker computed it already."""
        self.refitted = False
        if self.estimate is not None and corners is not None and not self.estimate.settled:
            self.refitted = self.estimate.add(view if view is not None else camera_view(self.target, corners))
        return self.refitted

    def add_many(self, corners: list[Any], views: list[Any]) -> list[Any]:
        """``add`` of each frame's boards in turn (``views``: their camera_view, computed
        already); the Â current after each (CameraModel or None), the same as one by one."""
        if self.estimate is None or self.estimate.settled:     # no view would change Â
            return [self.model] * len(corners)
        before = self.estimate.current
        out = self.estimate.add_many([v if v is not None else camera_view(self.target, c)
                                      for c, v in zip(corners, views)])
        self.refitted = bool(out) and out[-1] is not before   # refitted on one of them
        return out

    def settled(self) -> CameraModel | None:
        """The Â every later frame is measured with, once the causal estimate has settled
        (vision.camera.SETTLED_SIGMA) and may measure; else None."""
        if self.estimate is None or not self.estimate.settled:
            return None
        return self.measures_with()

    @property
    def needs_views(self) -> bool:
        """Whether add() reads the frames' camera views (causal mode)."""
        return self.estimate is not None

    def changed(self, model: Any = CURRENT) -> CameraModel | None:
        """Â (the frame's ``model``, by default the current one) when it differs from the one
        this last returned (once per fit: /uvs/camera_info)."""
        m: CameraModel | None = self.model if model is CURRENT else model
        if m is None or not self.active or m.version == self._told:
            return None
        self._told = m.version
        return m

    def usable(self, model: CameraModel | None) -> bool:
        """Whether ``model`` may measure a frame: determined, and not outside the config's bounds
        by more than BOUNDS_SIGMA of its σ. The bounds are what the user knows of A (the gains
        rest on them); an Â that contradicts them that clearly, with or without a small σ, has
        been fitted to something else than the camera (faces whose sizes are off, a bent board),
        so frames are measured by the estimator instead, as without a camera estimate."""
        if model is None:
            return False
        return self._judge(model)[1]

    def _judge(self, model: CameraModel) -> tuple[Any, bool, str | None]:
        """(model, usable, its bounds words or None: not worded yet), kept for the next frame."""
        if self._judged is None or self._judged[0] is not model:
            ok = model.determined and (self.bounds is None or not bounds_violations(model, self.bounds, -BOUNDS_SIGMA))
            self._judged = (model, ok, None)
        return self._judged

    def measures_with(self, model: Any = CURRENT) -> CameraModel | None:
        """The Â a frame added with ``model`` current is measured with (None: the estimator)."""
        m: CameraModel | None = self.model if model is CURRENT else model
        if not self.active or self.points or not self.usable(m):
            return None
        return m

    def measure(self, corners: Any, per_frame: Callable[[], Any], model: Any = CURRENT,
                given: Any = None) -> Any:
        """The frame measured with Â (the frame's ``model``, by default the current one) when it
        is determined; else ``per_frame()`` (the estimator's own measurement) with the reason in
        its quality record. ``given``: measure_with_camera of these corners with this very Â,
        computed in a worker already (the same numbers)."""
        if not self.active:
            return per_frame()
        model = self.model if model is CURRENT else model
        if not self.points and self.usable(model):
            vr = given if given is not None else measure_with_camera(self.target, corners, self.desired, model)
            return self._checked(vr, model)
        vr = per_frame()
        determined = model is not None and model.determined
        q = dict(getattr(vr, "quality", None) or {}, camera_used=0.0,
                 camera_undetermined=float(not self.points and not determined))
        if self.points:
            q["camera_no_metric_plane"] = 1.0
        if model is not None:
            q.update({f"camera_{k}": v for k, v in model.describe().items()})
        if determined and not self.points:          # determined, but it contradicts the bounds
            q["camera_contradicts_bounds"] = 1.0
            return self._checked(replace(vr, quality=q), model)
        return replace(vr, quality=q)

    def _checked(self, vr: Any, model: CameraModel) -> Any:
        """``camera_outside_bounds`` in the quality record: where the determined Â (or its 3σ
        box) leaves the config's bounds, in words ("" when it does not)."""
        if self.bounds is None:
            return vr
        _, ok, words = self._judge(model)
        if words is None:
            words = bounds_words(model, self.bounds)
            self._judged = (model, ok, words)
        return replace(vr, quality=dict(vr.quality, camera_outside_bounds=words))


def bounds_words(model: CameraModel, bounds: Any) -> str:
    """bounds_violations in words: "fx = 801.2 outside a11 in [850, 1000]" where the estimate
    itself is outside, "skew = 0.236 ± 14.1 (3σ) reaches outside |a12| <= 8.79" where only its
    box is ("" when neither)."""
    itself = {n for n, _, _ in bounds_violations(model, bounds, 0.0)}
    sigma = dict(zip(("fx", "fy", "skew", "cx", "cy"), np.asarray(model.sigma, float) * BOUNDS_SIGMA))
    return "; ".join(f"{n} = {v:.6g} outside {b}" if n in itself else
                     f"{n} = {v:.6g} ± {sigma[n]:.3g} ({BOUNDS_SIGMA:g}σ) reaches outside {b}"
                     for n, v, b in bounds_violations(model, bounds))


def bounds_violations(model: CameraModel, bounds: Any, n_sigma: float = BOUNDS_SIGMA) -> list[tuple[str, float, str]]:
    """Where Â or its ``n_sigma`` box leaves the config's bounds (Assumption 1: a11 = fx,
    a22 = fy in [min, max]; |a12| = |skew|, |a13| = |cx|, |a23| = |cy| below their maxima):
    [(parameter, estimate, the bound in words)]. Empty: (31)'s guarantee covers this camera."""
    A, s = model.A, np.where(np.isfinite(model.sigma), model.sigma, 0.0) * n_sigma
    out: list[tuple[str, float, str]] = []
    for name, key, value, sd in (("fx", "a11", A[0, 0], s[0]), ("fy", "a22", A[1, 1], s[1])):
        lo, hi = getattr(bounds, key)
        if value - sd < lo or value + sd > hi:
            out.append((name, float(value), f"{key} in [{lo:g}, {hi:g}]"))
    for name, key, value, sd in (("skew", "a12_max", A[0, 1], s[2]), ("cx", "a13_max", A[0, 2], s[3]),
                                 ("cy", "a23_max", A[1, 2], s[4])):
        hi = float(getattr(bounds, key))
        if abs(value) + sd > hi:
            out.append((name, float(value), f"|{key[:3]}| <= {hi:g}"))
    return out


def whole_log_camera(inputs: Any, desired: Any, target: Any) -> CameraModel | None:
    """One Â over the desired image and the frames ``inputs`` yields (FrameInputs with
    detected corners, of a data-determined subsample of the log): vision.camera's
    whole_log_estimate. None when Zhang's closed form is not available on them."""
    views = [camera_view(target, desired)]
    views += [camera_view(target, inp.corners) for inp in inputs if inp.corners is not None]
    return whole_log_estimate(views)


def subsample_stride(n_frames: int, most: int = WHOLE_LOG_VIEWS) -> int:
    """Every how many frames the whole-log pre-pass detects (a function of the frame count only)."""
    return max(1, -(-int(n_frames) // most))
