"""The /uvs/quality record of one frame (SPEC §7): diagnostic_msgs/DiagnosticStatus as a dict."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from uvs_cli.control.controller import ControlOutput
from uvs_cli.vision.estimators import estimator_used

__all__ = ["quality_status", "VALIDITY_STATUSES", "QUALITY_KEYS", "CAMERA_KEYS", "DESIRED_IMAGE_NOTE"]

# quality values written for every frame that has them, in this order (SPEC §7 /uvs/quality)
QUALITY_KEYS = (
    "n_corners", "n_tracked", "n_corners_des", "n_families", "line_rms_px", "g_rms_px",
    "refined_rms_px", "corner_sigma_px", "sigma_used_px", "line_residual_px",
    "line_residual_bound_px", "line_residual_max_z", "line_residual_z_bound",
    "corner_residual_max_px", "corner_residual_bound_px", "vp_conditioning", "vp_rms", "eigen_defect", "eigen_tolerance",
    "rbar_noise", "orientation_min_cos", "quaternion_norm_defect",
    "pinhole_iterations", "pinhole_sigma_f", "pinhole_rejected",   # pinhole only (its fit, its fallback)
    "n_faces", "n_faces_des", "rigid_transfer_px", "rigid_dropped_face", "rigid_transfer_all_px",  # faces only
)
# the camera estimate's (replay.calibration): whether Â measured the frame, why not, Â and its 1σ
# (px), and where Â (or its 3σ box) leaves the config's bounds
CAMERA_KEYS = (
    "camera_used", "camera_undetermined", "camera_no_metric_plane",
    "camera_fx", "camera_fy", "camera_skew", "camera_cx", "camera_cy",
    "camera_sigma_fx", "camera_sigma_fy", "camera_sigma_skew", "camera_sigma_cx", "camera_sigma_cy",
    "camera_rms_px", "camera_outside_bounds", "camera_contradicts_bounds",
)
VALIDITY_STATUSES = ("bad_fit", "not_a_rotation", "flipped_vanishing_point")
# ends the message of the frame that is the desired image itself; `uvs report` finds that frame by it
DESIRED_IMAGE_NOTE = " (this is the desired image itself: trivially at the goal)"
_WORDS = {"gap": "valid, but more than max_gap after the previous frame: φ̂ not updated"}


def gap_words(dt_s: float, max_gap: float) -> str:
    """Why a valid frame's update (41) was skipped: Δt from the previous frame beyond max_gap,
    or negative (the frame is stamped before the one stored before it)."""
    if dt_s < 0:
        return (f"stamped {-dt_s:.3g} s before the previous frame (out of time order; are the "
                f"stamps in nanoseconds?): φ̂ not updated")
    return f"{dt_s:.3g} s after the previous frame, more than max_gap ({max_gap:g} s): φ̂ not updated"


def _fmt(x: Any) -> str:
    if isinstance(x, (float, np.floating)):
        return f"{float(x):.6g}"
    return str(x)


def _level(out: ControlOutput, trivial: bool) -> int:
    if not out.valid:
        return 2
    return 1 if out.status == "gap" or trivial else 0


def _message(status: str, reason: str, trivial: bool) -> str:
    message = status
    if reason:
        message = f"{status}: {reason}"
    elif status in _WORDS:
        message = f"{status}: {_WORDS[status]}"
    if trivial:
        message += DESIRED_IMAGE_NOTE
    return message


def quality_status(out: ControlOutput, vr: Any, reason: str, estimator: str,
                   points: Sequence[tuple[str, str, str]] | None = None,
                   trivial: bool = False) -> dict[str, Any]:
    """diagnostic_msgs/DiagnosticStatus of one frame (SPEC §7): level 0 OK (a valid measurement),
    1 WARN (valid, but a gap skipped the update of φ̂, or the frame is the desired image itself),
    2 ERROR (no valid measurement); message = the status and its reason in words; values = the
    measurement's quality: corners found and tracked, fit residuals (px), vanishing-point
    conditioning, eigenvalue defect of R̄, which check failed, and for a points target each
    point's state."""
    status = out.status
    q = dict(getattr(vr, "quality", None) or {}) if vr is not None else {}
    values: list[tuple[str, str]] = [
        ("status", status), ("valid", "true" if out.valid else "false"),
        ("estimator", estimator_used(estimator, q) if q else estimator)]
    values.append(("failed_check", status if status in VALIDITY_STATUSES else ""))
    failed = (getattr(vr, "checks", None) or {}).get("failed", ()) if vr is not None else ()
    values.append(("failed_rules", ", ".join(failed)))
    values += [(k, _fmt(q[k])) for k in QUALITY_KEYS + CAMERA_KEYS if k in q]
    values += [(k, _fmt(q[k])) for k in sorted(q) if k.startswith("homography_rms_px_")]
    if points:
        lost = [f"{n} ({why})" for n, st, why in points if st == "lost"]
        again = [n for n, st, _ in points if st == "redetected"]
        values.append(("points_lost", ", ".join(lost)))
        values.append(("points_redetected", ", ".join(again)))
    if out.valid:
        values.append(("e_norm", _fmt(float(np.linalg.norm(out.e)))))
        values.append(("qv_norm", _fmt(float(np.linalg.norm(out.qv)))))
    return {"level": _level(out, trivial), "name": "uvs", "message": _message(status, reason, trivial),
            "hardware_id": "", "values": [{"key": k, "value": v} for k, v in values]}
