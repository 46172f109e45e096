"""What a replay sums up to (SPEC §6): frames, invalid frames by status, convergence, the final
errors and the --min-valid verdict, from a few numbers kept per frame (:class:`Trace`)."""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uvs_cli.replay.step import FrameResult
from uvs_cli.vision.camera import FIT_MAX_RMS_PX

__all__ = ["ReplaySummary", "Trace", "convergence_time", "summarize", "percent"]


@dataclass
class ReplaySummary:
    out: Path
    frames: int
    valid: int
    invalid_by_status: dict[str, int]
    time_to_convergence: float | None      # None unless ``converged``
    final_e_norm: float | None
    final_qv_norm: float | None
    seconds: float
    fps: float
    warnings: list[str] = field(default_factory=list)
    valid_fraction: float = 0.0            # valid / frames (0 for an empty log)
    min_valid: float = 0.5                 # the --min-valid threshold applied
    min_valid_ok: bool = True              # valid_fraction >= min_valid (and some frame valid)
    verdict: str = "ok"                    # "ok", or why the run fails its checks, in words
    converged: bool = False                # ended converged over its valid frames, and enough were valid
    desired_frame: int | None = None       # index (from 0) of the desired image in the log, when it is one
    reasons: dict[str, str] = field(default_factory=dict)  # invalid status -> its most common reason
    rotation_below_noise: int = 0          # valid frames with q̄_v = 0 exactly: no rotation command
    notes: list[str] = field(default_factory=list)  # what the numbers above mean, in words
    outside_bounds: str = ""               # where the last determined Â leaves the config's bounds
    input_damaged: bool = False            # damage cost messages of the log: the run covers only what was read

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["out"] = str(self.out)
        return d


def convergence_time(t: np.ndarray, valid: np.ndarray, e_norm: np.ndarray, qv_norm: np.ndarray,
                     e_tol: float, qv_tol: float) -> float | None:
    """First time (s since the first frame) from which every valid frame has ‖e‖ ≤ e_tol and
    ‖q̄_v‖ ≤ qv_tol up to the end of the log; None when the run does not end converged.

    Invalid frames neither break nor make convergence: they carry no measurement.
    """
    ok = valid & (e_norm <= e_tol) & (qv_norm <= qv_tol)
    bad = valid & ~ok
    if not ok.any():
        return None
    last_bad = int(np.flatnonzero(bad)[-1]) if bad.any() else -1
    after = np.flatnonzero(ok[last_bad + 1:])
    if after.size == 0:
        return None
    k = last_bad + 1 + int(after[0])
    return float(t[k] - t[0])


@dataclass
class Trace:
    """Per-frame scalars kept for the summary (a few floats a frame: bounded enough)."""
    t: list[float] = field(default_factory=list)
    valid: list[bool] = field(default_factory=list)
    e_norm: list[float] = field(default_factory=list)
    qv_norm: list[float] = field(default_factory=list)
    status: dict[str, int] = field(default_factory=dict)
    reasons: dict[str, str] = field(default_factory=dict)   # status -> its most common reason
    gaps: int = 0
    gap_span: tuple[float, float] = (0.0, 0.0)      # the first and last of them (s from the first frame)
    backwards: int = 0             # ... of them stamped before the frame stored before them
    camera_measured: int = 0       # frames measured with the camera estimate Â
    camera_known: int = 0          # frames with a camera estimate (determined or not) in their quality
    estimator_measured: int = 0    # ... with the estimator (camera unknown, or not used)
    trivial: list[bool] = field(default_factory=list)    # the frame is the desired image itself
    outside_bounds: str = ""       # the last frame's camera_outside_bounds (Â checked against the bounds)
    outside_bounds_t: float = 0.0  # ... and that frame's time (s from the first frame)
    unused_camera: int = 0         # frames measured by the estimator since Â contradicts the bounds
    unused_span: tuple[float, float] = (0.0, 0.0)   # the first and last of them (s)
    misfit_camera: int = 0         # ... since Â's views do not fit one camera and rig (FIT_MAX_RMS_PX)
    misfit_rms_px: float = 0.0     # the last such fit's RMS
    misfit_span: tuple[float, float] = (0.0, 0.0)
    _shapes: dict[str, dict[str, list[Any]]] = field(default_factory=dict)   # status -> wording -> [n, first]

    def add(self, r: FrameResult) -> None:
        self.trivial.append(bool(r.trivial))
        t = int(r.stamp_ns) * 1e-9
        since = t - self.t[0] if self.t else 0.0
        quality = getattr(r.vision, "quality", None) or {}
        if "camera_fx" in quality:
            self.camera_known += 1
        words = quality.get("camera_outside_bounds")
        if words is not None:
            self.outside_bounds, self.outside_bounds_t = words, since
        if quality.get("camera_contradicts_bounds", 0.0) == 1.0:
            self.unused_span = _span(self.unused_span, self.unused_camera, since)
            self.unused_camera += 1
        if r.vision is not None:
            if quality.get("camera_used", 0.0) == 1.0:
                self.camera_measured += 1
            else:
                self.estimator_measured += 1
        rms = float(quality.get("camera_rms_px", 0.0))
        if quality.get("camera_undetermined", 0.0) == 1.0 and rms > FIT_MAX_RMS_PX:
            self.misfit_span = _span(self.misfit_span, self.misfit_camera, since)
            self.misfit_camera += 1
            self.misfit_rms_px = rms
        if not r.valid and r.reason:
            self._count_reason(r.status, r.reason)
        self.t.append(t)
        self.valid.append(bool(r.valid))
        self.e_norm.append(float(np.linalg.norm(r.e)) if r.valid else np.nan)
        self.qv_norm.append(float(np.linalg.norm(r.qv)) if r.valid else np.nan)
        if not r.valid:
            self.status[r.status] = self.status.get(r.status, 0) + 1
        elif r.status == "gap" and len(self.t) > 1 and t < self.t[-2]:
            self.backwards += 1
        elif r.status == "gap":
            self.gap_span = _span(self.gap_span, self.gaps, since)
            self.gaps += 1

    def _count_reason(self, status: str, reason: str) -> None:
        """The status's reason is the wording most frames gave (its numbers left out: they vary
        frame to frame), as the first such frame said it: the first frame alone may be the odd
        one out. At most MAX_SHAPES wordings a status are counted."""
        shapes = self._shapes.setdefault(status, {})
        shape = _NUMBER.sub("#", reason)
        if shape in shapes:
            shapes[shape][0] += 1
        elif len(shapes) < MAX_SHAPES:
            shapes[shape] = [1, reason]
        else:
            return
        best = max(shapes.values(), key=lambda v: v[0])   # the first of the most common on a tie
        self.reasons[status] = best[1]


