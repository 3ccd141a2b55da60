"""Rectification: identity detection, geometry on a distorted rig, degenerate rigs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from orbitsight.camera import project, transform_points
from orbitsight.errors import CalibrationError
from orbitsight.io.rig import Rig, default_rig
from orbitsight.stereo.config import StereoConfig
from orbitsight.stereo.rectify import is_rectified, rectification

#: Tolerances (pixels) of rectified coordinates computed two ways.
TOL_PX = 1e-3


def _distorted_rig() -> Rig:
    base = default_rig()
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.4, -0.8, 0.3], degrees=True).as_matrix()
    T[:3, 3] = [-0.118, 0.004, 0.002]
    K_r = base.K_left.copy()
    K_r[0, 0] *= 1.01
    K_r[1, 1] *= 1.01
    K_r[0, 2] += 3.0
    return Rig(base.image_size, base.K_left, np.array([-0.12, 0.03, 4e-4, -2e-4, 0.0]),
               K_r, np.array([-0.05, 0.01, -3e-4, 1e-4, 0.0]), T)


def test_default_rig_is_identity():
    rig = default_rig()
    assert is_rectified(rig)
    r = rectification(rig)
    assert r.identity
    np.testing.assert_array_equal(r.P1[:, :3], rig.K_left)
    assert r.baseline_m == pytest.approx(0.12)
    a = np.zeros((480, 640), np.uint8)
    b = np.ones((480, 640), np.uint8)
    la, lb = r.rectify(a, b)
    assert la is a and lb is b
    uv = np.array([[10.5, 20.25], [600.0, 400.0]])
    np.testing.assert_array_equal(r.rectify_points_left(uv), uv)
    assert rectification(rig) is r  # cached


def test_distorted_rig_point_agrees_with_both_projections():
    rig = _distorted_rig()
    assert not is_rectified(rig)
    r = rectification(rig)
    assert not r.identity
    X_left = np.array([[0.1, -0.05, 1.2], [-0.3, 0.2, 2.0], [0.25, 0.15, 0.6]])
    uv_l = project(rig.K_left, rig.dist_left, X_left)
    uv_r = project(rig.K_right, rig.dist_right, transform_points(rig.T_right_left, X_left))
    # Rectified coordinates from the left projection, and directly from the 3-D point.
    xy_l = r.rectify_points_left(uv_l)
    X_rect = X_left @ r.R1.T
    direct = X_rect @ r.P1[:, :3].T
    np.testing.assert_allclose(xy_l, direct[:, :2] / direct[:, 2:], atol=TOL_PX)
    # The right projection, rectified, lies on the same row at x_l - f*b/z.
    import cv2

    xy_r = cv2.undistortPoints(uv_r.reshape(-1, 1, 2), rig.K_right, rig.dist_right,
                               R=r.R2, P=r.P2,
                               criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50,
                                         1e-10)).reshape(-1, 2)
    np.testing.assert_allclose(xy_r[:, 1], xy_l[:, 1], atol=TOL_PX)
    np.testing.assert_allclose(xy_l[:, 0] - xy_r[:, 0], r.f_px * r.baseline_m / X_rect[:, 2],
                               atol=TOL_PX)
    # The remap maps agree: rectified pixel -> original pixel is the inverse.
    mx, my = cv2.convertMaps(*r.maps_left, cv2.CV_32FC1)
    x, y = np.rint(xy_l[0]).astype(int)
    back = cv2.undistortPoints(np.array([[[mx[y, x], my[y, x]]]]), rig.K_left, rig.dist_left,
                               R=r.R1, P=r.P1).ravel()
    np.testing.assert_allclose(back, [x, y], atol=0.05)  # fixed-point maps: 1/32 px


def _rig_with_T(t, R=None) -> Rig:
    base = default_rig()
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    # None: the right camera centre 0.12 m along the left camera's +x.
    T[:3, 3] = -T[:3, :3] @ np.array([0.12, 0.0, 0.0]) if t is None else t
    return Rig(base.image_size, base.K_left, base.dist_left, base.K_right, base.dist_right, T)


@pytest.mark.parametrize("t, R, message", [
    ([0.0, 0.0, 0.0], None, "zero baseline"),
    ([0.0, -0.12, 0.0], None, "from horizontal"),
    ([0.12, 0.0, 0.0], None, "swapped"),
    (None, Rotation.from_euler("y", 50, degrees=True).as_matrix(), "rotated 50 deg"),
])
def test_degenerate_rig_names_the_problem(t, R, message):
    with pytest.raises(CalibrationError, match=message):
        rectification(_rig_with_T(t, R))


def test_config_disparity_range_covers_workspace():
    rig = default_rig()
    f, b = rig.K_left[0, 0], rig.baseline
    lo, num = StereoConfig().disparity_range(f, b)
    assert num % 16 == 0
    assert lo <= f * b / 3.0 and lo + num - 1 >= f * b / 0.4
    assert lo > 0
    assert StereoConfig(min_disparity=0, num_disparities=64).disparity_range(f, b) == (0, 64)
