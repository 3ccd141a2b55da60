"""Every degenerate input gives a Skip with a stated reason; ObjectEstimate plumbing."""

from __future__ import annotations

import numpy as np
import scenes as S

from orbitsight.fit import FitConfig, Skip, fit_object
from orbitsight.refine import lift_keypoints, refine_mask
from orbitsight.structures import DepthFrame, Detection, LiftedKeypoints, RefinedObject

EYE = np.eye(4)
OLD = FitConfig(cloud_only=False)  # the keypoint-only skips (cloud-only fits: test_fit_cloud)


def _inputs(cls="oru_box", seed=0):
    fr, _, _ = S.scene(cls, seed)
    det = S.detection(fr, np.random.default_rng(seed), mask_mode="dilate")
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth)
    return fr, det, depth, lifted, refine_mask(det, depth, lifted)


def _with(det, **kw):
    f = {k: getattr(det, k) for k in ("category_id", "class_name", "score", "mask", "keypoints")}
    f.update(kw)
    return Detection(**f)


def test_good_input_fits_and_fills_the_estimate():
    fr, det, _, lifted, refined = _inputs()
    T_world_cam = np.eye(4)
    T_world_cam[:3, 3] = (1.0, 2.0, 3.0)
    est = fit_object(det, lifted, refined, T_world_cam, index=3)
    assert not isinstance(est, Skip)
    assert est.detection == 3 and est.class_name == "oru_box" and est.category_id == 1
    np.testing.assert_allclose(est.T_world_obj, T_world_cam @ est.T_cam_obj)
    assert np.isfinite(est.residual_m) and est.residual_m < 0.01


def test_empty_mask():
    _, det, _, lifted, refined = _inputs()
    out = fit_object(_with(det, mask=np.zeros_like(det.mask)), lifted, refined, EYE, index=4)
    assert out == Skip("empty mask", 4)


def test_no_valid_depth_in_mask():
    _, det, depth, _, _ = _inputs()
    nan = np.full(depth.depth.shape, np.nan, np.float32)
    blind = DepthFrame(depth=nan, points_cam=np.full((*nan.shape, 3), np.nan, np.float32))
    lifted = lift_keypoints(det, blind)
    assert not lifted.valid.any()
    out = fit_object(det, lifted, refine_mask(det, blind, lifted), EYE)
    assert isinstance(out, Skip) and out.reason == "no valid depth in mask"


def test_nan_depth_under_the_keypoints():
    _, det, depth, _, refined = _inputs()
    z = depth.depth.copy()
    for x, y, p in det.keypoints:
        if p > 0:
            xi, yi = int(round(x)), int(round(y))
            z[max(yi - 8, 0):yi + 9, max(xi - 8, 0):xi + 9] = np.nan
    pts = depth.points_cam.copy()
    pts[~np.isfinite(z)] = np.nan
    lifted = lift_keypoints(det, DepthFrame(depth=z, points_cam=pts))
    out = fit_object(det, lifted, refined, EYE, OLD)
    assert isinstance(out, Skip) and out.reason == "too few keypoints with depth (0 < 3)"


def test_keypoints_outside_the_image():
    _, det, depth, _, refined = _inputs()
    kp = det.keypoints.copy()
    kp[:, :2] = (-50.0, 900.0)
    lifted = lift_keypoints(_with(det, keypoints=kp), depth)
    out = fit_object(det, lifted, refined, EYE, OLD)
    assert isinstance(out, Skip) and out.reason == "too few keypoints with depth (0 < 3)"


def test_two_keypoints_are_too_few():
    _, det, depth, lifted, refined = _inputs()
    keep = np.flatnonzero(lifted.valid)[:2]
    valid = np.zeros_like(lifted.valid)
    valid[keep] = True
    two = LiftedKeypoints(np.where(valid[:, None], lifted.points_cam, np.nan), valid,
                          np.where(valid, lifted.weight, 0.0))
    out = fit_object(det, two, refined, EYE, OLD)
    assert isinstance(out, Skip) and out.reason == "too few keypoints with depth (2 < 3)"


def test_collinear_keypoints():
    _, det, _, lifted, refined = _inputs()
    # c000, c100, c010 of a box lifted onto one line: the template triangle is not
    pts = np.full((11, 3), np.nan)
    a, b = np.array([0.0, 0.0, 1.8]), np.array([0.4, 0.0, 1.8])
    pts[0], pts[1], pts[2] = a, b, 0.5 * (a + b)
    valid = np.isfinite(pts).all(axis=1)
    lk = LiftedKeypoints(pts, valid, valid * 0.9)
    out = fit_object(det, lk, refined, EYE)
    assert isinstance(out, Skip) and out.reason == "keypoints collinear"


def test_fit_that_does_not_converge():
    _, det, _, lifted, refined = _inputs()
    rng = np.random.default_rng(0)
    junk = RefinedObject(refined.mask, rng.normal(size=(500, 3)) * 0.5 + (0.0, 0.0, 1.8))
    out = fit_object(det, lifted, junk, EYE)
    assert isinstance(out, Skip) and out.reason.startswith("fit did not converge (median |sdf| ")


def test_too_few_points_and_unknown_class():
    _, det, _, lifted, refined = _inputs()
    few = RefinedObject(refined.mask, refined.points_cam[:5])
    out = fit_object(det, lifted, few, EYE, FitConfig(min_points=20))
    assert isinstance(out, Skip) and out.reason == "too few points with depth (5 < 20)"
    out = fit_object(_with(det, class_name="toaster"), lifted, refined, EYE, index=1)
    assert out == Skip("unknown class 'toaster'", 1)


def test_wrong_keypoint_count():
    _, det, _, lifted, refined = _inputs()
    short = LiftedKeypoints(lifted.points_cam[:4], lifted.valid[:4], lifted.weight[:4])
    out = fit_object(det, short, refined, EYE)
    assert isinstance(out, Skip) and out.reason == "11 keypoints expected for oru_box, got 4"