def _span(span: tuple[float, float], n: int, t: float) -> tuple[float, float]:
    """The first and last time of ``n`` frames so far, with one more at ``t``."""
    return (t, t) if n == 0 else (span[0], t)


def _between(span: tuple[float, float]) -> str:
    return f"at {span[0]:.3g} s" if span[0] == span[1] else f"from {span[0]:.3g} s to {span[1]:.3g} s"


_NUMBER = re.compile(r"\d+(?:\.\d+)?(?:e[-+]?\d+)?")
MAX_SHAPES = 64


def percent(frac: float) -> str:
    """A share in per cent that never reads as 0 when it is not, nor rounds up past its value:
    "0.44 %" for 16 of 3600, "49.9 %" for 0.4999."""
    pct = 100.0 * frac
    if pct == 0.0 or pct >= 1.0:
        return f"{math.floor(pct * 10) / 10:.1f} %"
    return f"{pct:.2g} %"


def _verdict(tr: Trace, n: int, n_valid: int, frac: float, ok: bool, min_valid: float) -> str:
    if n == 0:
        return "the log has no frame on the image topic"
    if n_valid == 0:
        top = max(tr.status.items(), key=lambda kv: kv[1])[0] if tr.status else "no_target"
        why = tr.reasons.get(top, "")
        return f"no frame gave a valid measurement (mostly {top}" + (f": {why}" if why else "") + ")"
    if not ok:
        parts = ", ".join(f"{k} {v}" for k, v in sorted(tr.status.items(), key=lambda kv: -kv[1]))
        return (f"only {n_valid} of {n} frames ({percent(frac)}) were valid, fewer than "
                f"--min-valid {min_valid:g}; invalid: {parts}")
    return "ok"


