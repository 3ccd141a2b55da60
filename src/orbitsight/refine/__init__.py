"""Stage 3: keypoints lifted onto the depth map and 3-D min-cut refinement of masks.

    lifted = lift_keypoints(det, depth)            # LiftedKeypoints, (k, 3) left camera
    refined = refine_mask(det, depth, lifted)      # RefinedObject: mask + points
"""

from orbitsight.refine.lift import LiftConfig, keypoint_rays, lift_keypoints
from orbitsight.refine.mincut import MinCutConfig, refine_mask

__all__ = ["LiftConfig", "MinCutConfig", "keypoint_rays", "lift_keypoints", "refine_mask"]
