"""Keypoints lifted onto the depth map: accuracy on exact depth, missing keypoints."""

from __future__ import annotations

import numpy as np
import pytest
import scenes as S

from orbitsight.refine import LiftConfig, lift_keypoints
from orbitsight.structures import Detection


def _clean(cls: str, seed: int):
    fr, _, _ = S.scene(cls, seed)
    det = S.detection(fr, np.random.default_rng(0), kp_sigma=0.0, mask_mode="clean",
                      hidden_p=0.0)
    return fr, det, S.depth_frame(fr.depth_left)


def test_visible_keypoints_within_a_few_mm():
    errs = []
    for cls in ("oru_box", "solar_panel", "grapple_fixture", "handrail"):
        fr, det, depth = _clean(cls, 0)
        lifted = lift_keypoints(det, depth)
        vis = fr.targets[0].keypoints_visibility == 2
        assert lifted.valid[vis].all()
        errs += list(np.linalg.norm(lifted.points_cam[vis] - fr.targets[0].keypoints_cam[vis],
                                    axis=1))
    errs = np.array(errs)
    assert np.median(errs) < 0.003, np.round(errs * 1e3, 1)
    assert np.quantile(errs, 0.9) < 0.008, np.round(errs * 1e3, 1)


def test_rays_from_intrinsics_match_rays_from_cloud():
    fr, det, depth = _clean("oru_box", 1)
    a = lift_keypoints(det, depth)
    b = lift_keypoints(det, depth, K=S.RIG.K_left, dist=S.RIG.dist_left)
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_allclose(a.points_cam[a.valid], b.points_cam[b.valid], atol=1e-6)


def test_shapes_and_weights():
    fr, det, depth = _clean("fuel_tank", 0)
    lifted = lift_keypoints(det, depth)
    k = len(det.keypoints)
    assert lifted.points_cam.shape == (k, 3) and lifted.valid.shape == (k,)
    assert np.all((lifted.weight >= 0) & (lifted.weight <= 1))
    assert np.all(np.isnan(lifted.points_cam[~lifted.valid]))
    assert np.all(lifted.weight[~lifted.valid] == 0)


def test_keypoints_on_holes_empty_mask_or_outside_are_missing():
    fr, det, depth = _clean("oru_box", 0)
    kp = det.keypoints.copy()
    on = np.flatnonzero(kp[:, 2] > 0)
    hole_i, out_i, empty_i = on[0], on[1], on[2]
    z = depth.depth.copy()
    x, y = np.round(kp[hole_i, :2]).astype(int)
    z[y - 8:y + 9, x - 8:x + 9] = np.nan  # a stereo hole around one keypoint
    mask = det.mask.copy()
    x, y = np.round(kp[empty_i, :2]).astype(int)
    mask[y - 8:y + 9, x - 8:x + 9] = False  # no mask pixels near another
    kp[out_i, :2] = (-5.0, 100.0)  # outside the image
    pts = depth.points_cam.copy()
    pts[~np.isfinite(z)] = np.nan
    holed = type(depth)(depth=z, points_cam=pts)
    det2 = Detection(det.category_id, det.class_name, 1.0, mask, kp)
    lifted = lift_keypoints(det2, holed)
    for i in (hole_i, out_i, empty_i):
        assert not lifted.valid[i] and np.isnan(lifted.points_cam[i]).all()
    unpredicted = kp[:, 2] < LiftConfig().min_presence
    assert not lifted.valid[unpredicted].any()
    rest = np.setdiff1d(on, [hole_i, out_i, empty_i])
    assert lifted.valid[rest].all()


def test_nan_keypoint_and_mismatched_mask():
    fr, det, depth = _clean("handrail", 0)
    kp = det.keypoints.copy()
    kp[:, :2] = np.nan
    lifted = lift_keypoints(Detection(6, "handrail", 1.0, det.mask, kp), depth)
    assert not lifted.valid.any()
    with pytest.raises(ValueError, match="mask shape"):
        lift_keypoints(Detection(6, "handrail", 1.0, det.mask[:10], det.keypoints), depth)
