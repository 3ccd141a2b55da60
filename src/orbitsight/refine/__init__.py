"""Stage 3: keypoints lifted onto the depth map and 3-D min-cut refinement of masks.

    lifted = lift_keypoints(det, depth)            # LiftedKeypoints, (k, 3) left camera
    refined = refine_mask(det, depth, lifted)      # RefinedObject: mask + points

After stage 4, ``refine.silhouette.restore_in_model`` gives back the detector's pixels
that the cut dropped inside the fitted model's silhouette (the final mask).
"""

from orbitsight.refine.lift import LiftConfig, keypoint_rays, lift_keypoints
from orbitsight.refine.mincut import MinCutConfig, refine_mask

__all__ = ["LiftConfig", "MinCutConfig", "keypoint_rays", "lift_keypoints", "refine_mask"]
