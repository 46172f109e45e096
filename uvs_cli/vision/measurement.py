"""What a measurement of one frame is: the result record and the invariants every estimator
shares. It sits below both estimator modules (vision.estimators for ChArUco targets,
vision.vanishing for points targets), so data flows one way: measurement <- vanishing <-
estimators.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dataclasses import replace

import numpy as np

from uvs_cli.geometry.validity import RESIDUAL_FLOOR_PX, SIGMA_FLOOR_PX, check_rbar
# one definition of the defect, with its gradient, for the fits and the quality record
from uvs_cli.vision.mlfit import similarity_defect

__all__ = ["validated", "ALL_ESTIMATORS", "ESTIMATORS", "FILTERED", "VP_CONDITIONING_MIN", "VisionResult",
           "rbar_conditioned", "similarity_defect"]

ESTIMATORS = ("best", "paper", "naive", "homography", "combined", "refined", "rigid", "pinhole")
# the causally filtered names and the per-frame estimator each filters (see estimators.RbarFilter)
FILTERED = {"rigid_filtered": "rigid", "refined_filtered": "refined", "paper_filtered": "paper"}
ALL_ESTIMATORS = ESTIMATORS + tuple(FILTERED)

# Smallest |det| of three conditioned unit vanishing points (not all of one board) accepted;
# the reference rig at the benchmark's poses gives 0.1–0.4, a grid axis along the crease < 1e-3.
VP_CONDITIONING_MIN = 0.02


@dataclass(frozen=True)
class VisionResult:
    status: str                           # "ok" | "no_target" | "degenerate_vanishing_points" | …
    rbar: np.ndarray | None               # (3,3)
    alpha: np.ndarray | None              # (4,)
    points: np.ndarray | None             # (4,2) O_1..O_4 current
    points_des: np.ndarray | None         # (4,2)
    vanishing_points: np.ndarray | None   # (n_families,3) unit homogeneous, target order
    lines: list[np.ndarray]               # fitted lines (homogeneous 3-vectors) for annotations
    quality: dict[str, float]             # n_corners, fit residuals, vp conditioning
    estimator: str = "best"
    G: np.ndarray | None = None           # pixel homography p_cur ~ G p_des of the coplanar board
    tracked_points: np.ndarray | None = None  # (k,2) every tracked point (points targets only)
    reason: str = ""                      # why the frame is not ok, in words ("" when ok)
    # what the validity rules (SPEC §2) read: oriented vanishing points of both images (k,3)
    # and, per family, the pixel points of each of its lines in the current image
    checks: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def rbar_conditioned(rbar: np.ndarray, T: np.ndarray) -> np.ndarray:
    return T @ rbar @ np.linalg.inv(T)


def validated(res: VisionResult) -> VisionResult:
    """The SPEC §2 validity rules (geometry.validity) applied to a result that its estimator
    called ``ok``: every estimator of every target kind passes through here once, on the way out
    of ``estimators.measure``. A refused frame keeps its R̄ (it says what went wrong) but gets
    no α, the failing rule's status and the reason in words; the rules' numbers join
    ``quality``."""
    ch = res.checks
    if res.status != "ok" or res.rbar is None or not ch or len(ch.get("vp_c", ())) == 0:
        return res
    v = check_rbar(res.rbar, ch["vp_c"], ch["vp_d"], ch["lines_c"], ch["lines_d"], ch["T_c"],
                   ch["T_d"], ch.get("corner_residuals", np.zeros(0)), ch.get("sigma_dof", 0),
                   ch.get("names"), ch.get("sigma_floor", SIGMA_FLOOR_PX),
                   ch.get("residual_floor", RESIDUAL_FLOOR_PX))
    quality = dict(res.quality)
    quality.update(v.values)
    checks = dict(ch, failed=v.failed)
    if v.ok:
        return replace(res, quality=quality, checks=checks)
    return replace(res, status=v.status, alpha=None, quality=quality, reason=v.reason,
                   checks=checks)