def summarize(out: Path, tr: Trace, cfg: Any, seconds: float, warnings: list[str],
              min_valid: float = 0.5, strict_bounds: bool = False, input_damaged: bool = False) -> ReplaySummary:
    """The run's outcome (SPEC §6): frames, invalid frames by status (with the most common reason of
    each), convergence and the final ‖e‖, ‖q̄_v‖ over the valid frames other than the desired
    image itself (whose error is zero by construction), and the verdict: --min-valid's, then
    (``strict_bounds``) whether the camera estimate stayed inside the config's bounds. A run
    converges when its valid frames end within the tolerances and enough frames were valid."""
    t = np.asarray(tr.t, float)
    valid = np.asarray(tr.valid, bool)
    trivial = np.asarray(tr.trivial, bool) if len(tr.trivial) == t.size else np.zeros(t.size, bool)
    e_n, q_n = np.asarray(tr.e_norm, float), np.asarray(tr.qv_norm, float)
    evidence = valid & ~trivial
    conv = cfg.convergence
    ttc = convergence_time(t, evidence, e_n, q_n, conv.e, conv.qv) if t.size else None
    last = np.flatnonzero(evidence)
    desired = int(np.flatnonzero(trivial)[0]) if trivial.any() else None
    n = int(t.size)
    n_valid = int(valid.sum())
    frac = n_valid / n if n else 0.0
    ok = n_valid > 0 and frac >= min_valid
    still = int((evidence & (q_n == 0.0)).sum())
    if tr.gaps:
        warnings.append(f"{tr.gaps} frame(s) more than max_gap after the previous frame "
                        f"({_between(tr.gap_span)} after the first frame): φ̂ update skipped there")
    if tr.backwards:
        warnings.append(f"{tr.backwards} frame(s) stamped before the frame stored before them "
                        f"(out of time order; frames are replayed in the order they are stored): "
                        f"φ̂ update skipped there")
    if desired is not None:
        warnings.append(f"the desired image is frame {desired} of this log (desired_frame, counted "
                        f"from 0): that frame is at the goal trivially (e = 0, q̄_v = 0), so "
                        f"convergence and the final ‖e‖, ‖q̄_v‖ are taken over the other frames")
    notes: list[str] = []
    if still:
        # the count leaves out the desired image itself: say so, or it reads one short of `valid`
        among = (f"the {int(evidence.sum())} valid frames other than the desired image"
                 if desired is not None else f"{int(evidence.sum())} valid frames")
        notes.append(f"{still} of {among} had a rotation below the noise "
                        f"level of R̄ (q̄_v = 0 exactly): they got no rotation command (the level is that "
                        f"of each frame's own estimate, so a coarser estimator such as paper leaves more frames "
                        f"without one)")
    if ttc is not None and not ok:
        notes.append(f"the valid frames end within the convergence tolerances from {ttc:.3g} s "
                        f"on, but too few frames were valid to call the run converged")
    unsafe = [c for c in getattr(getattr(cfg, "gains", None), "conditions", ()) if not c.ok]
    if unsafe:      # run with --allow-unsafe-gains: the summary (and batch.json) keeps it, not stderr alone
        warnings.append(f"{cfg.path}: the gains violate (31) (" + "; ".join(
            f"{c.name} = {c.value:.6g} needs > {c.lower_bound:.6g}" for c in unsafe)
            + "), run with --allow-unsafe-gains: the stability guarantee does not hold for them")
    if tr.outside_bounds:
        warnings.append(f"the camera estimate leaves the config's bounds ({tr.outside_bounds}; the estimate "
                        f"at {tr.outside_bounds_t:.3g} s): the gains' guarantee "
                        f"(31) does not hold for this camera")
    if tr.unused_camera:
        warnings.append(f"{tr.unused_camera} frames ({_between(tr.unused_span)}) were measured each on "
                        f"its own, not with the camera estimate of their time, which lay outside the "
                        f"config's bounds by more than 3σ: either the bounds or what the estimate was "
                        f"fitted to (the target's sizes) is wrong")
    if tr.misfit_camera:
        warnings.append(f"{tr.misfit_camera} frames ({_between(tr.misfit_span)}) were measured each on "
                        f"its own, not with the camera estimate: its views fit one camera and one rigid target only to "
                        f"{tr.misfit_rms_px:.2f} px RMS, more than the {FIT_MAX_RMS_PX:g} px a detector or "
                        f"tracker delivers, so the target's model (its faces' or boards' sizes, or their "
                        f"being one rigid body) does not hold")
    verdict = _verdict(tr, n, n_valid, frac, ok, min_valid)
    if verdict == "ok" and strict_bounds and tr.outside_bounds:
        verdict = f"strict bounds: the camera estimate leaves the config's bounds ({tr.outside_bounds})"
    if verdict != "ok":
        warnings.append(verdict)
    return ReplaySummary(
        out=out, frames=n, valid=n_valid, invalid_by_status=dict(tr.status),
        time_to_convergence=ttc if ok else None,
        final_e_norm=float(e_n[last[-1]]) if last.size else None,
        final_qv_norm=float(q_n[last[-1]]) if last.size else None,
        seconds=seconds, fps=(t.size / seconds) if seconds > 0 else 0.0, warnings=warnings,
        valid_fraction=float(frac), min_valid=float(min_valid), min_valid_ok=bool(ok),
        verdict=verdict, converged=ttc is not None and ok, desired_frame=desired,
        reasons=dict(tr.reasons), rotation_below_noise=still, notes=notes,
        outside_bounds=tr.outside_bounds, input_damaged=bool(input_damaged))
