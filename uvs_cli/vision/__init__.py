"""Vision: target model, ChArUco corner detection and tracking, R̄ / α / O_1..O_4 estimators."""

from uvs_cli.vision.detect import BoardCorners, FrameCorners, detect_corners
from uvs_cli.vision.estimators import ESTIMATORS, VisionResult, measure
from uvs_cli.vision.rbar_filter import RbarFilter, filter_for
from uvs_cli.vision.target import BoardSpec, Family, Target, load_target
from uvs_cli.vision.track import Tracker

__all__ = ["BoardCorners", "BoardSpec", "ESTIMATORS", "Family", "FrameCorners", "RbarFilter",
           "Target", "Tracker", "VisionResult", "detect_corners", "filter_for", "load_target",
           "measure"]
