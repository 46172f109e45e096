"""Every status and mode name of uvs, spelt out once.

Each is a ``StrEnum``: a member *is* its string (``Status.OK == "ok"``, with the same hash), and
``str()``, ``format()``, json, csv and the MCAP/ROS encoders all give its plain value, so what is
written is exactly the string it always was (only ``repr`` and ``yaml.safe_dump`` see the enum:
pass them ``str(member)``). Imports nothing of uvs: it is the bottom of the layers.
"""

from __future__ import annotations

import sys
from enum import Enum

__all__ = ["StrEnum", "Status", "LostReason", "PointState", "Estimator", "TargetKindName",
           "DesiredKind", "BatchStatus", "Calibration", "CALIBRATION_MODES", "lost_status"]

if sys.version_info >= (3, 11):
    from enum import StrEnum
else:
    class StrEnum(str, Enum):
        """enum.StrEnum of Python 3.11 for 3.10: a member formats and prints as its value."""

        def __str__(self) -> str:
            return str.__str__(self)

        def __format__(self, format_spec: str) -> str:
            return str.__format__(str.__str__(self), format_spec)


class LostReason(StrEnum):
    """Why a tracked point of a ``kind: points`` target is lost (vision.points)."""

    FORWARD_BACKWARD = "forward_backward"
    OUT_OF_IMAGE = "out_of_image"
    APPEARANCE = "appearance"
    OFF_PLANE = "off_plane"
    OFF_STRUCTURE = "off_structure"
    NOT_SEEN = "not_seen"


class PointState(StrEnum):
    """A tracked point's state in one frame (vision.points)."""

    TRACKED = "tracked"          # carried from the previous frame
    REDETECTED = "redetected"    # found again this frame, where the others put it
    LOST = "lost"


class Status(StrEnum):
    """A frame's status: ``ok``, or why it gave no command (``/uvs/state`` ``status``, SPEC §8)."""

    OK = "ok"
    GAP = "gap"                                        # valid, but Δt too long for the update (41)
    BAD_IMAGE = "bad_image"                            # the image message does not decode
    SKIPPED = "skipped"                                # its chunk of the log is damaged: left out
    NO_TARGET = "no_target"
    DEGENERATE_VANISHING_POINTS = "degenerate_vanishing_points"
    BAD_FIT = "bad_fit"                                # validity rule 1 (geometry.validity)
    NOT_A_ROTATION = "not_a_rotation"                  # rules 2 and 4
    FLIPPED_VANISHING_POINT = "flipped_vanishing_point"  # rule 3
    BAD_DEPTH = "bad_depth"                            # α_i not finite and positive
    BAD_RBAR = "bad_rbar"                              # R̄ not finite
    # a coplanar point O_1..O_4 of a points target is lost: "lost_" + its LostReason
    LOST_FORWARD_BACKWARD = "lost_forward_backward"
    LOST_OUT_OF_IMAGE = "lost_out_of_image"
    LOST_APPEARANCE = "lost_appearance"
    LOST_OFF_PLANE = "lost_off_plane"
    LOST_OFF_STRUCTURE = "lost_off_structure"
    LOST_NOT_SEEN = "lost_not_seen"
    # a coplanar dot of a dots target is lost: "lost_" + its reason (vision.dots REASONS)
    LOST_NO_CONTRAST = "lost_no_contrast"
    LOST_POLARITY = "lost_polarity"
    LOST_BORDER = "lost_border"
    LOST_SIZE = "lost_size"
    LOST_SHAPE = "lost_shape"
    # the calibrated baselines of `uvs compare`
    PNP_FAILED = "pnp_failed"
    NO_HOMOGRAPHY = "no_homography"
    NEGATIVE_DEPTH = "negative_depth"
    POINTS_LOST = "points_lost"


def lost_status(reason: LostReason | str) -> Status:
    """The status of a frame whose coplanar point is lost for ``reason``."""
    return Status("lost_" + reason)


class Estimator(StrEnum):
    """The R̄ estimators (``estimator:`` in the config, ``--estimator``)."""

    BEST = "best"
    PAPER = "paper"
    NAIVE = "naive"
    HOMOGRAPHY = "homography"
    COMBINED = "combined"
    REFINED = "refined"
    RIGID = "rigid"
    PINHOLE = "pinhole"
    RIGID_FILTERED = "rigid_filtered"
    REFINED_FILTERED = "refined_filtered"
    PAPER_FILTERED = "paper_filtered"
    PLANE_PARALLAX = "plane_parallax"      # points targets only


class TargetKindName(StrEnum):
    """``kind:`` of a target file."""

    CHARUCO = "charuco"
    POINTS = "points"
    FACES = "faces"
    DOTS = "dots"


class Calibration(StrEnum):
    """Where the camera matrix Â that measures R̄ comes from (``calibration:``, --calibration)."""

    CAUSAL = "causal"          # learned from the desired image and the frames so far
    WHOLE_LOG = "whole-log"    # one Â over the whole log
    PER_FRAME = "per-frame"    # none: each frame measured on its own


CALIBRATION_MODES = tuple(Calibration)


class DesiredKind(StrEnum):
    """How the config's ``desired:`` picks the desired image."""

    FIRST = "first"
    LAST = "last"
    TIME = "time"
    IMAGE = "image"
    TOPIC = "topic"


class BatchStatus(StrEnum):
    """One log's outcome in ``uvs batch``."""

    OK = "ok"
    BELOW_MIN_VALID = "below_min_valid"
    DIFFERS = "differs"
    NO_GOLDEN = "no_golden"
    DAMAGED_INPUT = "damaged_input"     # every check passed, on what damage left of the log
    FAILED = "failed"
