"""Stage 1: rectification, semi-global matching, depth and organised point clouds."""

from orbitsight.stereo.config import PRESETS, StereoConfig
from orbitsight.stereo.depth import compute_depth, depth_for_frame
from orbitsight.stereo.matcher import DisparityResult, match
from orbitsight.stereo.rectify import Rectification, rectification
from orbitsight.stereo.run import run_depth

__all__ = [
    "PRESETS",
    "DisparityResult",
    "Rectification",
    "StereoConfig",
    "compute_depth",
    "depth_for_frame",
    "match",
    "rectification",
    "run_depth",
]
