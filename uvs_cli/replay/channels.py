"""A frame's result as the derived channels of SPEC §7: /uvs/cmd, /uvs/state, /uvs/quality and
/uvs/annotations, all stamped like the image (its header) and logged at the image's log time."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from uvs_cli.logs.image_annotations import image_annotations
from uvs_cli.logs.messages import ServoState
from uvs_cli.replay.step import FrameResult

__all__ = ["servo_state", "frame_annotations", "write_frame", "ChannelWriter"]


class ChannelWriter(Protocol):
    """What the channels are written through (logs.OutputWriter, or the replay's writer thread)."""

    def write_cmd(self, stamp_ns: int, log_time_ns: int, frame_id: str, v: Any, w: Any) -> None: ...

    def write_state(self, stamp_ns: int, log_time_ns: int, frame_id: str, state: ServoState,
                    metadata: dict[str, Any]) -> None: ...

    def write_quality(self, log_time_ns: int, status: dict[str, Any]) -> None: ...

    def write_annotations(self, stamp_ns: int, log_time_ns: int, ann: dict[str, Any]) -> None: ...

    def write_camera_info(self, stamp_ns: int, log_time_ns: int, frame_id: str, K: Any,
                          size: tuple[int, int] | None) -> None: ...


def servo_state(r: FrameResult) -> ServoState:
    """SPEC §7 ServoState of one frame; invalid frames keep zeros but φ̂ (unchanged) and,
    when vision got that far, the vanishing points (they say why R̄ failed)."""
    st = ServoState(stamp_ns=r.stamp_ns, frame_id=r.frame_id, valid=r.valid, status=r.status,
                    vanishing_points=r.vanishing_points, phi1=r.phi1, phi2=r.phi2, phi3=r.phi3)
    if r.valid:
        st.e = r.e
        st.q0 = r.q0
        st.qv = r.qv
        st.rbar = np.asarray(r.rbar, float).reshape(9)
        st.alpha = r.alpha
        st.points = np.asarray(r.points, float).reshape(8)
    return st


def frame_annotations(r: FrameResult) -> dict[str, Any]:
    """foxglove.ImageAnnotations of one frame (logs.image_annotations): the corners vision used,
    O_1..O_4 and their desired positions, the fitted lines, a points target's points, the status."""
    vr = r.vision
    return image_annotations(
        r.stamp_ns, points=getattr(vr, "points", None), points_des=getattr(vr, "points_des", None),
        lines=(getattr(vr, "lines", None) or []) if vr is not None else [],
        size=r.size if vr is not None else None, status=r.status, e_norm=r.e_norm,
        corners=r.corners, point_marks=r.point_marks)


def write_frame(w: ChannelWriter, r: FrameResult, log_time_ns: int, metadata: dict[str, Any]) -> None:
    """The derived messages of one frame, in this order: cmd, state, quality, annotations, and
    /uvs/camera_info when the camera estimate changed at this frame."""
    w.write_cmd(r.stamp_ns, log_time_ns, r.frame_id, r.v_c, r.omega_c)
    w.write_state(r.stamp_ns, log_time_ns, r.frame_id, servo_state(r), metadata)
    w.write_quality(log_time_ns, r.quality)
    w.write_annotations(r.stamp_ns, log_time_ns, frame_annotations(r))
    if r.camera is not None:
        w.write_camera_info(r.stamp_ns, log_time_ns, r.frame_id, r.camera.A, r.size)
