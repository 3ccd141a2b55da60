"""Keypoints lifted onto the depth map: accuracy on exact depth, missing keypoints."""

from __future__ import annotations

import numpy as np
import pytest
import scenes as S

from orbitsight.refine import LiftConfig, lift_keypoints
from orbitsight.structures import DepthFrame, Detection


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
    with pytest.raises(ValueError, match="surface must be"):
        lift_keypoints(det, depth, LiftConfig(surface="median"))


def _plane_scene(z_of_uv, mask_of_uv, size=(120, 160)):
    """A DepthFrame of z = z_of_uv(u, v) through a pinhole (f = 140 px) and a
    detection whose mask is mask_of_uv(u, v); (depth, K)."""
    h, w = size
    K = np.array([[140.0, 0.0, (w - 1) / 2], [0.0, 140.0, (h - 1) / 2], [0.0, 0.0, 1.0]])
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = z_of_uv(u, v)
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=2)
    depth = DepthFrame(depth=z.astype(np.float32), points_cam=pts.astype(np.float32),
                       source="sensor")
    return depth, K, mask_of_uv(u, v)


def test_a_corner_of_a_steeply_receding_face_gets_the_face_depth():
    # a face receding 3 cm per pixel (seen at a grazing angle), its keypoint at
    # u = 80 where the mask, eroded as a network's might be, stops 2 px short
    depth, K, mask = _plane_scene(lambda u, v: 1.0 + 0.03 * (u - 40.0),
                                  lambda u, v: (u >= 40) & (u <= 78) & (np.abs(v - 60) <= 20))
    kp = np.zeros((6, 3))
    kp[0] = (80.0, 60.0, 1.0)  # f00, a corner of the cell face
    det = Detection(2, "solar_panel", 1.0, mask, kp)
    z_true = 1.0 + 0.03 * 40.0
    plane = lift_keypoints(det, depth, K=K, dist=np.zeros(5))
    assert plane.valid[0] and abs(plane.points_cam[0, 2] - z_true) < 0.002
    assert not plane.valid[1:].any()
    # the median of the nearest front pixels stops where the front band ends
    nearest = lift_keypoints(det, depth, LiftConfig(surface="nearest"), K=K, dist=np.zeros(5))
    assert nearest.points_cam[0, 2] < z_true - 0.05
    # with stereo depth (smeared on such a face) the plane is not used
    stereo = DepthFrame(depth.depth, depth.points_cam, source="stereo")
    np.testing.assert_array_equal(lift_keypoints(det, stereo, K=K, dist=np.zeros(5)).points_cam,
                                  nearest.points_cam)
    # nor for a keypoint that is not a corner of flat faces (the hinge)
    hinge = Detection(2, "solar_panel", 1.0, mask, np.roll(kp, 4, axis=0))
    np.testing.assert_array_equal(lift_keypoints(hinge, depth, K=K, dist=np.zeros(5)).points_cam[4],
                                  nearest.points_cam[0])


def test_a_step_between_two_surfaces_is_not_taken_for_a_plane():
    # a face at 1.0 m and, left of u = 76, a second surface 4 cm behind it (a
    # connector against a box): no plane through both, so the nearest front pixels
    depth, K, mask = _plane_scene(lambda u, v: np.where(u < 76, 1.04, 1.0),
                                  lambda u, v: (u >= 60) & (u <= 90) & (np.abs(v - 60) <= 20))
    kp = np.zeros((11, 3))
    kp[0] = (76.0, 60.0, 1.0)  # c000, a corner
    det = Detection(1, "oru_box", 1.0, mask, kp)
    a = lift_keypoints(det, depth, K=K, dist=np.zeros(5))
    b = lift_keypoints(det, depth, LiftConfig(surface="nearest"), K=K, dist=np.zeros(5))
    np.testing.assert_array_equal(a.points_cam, b.points_cam)
