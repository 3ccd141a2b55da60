"""Stage 4: pose from keypoints, size from face lengths, joint refinement.

    est = fit_object(det, lifted, refined, T_world_cam, index=i)
    if isinstance(est, Skip):
        print(est.reason)
"""

from orbitsight.fit.joint import JointConfig, JointResult, refine_joint
from orbitsight.fit.object import FitConfig, Skip, fit_object
from orbitsight.fit.pose import PoseConfig, PoseHypothesis, align_axis, kabsch, ransac_pose
from orbitsight.fit.size import SizeConfig, pair_table, size_from_cloud, size_from_keypoints

__all__ = [
    "FitConfig", "Skip", "fit_object",
    "SizeConfig", "pair_table", "size_from_keypoints", "size_from_cloud",
    "PoseConfig", "PoseHypothesis", "ransac_pose", "align_axis", "kabsch",
    "JointConfig", "JointResult", "refine_joint",
]
