"""Keypoints seen in 2-D without depth: their rays in ``refine.lift`` and as
constraints across the ray in ``fit.joint`` and ``fit.object``; and what
``FitConfig.for_depth`` changes per depth source."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scenes as S

from orbitsight.catalog import get_template
from orbitsight.fit import FitConfig, Skip, fit_object
from orbitsight.fit.joint import refine_joint
from orbitsight.refine import lift_keypoints, refine_mask
from orbitsight.refine.lift import keypoint_rays
from orbitsight.structures import LiftedKeypoints, RefinedObject

EYE = np.eye(4)
CLOUD = FitConfig(cloud_only=True, cloud_min_seen=0)  # the cloud alone may place it


def _inputs(cls: str, seed: int):
    fr, params, T = S.scene(cls, seed)
    det = S.detection(fr, np.random.default_rng(seed), kp_sigma=0.0, mask_mode="clean",
                      hidden_p=0.0)
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth, K=S.RIG.K_left, dist=S.RIG.dist_left)
    return det, depth, lifted, refine_mask(det, depth, lifted), params, T


def _keep(lifted: LiftedKeypoints, n: int, rays: bool) -> LiftedKeypoints:
    """The first n valid keypoints (confident ones first) keep their depth; the other
    predicted ones keep only their rays when ``rays``."""
    idx = np.flatnonzero(lifted.valid)
    idx = idx[np.argsort(-lifted.weight[idx], kind="stable")][:n]
    valid = np.zeros_like(lifted.valid)
    valid[idx] = True
    return LiftedKeypoints(np.where(valid[:, None], lifted.points_cam, np.nan), valid,
                           np.where(valid, lifted.weight, 0.0),
                           rays=lifted.rays if rays else None,
                           presence=lifted.presence if rays else None)


def test_lift_keeps_the_ray_of_a_keypoint_without_depth():
    det, depth, _, _, _, _ = _inputs("oru_box", 0)
    i = int(np.flatnonzero(det.keypoints[:, 2] > 0.5)[0])
    x, y = det.keypoints[i, :2]
    z = depth.depth.copy()
    z[int(y) - 8: int(y) + 9, int(x) - 8: int(x) + 9] = np.nan  # a hole under keypoint i
    holed = replace(depth, depth=z)
    lifted = lift_keypoints(det, holed, K=S.RIG.K_left, dist=S.RIG.dist_left)
    assert not lifted.valid[i] and np.isnan(lifted.points_cam[i]).all()
    expect = keypoint_rays(det.keypoints[:, :2], S.RIG.K_left, S.RIG.dist_left)
    seen = det.keypoints[:, 2] >= 0.2
    np.testing.assert_allclose(lifted.rays[seen], expect[seen])
    assert np.isnan(lifted.rays[~seen]).all()
    np.testing.assert_allclose(lifted.presence[seen], det.keypoints[seen, 2])
    # the rays of the keypoints with depth go through their lifted points
    v = lifted.valid
    np.testing.assert_allclose(lifted.points_cam[v] / lifted.points_cam[v, 2:3],
                               lifted.rays[v], atol=1e-12)


def test_a_keypoint_outside_the_image_has_no_ray():
    det, depth, _, _, _, _ = _inputs("oru_box", 0)
    kp = det.keypoints.copy()
    kp[0, :2] = (-5.0, 10.0)
    out = replace(det, keypoints=kp)
    lifted = lift_keypoints(out, depth, K=S.RIG.K_left, dist=S.RIG.dist_left)
    assert np.isnan(lifted.rays[0]).all() and lifted.presence[0] == 0.0


def test_a_ray_only_keypoint_counts_across_its_ray_and_not_along_it():
    det, _, lifted, refined, params, T = _inputs("grapple_fixture", 0)
    R0, t0 = T[:3, :3], T[:3, 3] + (0.01, -0.01, 0.0)
    kv = lifted.valid.copy()
    obs = np.where(kv[:, None], lifted.points_cam, 0.0)
    w = np.where(kv, 1.0, 0.0)
    only = np.zeros(len(kv), bool)
    j = int(np.flatnonzero(kv)[0])
    only[j] = True
    fits = []
    for depth_scale in (1.0, 0.6, 1.7):  # the same ray, other points on it
        o = obs.copy()
        o[j] *= depth_scale
        fits.append(refine_joint("grapple_fixture", R0, t0, params, refined.points_cam, o, kv, w,
                                 kp_ray_only=only))
    np.testing.assert_allclose(fits[1].T_cam_obj, fits[0].T_cam_obj, atol=1e-9)
    np.testing.assert_allclose(fits[2].T_cam_obj, fits[0].T_cam_obj, atol=1e-9)
    # moved across its ray, the keypoint pulls the fit: it is used
    o = obs.copy()
    o[j] += np.cross(o[j], (0.0, 1.0, 0.0)) / np.linalg.norm(o[j]) * 0.05
    moved = refine_joint("grapple_fixture", R0, t0, params, refined.points_cam, o, kv, w,
                         kp_ray_only=only)
    assert np.abs(moved.T_cam_obj - fits[0].T_cam_obj).max() > 1e-4


# (class, seed, keypoints with depth, the error without the rays is over 45 degrees):
# the cloud-only fit without the rays turned all of these by 90-180 degrees (the cloud
# alone has several fitting orientations); the keypoints seen in 2-D pick the right
# one.  Since the starts are scored on 1000 points (``cloud_score_points``), two of
# them land within 10 degrees even without the rays.
FLIPS = [("grapple_fixture", 0, 0, True), ("grapple_fixture", 1, 0, False),
         ("oru_box", 2, 0, True), ("oru_box", 2, 1, False), ("oru_box", 3, 0, True)]


@pytest.mark.parametrize(("cls", "seed", "n", "flips"), FLIPS)
def test_rays_of_keypoints_without_depth_fix_the_cloud_only_fit(cls, seed, n, flips):
    det, _, lifted, refined, _, T = _inputs(cls, seed)
    errs = []
    for rays in (False, True):
        est = fit_object(det, _keep(lifted, n, rays), refined, EYE, CLOUD)
        assert not isinstance(est, Skip), est
        errs.append(S.rotation_error_deg(cls, est.T_cam_obj[:3, :3], T[:3, :3]))
        trans = float(np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3]))
    assert (errs[0] > 45.0) if flips else (errs[0] < 10.0), errs
    assert errs[1] < 1.0 and trans < 0.005, (errs, trans)
    assert est.extra["rays_used"] == int(lifted.valid.sum()) - n


def test_rays_are_off_when_asked():
    det, _, lifted, refined, _, _ = _inputs("oru_box", 2)
    est = fit_object(det, _keep(lifted, 0, True), refined, EYE,
                     FitConfig(cloud_only=True, rays=False))
    assert isinstance(est, Skip) or est.extra["rays_used"] == 0


def test_default_cloud_only_classes():
    det, _, lifted, refined, _, _ = _inputs("solar_panel", 0)
    for depth in ("stereo", "sensor"):
        out = fit_object(det, _keep(lifted, 1, True), refined, EYE, FitConfig().for_depth(depth))
        assert out == Skip("too few keypoints with depth (1 < 3)", 0)
    det, _, lifted, refined, _, _ = _inputs("oru_box", 2)
    est = fit_object(det, _keep(lifted, 1, True), refined, EYE)
    assert not isinstance(est, Skip) and est.extra["cloud_only"]


def test_a_cloud_only_fit_needs_two_keypoints_seen():
    det, _, lifted, refined, _, _ = _inputs("oru_box", 2)
    alone = _keep(lifted, 1, False)  # one keypoint with depth, no rays
    out = fit_object(det, alone, refined, EYE, FitConfig(cloud_only=True), index=3)
    assert out == Skip("too few keypoints with depth (1 < 3), 1 seen in all (the cloud-only "
                       "fit needs 2)", 3)
    est = fit_object(det, _keep(lifted, 1, True), refined, EYE, FitConfig(cloud_only=True))
    assert not isinstance(est, Skip)


@pytest.mark.parametrize("depth", ["stereo", "sensor"])
def test_the_antenna_dish_needs_one_keypoint_seen_and_its_face_in_the_cloud(depth):
    det, _, lifted, refined, _, T = _inputs("antenna_dish", 1)
    one = _keep(lifted, 1, False)
    cfg = FitConfig().for_depth(depth)
    off = FitConfig(cloud_only=False, cloud_only_sensor=False).for_depth(depth)
    assert fit_object(det, one, refined, EYE, off) == Skip("too few keypoints with depth "
                                                           "(1 < 3)", 0)
    est = fit_object(det, one, refined, EYE, cfg)
    assert not isinstance(est, Skip), est
    rot = S.rotation_error_deg("antenna_dish", est.T_cam_obj[:3, :3], T[:3, :3])
    assert rot < 3.0 and np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3]) < 0.01
    none = _keep(lifted, 0, False)
    assert fit_object(det, none, refined, EYE, cfg) == Skip(
        "too few keypoints with depth (0 < 3), 0 seen in all (the cloud-only fit needs 1)", 0)
    # the same mask with depth on 40 % of its pixels: too little of the face to decide
    share = len(refined.points_cam) / refined.mask.sum()
    assert share > 0.9
    rng = np.random.default_rng(0)
    keep = rng.random(len(refined.points_cam)) < 0.4 / share
    sparse = RefinedObject(refined.mask, refined.points_cam[keep])
    got = 100 * keep.sum() / refined.mask.sum()
    assert fit_object(det, one, sparse, EYE, cfg) == Skip(
        f"too few keypoints with depth (1 < 3), and depth on {got:.0f} % of the mask (the "
        "cloud-only fit of antenna_dish needs 50 %)", 0)


@pytest.mark.parametrize("n", [0, 1])
@pytest.mark.parametrize("depth", ["stereo", "sensor"])
def test_a_fuel_tank_seen_with_two_keypoints_is_placed_with_either_depth(n, depth):
    det, _, lifted, refined, _, T = _inputs("fuel_tank", 0)
    assert lifted.valid.sum() == 2  # the other keypoints are hidden
    keep = _keep(lifted, n, True)
    off = FitConfig(cloud_only=False, cloud_only_sensor=False).for_depth(depth)
    assert fit_object(det, keep, refined, EYE, off) == Skip(
        f"too few keypoints with depth ({n} < 3)", 0)
    est = fit_object(det, keep, refined, EYE, FitConfig().for_depth(depth))
    assert not isinstance(est, Skip), est
    assert est.extra["cloud_only"] and est.extra["rays_used"] == 2 - n
    rot = S.rotation_error_deg("fuel_tank", est.T_cam_obj[:3, :3], T[:3, :3])
    assert rot < 1.0 and np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3]) < 0.003


def _pushed_across(lifted: LiftedKeypoints, m: float, seed: int = 0) -> LiftedKeypoints:
    """Every lifted keypoint moved ``m`` across its ray, in a random direction."""
    rng = np.random.default_rng(seed)
    pts = lifted.points_cam.copy()
    for j in np.flatnonzero(lifted.valid):
        u = pts[j] / np.linalg.norm(pts[j])
        d = rng.normal(size=3)
        d -= (d @ u) * u
        pts[j] += m * d / np.linalg.norm(d)
    return LiftedKeypoints(pts, lifted.valid, lifted.weight)


def test_a_class_keypoint_weight_for_sensor_depth_lets_the_cloud_outweigh_keypoints():
    """``FitConfig.keypoint_weights_sensor``: with a sensor's exact cloud, keypoints lifted
    15 mm off across their rays (2-D noise, or the depth of a surface behind a thin
    part) turn a box off it at weight 1, and not at 0.2 (off by default: measured in
    docs/fitting.md section 5)."""
    det, _, lifted, refined, _, T = _inputs("oru_box", 0)
    off = _pushed_across(lifted, 0.015)
    assert FitConfig().for_depth("sensor").keypoint_weights == ()
    errors = []
    for weights in ((), (("oru_box", 0.2),)):
        est = fit_object(det, off, refined, EYE,
                         FitConfig(keypoint_weights_sensor=weights).for_depth("sensor"))
        assert not isinstance(est, Skip), est
        errors.append((S.rotation_error_deg("oru_box", est.T_cam_obj[:3, :3], T[:3, :3]),
                       1e3 * float(np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3]))))
    (rot_1, _), (rot, mm) = errors
    assert rot < 1.0 and mm < 6.0, errors
    assert rot_1 > 2.0, errors  # at weight 1 the keypoints do turn it
    stereo = FitConfig(keypoint_weights_sensor=(("oru_box", 0.2),)).for_depth("stereo")
    assert stereo.keypoint_weights == ()


def test_a_fuel_tank_whose_cloud_shows_one_dome_leaves_its_length_a_lower_bound():
    """Seen from one end, as stereo sees a tank whose body recedes behind its near dome,
    the cloud holds that dome only and cannot tell C (``FitConfig.open_ends``): the far
    end is an open side and C a lower bound.  The same tank with its whole cloud keeps
    both ends."""
    det, _, lifted, refined, params, T = _inputs("fuel_tank", 1)
    assert lifted.valid[0]  # the valve, with depth; the other keypoints as rays
    one = _keep(lifted, 1, True)
    est = fit_object(det, one, refined, EYE, FitConfig())
    assert not isinstance(est, Skip) and "open_sides" not in est.extra, est
    z = (refined.points_cam - T[:3, 3]) @ T[:3, 2]
    dome = RefinedObject(refined.mask, refined.points_cam[z > params["C"] / 2])
    est = fit_object(det, one, dome, EYE, FitConfig())
    assert not isinstance(est, Skip), est
    assert est.extra["open_sides"] == ["-z"] and est.extra["unmeasured"] == ("C",)
    off = FitConfig(open_ends=())
    assert "open_sides" not in fit_object(det, one, dome, EYE, off).extra
    # the valve and lug_b both with depth measure C by their distance: no end is open
    two = fit_object(det, _keep(lifted, 2, True), dome, EYE, FitConfig())
    assert not isinstance(two, Skip) and "open_sides" not in two.extra, two
    # the map moves a frame that saw the valve end onto a longer fused C with that end kept
    from orbitsight.fit.sides import keep_seen_sides

    moved = keep_seen_sides("fuel_tank", np.eye(4), {"R": 0.2, "C": 0.1}, {"R": 0.2, "C": 0.5},
                            ["-z"])
    assert moved[2, 3] == pytest.approx(-0.2)  # the valve end, at C/2 + R, stays at 0.25


def test_the_open_end_test_holds_at_the_catalogs_longest_tank():
    """``open_ends`` steps C to see which keypoints move with it: at C = 0.6, the
    catalog's largest, that step must not leave the range (map60d's tank fitted at the
    bound had stopped a run)."""
    from orbitsight.catalog import get_template
    from orbitsight.fit.evidence import open_ends
    from orbitsight.fit.joint import JointResult

    tpl = get_template("fuel_tank")
    params = {"R": 0.2, "C": 0.6}
    best = JointResult(np.eye(4), params, 0.0, 0.0, 0.0, 0, True)
    pts = np.array([[0.0, 0.1, -0.5], [0.1, 0.0, -0.45], [0.0, -0.1, -0.48]] * 10)
    out = open_ends(tpl, best, pts, ["bottom", "lug_a"], FitConfig(), {},
                     with_depth=["bottom"])
    assert out["open_sides"] == ["+z"] and out["unmeasured"] == ("C",)
    assert open_ends(tpl, best, pts, ["bottom", "lug_a"], FitConfig(), {},
                      with_depth=["bottom", "lug_a"]) == {}


def test_a_keypoint_lifted_behind_a_thin_part_joins_the_fit_as_a_ray():
    """A grapple fixture's cam (a 2 cm bar) lifted 14 cm behind itself, onto what lies
    behind it, as stereo does through a loose mask: RANSAC leaves it out, and the joint
    fit takes its ray, not the one-sided depth bound of a hidden keypoint, which pulls
    the model back (``FitConfig.outliers_behind_as_rays``)."""
    det, _, lifted, refined, params, T = _inputs("grapple_fixture", 3)
    cam = get_template("grapple_fixture").keypoint_names.index("cam_tip")
    assert lifted.valid[cam]
    p = lifted.points_cam.copy()
    p[cam] *= 1.0 + 0.14 / np.linalg.norm(p[cam])
    behind = replace(lifted, points_cam=p)
    errors = {}
    for on in (True, False):
        cfg = FitConfig(outliers_behind_as_rays=("grapple_fixture",) if on else ())
        est = fit_object(det, behind, refined, EYE, cfg)
        assert not isinstance(est, Skip), est
        errors[on] = (abs(est.params["S"] / params["S"] - 1.0),
                      float(np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3])))
    assert errors[True][0] < 0.01 and errors[True][1] < 0.002, errors
    assert errors[False][0] > 0.05 and errors[False][1] > 0.005, errors  # pulled back
    est = fit_object(det, behind, refined, EYE)
    assert est.extra["rays_used"] == 1
    assert est.extra["keypoints_used"] == int(lifted.valid.sum()) - 1


def test_only_outliers_lifted_behind_their_pose_become_rays():
    """An outlier lifted in front of where the pose puts it (a hidden keypoint, read on
    the surface before it) keeps its one-sided bound; one lifted behind becomes a ray;
    inliers and keypoints the fit does not use stay as they were."""
    from orbitsight.fit.object import _behind_as_rays

    model = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.1, 1.0], [0.1, 0.1, 1.0]])
    obs = model * np.array([[1.0], [0.8], [1.3], [1.3]])  # inlier, in front, behind, behind
    valid = np.ones(4, bool)
    inliers = np.array([True, False, False, True])
    only = np.zeros(4, bool)
    _, _, _, rays = _behind_as_rays((obs, valid, np.ones(4), only), model, inliers)
    assert rays.tolist() == [False, False, True, False]
    unused = valid & (np.arange(4) != 2)  # a keypoint the fit does not use stays out
    _, _, _, rays = _behind_as_rays((obs, unused, np.ones(4), only), model, inliers)
    assert not rays.any()
