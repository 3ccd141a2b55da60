"""Face-length pairs, size from keypoints, Kabsch, RANSAC and symmetric orders."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from orbitsight.catalog import get_template
from orbitsight.fit import kabsch, pair_table, ransac_pose, size_from_keypoints
from orbitsight.fit.pose import align_axis, keypoint_orders
from orbitsight.fit.size import keypoints_fast


def _pair(cls, a, b):
    tpl = get_template(cls)
    names = tpl.keypoint_names
    table = pair_table(cls)
    i, j = sorted((names.index(a), names.index(b)))
    row = np.flatnonzero((table.pairs[:, 0] == i) & (table.pairs[:, 1] == j))
    return dict(zip(tpl.param_names, table.jacobian[row[0]], strict=True))


def test_face_length_pairs_come_from_the_template():
    np.testing.assert_allclose(list(_pair("oru_box", "c000", "c100").values()), [1, 0, 0],
                               atol=1e-6)
    np.testing.assert_allclose(list(_pair("fuel_tank", "lug_a", "lug_b").values()), [2, 0],
                               atol=1e-6)
    np.testing.assert_allclose(list(_pair("handrail", "foot_a", "foot_b").values()), [1, 0],
                               atol=1e-6)


@pytest.mark.parametrize("cls", ["oru_box", "fuel_tank", "grapple_fixture", "handrail"])
def test_size_from_exact_keypoints(cls):
    tpl = get_template(cls)
    rng = np.random.default_rng(1)
    params = {n: lo + 0.3 * (hi - lo) for n, (lo, hi) in tpl.param_ranges.items()}
    kp = tpl.keypoints_at(params)
    np.testing.assert_allclose(
        keypoints_fast(tpl, np.array([params[n] for n in tpl.param_names])), kp, atol=1e-12)
    R = Rotation.random(random_state=rng).as_matrix()
    obs = kp @ R.T + (0.1, 0.0, 2.0)
    k = len(kp)
    est, measured = size_from_keypoints(cls, obs, np.ones(k, bool), np.ones(k))
    assert measured.all()
    for n in tpl.param_names:
        assert est[n] == pytest.approx(params[n], abs=1e-4)


def test_kabsch_and_ransac_with_an_outlier():
    tpl = get_template("oru_box")
    kp = tpl.keypoints_at(tpl.default_params())
    R = Rotation.from_euler("xyz", [20, -35, 60], degrees=True).as_matrix()
    obs = kp @ R.T + (0.2, -0.1, 1.9)
    R1, t1 = kabsch(kp, obs)
    np.testing.assert_allclose(R1, R, atol=1e-9)
    obs[3] += (0.0, 0.0, -0.3)  # a hidden corner lifted onto the face in front
    valid = np.ones(len(kp), bool)
    hyp = ransac_pose(tpl, kp, obs, valid, np.ones(len(kp)))
    assert not hyp.inliers[3] and hyp.inliers.sum() == len(kp) - 1
    np.testing.assert_allclose(hyp.R_cam_obj, R, atol=1e-6)


def test_handrail_tries_both_orders():
    tpl = get_template("handrail")
    orders = keypoint_orders(tpl)
    assert len(orders) == 2
    np.testing.assert_array_equal(orders[1], [1, 0, 3, 2, 4])
    assert len(keypoint_orders(get_template("solar_panel"))) == 1  # pose-only symmetry


def test_axis_only_poses_put_the_line_on_the_observations():
    tpl = get_template("antenna_dish")
    kp = tpl.keypoints_at(tpl.default_params())
    R = Rotation.from_euler("xyz", [40, 10, 0], degrees=True).as_matrix()
    obs = kp @ R.T + (0.0, 0.0, 2.0)
    poses = align_axis(kp, obs, np.ones(3, bool), np.ones(3))
    assert len(poses) == 8
    for Rp, tp in poses:
        np.testing.assert_allclose(kp @ Rp.T + tp, obs, atol=1e-9)


@pytest.mark.parametrize("share", [1.0, 0.4])  # the whole dish, or a sector of it
def test_the_dish_diameter_comes_from_its_rim_on_evenly_spread_points(share):
    from orbitsight.fit.size import size_from_cloud

    # points spread evenly over the dish cone (z = 0.15 D rho / (D/2)), as pixels are
    rng = np.random.default_rng(0)
    D = 0.8
    rho = D / 2 * np.sqrt(rng.uniform(size=4000))  # area-uniform radii
    phi = rng.uniform(0, 2 * np.pi * share, size=4000)
    pts = np.c_[rho * np.cos(phi), rho * np.sin(phi), 0.15 * D * rho / (D / 2)]
    out = size_from_cloud("antenna_dish", {"D": 0.6, "F": 0.4}, pts)
    assert out["D"] == pytest.approx(D, rel=0.003) and out["F"] == 0.4
