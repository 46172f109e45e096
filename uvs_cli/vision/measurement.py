"""What a measurement of one frame is: the result record and the invariants every estimator
shares. It sits below both estimator modules (vision.estimators for ChArUco targets,
vision.vanishing for points targets), so data flows one way: measurement <- vanishing <-
estimators.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dataclasses import replace

import numpy as np

from uvs_cli.geometry.validity import RESIDUAL_FLOOR_PX, SIGMA_FLOOR_PX
from uvs_cli.geometry.validity_rules import check_rbar_many
from uvs_cli.status import Estimator, Status
# one definition of the defect, with its gradient, for the fits and the quality record
from uvs_cli.vision.mlfit import similarity_defect

__all__ = ["validated", "ALL_ESTIMATORS", "ESTIMATORS", "FILTERED", "VP_CONDITIONING_MIN", "VisionResult",
           "rbar_conditioned", "similarity_defect"]

ESTIMATORS = (Estimator.BEST, Estimator.PAPER, Estimator.NAIVE, Estimator.HOMOGRAPHY, Estimator.COMBINED,
              Estimator.REFINED, Estimator.RIGID, Estimator.PINHOLE)
# the causally filtered names and the per-frame estimator each filters (see estimators.RbarFilter)
FILTERED: dict[str, Estimator] = {Estimator.RIGID_FILTERED: Estimator.RIGID,
                                  Estimator.REFINED_FILTERED: Estimator.REFINED,
                                  Estimator.PAPER_FILTERED: Estimator.PAPER}
ALL_ESTIMATORS = ESTIMATORS + tuple(FILTERED)

# Smallest |det| of three conditioned unit vanishing points (not all of one board) accepted;
# the reference rig at the benchmark's poses gives 0.1–0.4, a grid axis along the crease < 1e-3.
VP_CONDITIONING_MIN = 0.02


@dataclass(frozen=True)
class VisionResult:
    status: Status                        # OK, NO_TARGET, DEGENERATE_VANISHING_POINTS, …
    rbar: np.ndarray | None               # (3,3)
    alpha: np.ndarray | None              # (4,)
    points: np.ndarray | None             # (4,2) O_1..O_4 current
    points_des: np.ndarray | None         # (4,2)
    vanishing_points: np.ndarray | None   # (n_families,3) unit homogeneous, target order
    lines: list[np.ndarray]               # fitted lines (homogeneous 3-vectors) for annotations
    quality: dict[str, float]             # n_corners, fit residuals, vp conditioning
    estimator: str = Estimator.BEST
    G: np.ndarray | None = None           # pixel homography p_cur ~ G p_des of the coplanar board
    tracked_points: np.ndarray | None = None  # (k,2) every tracked point (points targets only)
    reason: str = ""                      # why the frame is not ok, in words ("" when ok)
    # what the validity rules (SPEC §2) read: oriented vanishing points of both images (k,3)
    # and, per family, the pixel points of each of its lines in the current image; once they
    # have been applied, only {"failed": the rules that failed}
    checks: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def ok(self) -> bool:
        return self.status == Status.OK


def rbar_conditioned(rbar: np.ndarray, T: np.ndarray) -> np.ndarray:
    return T @ rbar @ np.linalg.inv(T)


def validated(res: VisionResult) -> VisionResult:
    """The SPEC §2 validity rules (geometry.validity) applied to a result that its estimator
    called ``ok``: every estimator of every target kind passes through here once, on the way out
    of ``estimators.measure``. A refused frame keeps its R̄ (it says what went wrong) but gets
    no α, the failing rule's status and the reason in words; the rules' numbers join
    ``quality``."""
    return validated_many([res])[0]


def _checked(res: VisionResult) -> bool:
    ch = res.checks
    return res.status == Status.OK and res.rbar is not None and bool(ch) and len(ch.get("vp_c", ())) > 0


def validated_many(results: list[VisionResult]) -> list[VisionResult]:
    """validated of each result, the rules of all of them checked together
    (geometry.validity_rules.check_rbar_many: each verdict is the frame's own)."""
    todo = [i for i, r in enumerate(results) if _checked(r)]
    verdicts = check_rbar_many([_rule_args(results[i]) for i in todo])
    out = list(results)
    for i, v in zip(todo, verdicts):
        out[i] = _with_verdict(results[i], v)
    return out


def _rule_args(res: VisionResult) -> dict:
    ch = res.checks
    return dict(rbar=res.rbar, vp_c=ch["vp_c"], vp_d=ch["vp_d"], lines_c=ch["lines_c"],
                lines_d=ch["lines_d"], T_c=ch["T_c"], T_d=ch["T_d"],
                corner_residuals=ch.get("corner_residuals", np.zeros(0)), sigma_dof=ch.get("sigma_dof", 0),
                names=ch.get("names"), sigma_floor=ch.get("sigma_floor", SIGMA_FLOOR_PX),
                residual_floor=ch.get("residual_floor", RESIDUAL_FLOOR_PX))


def _with_verdict(res: VisionResult, v) -> VisionResult:
    quality = dict(res.quality)
    quality.update(v.values)
    # the evidence has served: only the verdict goes on (a frame's lines and residuals would
    # otherwise cross from the worker to the main process with every result, 6 kB a frame)
    checks = {"failed": v.failed}
    if v.ok:
        return replace(res, quality=quality, checks=checks)
    return replace(res, status=v.status, alpha=None, quality=quality, reason=v.reason,
                   checks=checks)
