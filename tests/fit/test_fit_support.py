"""A mounted handrail's standoff height from the surface seen around it (fit.support)."""

from __future__ import annotations

import numpy as np
import pytest

from orbitsight.camera import transform_points
from orbitsight.fit.support import (
    SupportConfig,
    onto_support,
    ring_open_share,
    ring_points,
    standoff_height,
)

RNG = np.random.default_rng(3)


def _pose(tilt_deg: float = 0.0) -> np.ndarray:
    """A handrail 1.2 m in front of the camera, its base tilted towards it."""
    a = np.radians(120.0 + tilt_deg)
    R = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, (0.05, -0.02, 1.2)
    return T


def _surface(T_cam_obj: np.ndarray, z: float = 0.0, noise: float = 0.0, tilt_deg: float = 0.0,
             n: int = 3000) -> np.ndarray:
    """Camera-frame points of the plane z (object frame) around a 0.5 m rail, tilted
    about y (across the rail) by ``tilt_deg``, with the standoffs' feet cut out."""
    x, y = RNG.uniform(-0.5, 0.5, n), RNG.uniform(-0.3, 0.3, n)
    keep = ~((np.abs(np.abs(x) - 0.25) < 0.03) & (np.abs(y) < 0.03))
    x, y = x[keep], y[keep]
    zz = z + x * np.tan(np.radians(tilt_deg)) + RNG.normal(0.0, noise, len(x))
    return transform_points(T_cam_obj, np.c_[x, y, zz])


def _rolled(T: np.ndarray, deg: float, bar_z: float) -> np.ndarray:
    """``T`` turned by ``deg`` about the bar's axis (x, at height ``bar_z``)."""
    a = np.radians(deg)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ Rx
    bar = T[:3, :3] @ np.array([0.0, 0.0, bar_z]) + T[:3, 3]
    out[:3, 3] = bar - out[:3, :3] @ np.array([0.0, 0.0, bar_z])
    return out


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def _shifted(T_true: np.ndarray, dz: float) -> np.ndarray:
    T = T_true.copy()
    T[:3, 3] += T_true[:3, 2] * dz
    return T


@pytest.mark.parametrize("noise", [0.0, 0.004])
def test_the_standoff_height_comes_from_the_surface_under_the_rail(noise):
    T_true = _pose()
    s_true = 0.055
    # the fit saw the bar only: S at mid-range, so its origin is 2 cm under the surface
    T_fit = _shifted(T_true, s_true - 0.075)
    out = onto_support("handrail", T_fit, {"A": 0.5, "S": 0.075}, _surface(T_true, noise=noise))
    assert out is not None
    T, params, extra = out
    assert params["S"] == pytest.approx(s_true, abs=0.002)
    assert params["A"] == 0.5
    np.testing.assert_allclose(T[:3, 3], T_true[:3, 3], atol=0.002)
    assert _angle_deg(T[:3, :3], T_true[:3, :3]) < 0.5
    # the bar stays where it was seen
    bar_fit = transform_points(T_fit, np.array([[0.0, 0.0, 0.075 + 0.0125]]))
    bar_new = transform_points(T, np.array([[0.0, 0.0, params["S"] + 0.0125]]))
    np.testing.assert_allclose(bar_new, bar_fit, atol=1e-9)
    assert extra["support_points"] >= SupportConfig().min_points
    assert extra["support_shift_m"] == pytest.approx(0.075 - s_true, abs=0.002)


@pytest.mark.parametrize("roll", [14.0, -30.0, 178.0])
def test_the_turn_about_the_bar_comes_from_the_surface_too(roll):
    """The keypoints on the bar fix it but not the standoffs' turn about it (stereo
    fits were 14 deg off, median; some upside down)."""
    T_true, s_true = _pose(), 0.07
    bar_z = s_true + 0.0125
    T_fit = _rolled(_shifted(T_true, s_true - 0.075), roll, 0.075 + 0.0125)
    T_fit_bar = T_fit[:3, :3] @ np.array([0.0, 0.0, 0.0875]) + T_fit[:3, 3]
    out = onto_support("handrail", T_fit, {"A": 0.5, "S": 0.075},
                       _surface(T_true, noise=0.003))
    assert out is not None
    T, params, extra = out
    assert _angle_deg(T[:3, :3], T_true[:3, :3]) < 1.0
    assert params["S"] == pytest.approx(s_true, abs=0.002)
    np.testing.assert_allclose(T[:3, 3], T_true[:3, 3], atol=0.003)
    bar = T[:3, :3] @ np.array([0.0, 0.0, params["S"] + 0.0125]) + T[:3, 3]
    np.testing.assert_allclose(bar, T_fit_bar, atol=1e-9)
    np.testing.assert_allclose(bar, T_true[:3, :3] @ [0.0, 0.0, bar_z] + T_true[:3, 3],
                               atol=0.003)
    assert abs(abs(extra["support_turn_deg"]) - abs(roll)) < 1.0


def test_the_height_stays_inside_the_catalog_range():
    T_true = _pose()
    # a surface 13 cm under the bar would mean S = 0.105: clipped to 0.10
    out = onto_support("handrail", _shifted(T_true, 0.0), {"A": 0.5, "S": 0.075},
                       _surface(T_true, z=-0.03))
    assert out is not None and out[1]["S"] == pytest.approx(0.10)


@pytest.mark.parametrize("case", ["open space", "far behind", "tilted", "rough", "not mounted"])
def test_no_surface_under_the_rail_keeps_the_fit(case):
    T = _pose()
    support = {"open space": np.zeros((0, 3)),
               "far behind": _surface(T, z=-0.25),
               "tilted": _surface(T, tilt_deg=20.0),  # across the rail, not about it
               "rough": _surface(T, noise=0.03),
               "not mounted": _surface(T)}[case]
    cls = "oru_box" if case == "not mounted" else "handrail"
    params = {"A": 0.5, "S": 0.075} if cls == "handrail" else {"L": 0.4, "W": 0.3, "H": 0.2}
    assert onto_support(cls, T, params, support) is None


def test_ring_points_lie_around_the_mask_and_skip_missing_depth():
    h, w = 60, 80
    mask = np.zeros((h, w), bool)
    mask[20:40, 30:50] = True
    cloud = np.full((h, w, 3), np.nan, np.float32)
    vv, uu = np.mgrid[0:h, 0:w]
    cloud[..., 0], cloud[..., 1], cloud[..., 2] = uu, vv, 1.0
    cloud[:5] = np.nan  # no depth in the top rows
    pts = ring_points(mask, cloud, SupportConfig(inner_px=2, outer_px=6))
    u, v = pts[:, 0].astype(int), pts[:, 1].astype(int)
    assert len(pts) > 0 and not mask[v, u].any() and np.all(v >= 5)
    # distance to the mask (OpenCV's 3x3 approximation of the Euclidean one)
    du, dv = np.maximum(np.maximum(30 - u, u - 49), 0), np.maximum(np.maximum(20 - v, v - 39), 0)
    gap = np.hypot(du, dv)
    assert gap.min() > 2 and gap.max() <= 6.5
    assert ring_points(np.zeros((h, w), bool), cloud).shape == (0, 3)


def test_the_plane_is_the_same_under_load():
    """The ring of map92003's handrail in frame 24 holds two planes of about equal
    support; Open3D's RANSAC with its early stop picked either, depending on thread
    timing (2 answers in 16 calls while another thread kept the cores busy)."""
    import threading
    from pathlib import Path

    from orbitsight.fit.support import SupportConfig, _plane

    q = np.load(Path(__file__).parent / "data" / "support_two_planes.npy").astype(np.float64)

    def burn():
        x = np.random.default_rng(0).random((1000, 1000))
        for _ in range(3):
            x @ x

    answers = set()
    for i in range(16):
        t = threading.Thread(target=burn)
        if i % 2:
            t.start()
        n, d, inl = _plane(q, SupportConfig(), SupportConfig().inlier_m)
        answers.add((tuple(np.round(n, 9)), round(d, 9), int(inl.sum())))
        if i % 2:
            t.join()
    assert len(answers) == 1, answers


def test_stereo_scatter_on_the_surface_is_allowed_for_with_stereo_depth():
    # the surface 1.2 m away scattered by 14 mm (as stereo's on a plain hull, measured
    # on ho93102: under half of the points within 3 cm were within 8 mm): with the
    # sensor's 8-mm inliers the surface is refused; the stereo configuration allows
    # for noise growing with z^2
    from orbitsight.fit.object import FitConfig

    T_true = _pose()
    T_fit = _shifted(T_true, 0.055 - 0.075)
    ring = _surface(T_true, noise=0.014)
    args = ("handrail", T_fit, {"A": 0.5, "S": 0.075}, ring)
    assert onto_support(*args, FitConfig().for_depth("sensor").support) is None
    out = onto_support(*args, FitConfig().for_depth("stereo").support)
    assert out is not None
    assert out[1]["S"] == pytest.approx(0.055, abs=0.005)


def _standoffs(T_cam_obj: np.ndarray, A: float, S: float, n: int = 200,
               noise: float = 0.0) -> np.ndarray:
    """Camera-frame points on the side faces of a handrail's two standoffs (30 mm
    square, from the foot at z = 0 up to the bar at z = S)."""
    side = RNG.integers(0, 4, n)
    a, z = RNG.uniform(-0.015, 0.015, n), RNG.uniform(0.0, S, n)
    x = np.where(side < 2, a, np.where(side == 2, 0.015, -0.015))
    y = np.where(side < 2, np.where(side == 0, 0.015, -0.015), a)
    x = x + np.where(RNG.random(n) < 0.5, -A / 2, A / 2)
    return transform_points(T_cam_obj, np.c_[x, y, z] + RNG.normal(0.0, noise, (n, 3)))


def _bar(T_cam_obj: np.ndarray, A: float, S: float, n: int = 400) -> np.ndarray:
    x = RNG.uniform(-(A + 0.03) / 2, (A + 0.03) / 2, n)
    y, z = RNG.uniform(-0.0125, 0.0125, n), S + RNG.uniform(0.0, 0.025, n)
    return transform_points(T_cam_obj, np.c_[x, y, z])


@pytest.mark.parametrize("noise", [0.0, 0.003])
def test_in_open_space_the_height_comes_from_the_standoffs(noise):
    # nothing with depth around the rail but the bar's own spill: the standoffs' far
    # ends are the silhouette, so their reach below the bar is S
    T_true, s_true = _pose(), 0.055
    T_fit = _shifted(T_true, s_true - 0.075)  # S at mid-range: the origin 2 cm too low
    params = {"A": 0.5, "S": 0.075}
    pts = np.vstack([_bar(T_true, 0.5, s_true), _standoffs(T_true, 0.5, s_true, noise=noise)])
    spill = _bar(T_true, 0.5, s_true, 20)
    out = standoff_height("handrail", T_fit, params, pts, spill, 1.0)
    assert out is not None
    T, p, extra = out
    assert p["S"] == pytest.approx(s_true, abs=0.003) and p["A"] == 0.5
    np.testing.assert_allclose(T[:3, 3], T_true[:3, 3], atol=0.003)
    np.testing.assert_allclose(T[:3, :3], T_fit[:3, :3])  # the turn is kept
    bar_fit = transform_points(T_fit, np.array([[0.0, 0.0, 0.075 + 0.0125]]))
    bar_new = transform_points(T, np.array([[0.0, 0.0, p["S"] + 0.0125]]))
    np.testing.assert_allclose(bar_new, bar_fit, atol=1e-9)
    assert extra["standoff_points"] > 150
    assert extra["standoff_shift_m"] == pytest.approx(0.075 - s_true, abs=0.003)


def test_in_open_space_the_standoffs_ends_outside_a_cut_mask_still_give_the_height():
    # a degraded mask cut the standoffs 2 cm short of their feet: the refined points
    # reach only the part near the bar, and the ring around the mask (from a few pixels
    # out) holds their last 12 mm (f4097203d's floating rail: S at the catalog's lower
    # bound in 14 of its 60 RGB-D frames)
    T_true, s_true = _pose(), 0.08
    T_fit = _shifted(T_true, s_true - 0.075)
    params = {"A": 0.5, "S": 0.075}
    legs = _standoffs(T_true, 0.5, s_true, n=600)
    z = transform_points(np.linalg.inv(T_true), legs)[:, 2]
    pts = np.vstack([_bar(T_true, 0.5, s_true), legs[z >= 0.02]])
    ends = legs[z < 0.012][:20]  # fewer than SupportConfig.min_points: still open space
    far = transform_points(T_true, np.c_[np.full(10, 0.25), np.zeros(10), np.full(10, -0.4)])
    ring = np.vstack([ends, far, np.full((3, 3), np.nan)])  # the hull far behind, no depth
    alone = standoff_height("handrail", T_fit, params, pts, ring, 1.0,
                            SupportConfig(standoff_ring=False))
    assert alone is not None and alone[1]["S"] < s_true - 0.015  # the refined points' reach
    out = standoff_height("handrail", T_fit, params, pts, ring, 1.0)
    # the ring's median reach: the middle of its 12 mm, not the feet
    assert out is not None and out[1]["S"] == pytest.approx(s_true - 0.006, abs=0.004)
    assert out[2]["standoff_points"] == alone[2]["standoff_points"] + len(ends)
    few = standoff_height("handrail", T_fit, params, pts, np.vstack([ends[:4], far]), 1.0)
    assert few is not None and few[1]["S"] == pytest.approx(alone[1]["S"])  # 4 < 5 ends


@pytest.mark.parametrize("case", ["surface in reach", "lit around", "bar only", "not mounted",
                                  "no ring"])
def test_the_standoffs_give_no_height_unless_in_open_space(case):
    T, s = _pose(), 0.055
    pts = np.vstack([_bar(T, 0.5, s), _standoffs(T, 0.5, s) if case != "bar only"
                     else np.zeros((0, 3))])
    ring = {"surface in reach": _surface(T), "no ring": None}.get(case, np.zeros((0, 3)))
    # "lit around": no depth there, but not the black sky (a textureless hull)
    open_share = 0.2 if case == "lit around" else 1.0
    cls = "oru_box" if case == "not mounted" else "handrail"
    params = {"A": 0.5, "S": 0.075} if cls == "handrail" else {"L": 0.4, "W": 0.3, "H": 0.2}
    assert standoff_height(cls, _shifted(T, s - 0.075), params, pts, ring, open_share) is None


def test_the_open_share_of_the_ring_is_the_dark_share_without_depth_with_stereo():
    h, w = 60, 80
    mask = np.zeros((h, w), bool)
    mask[25:35, 30:50] = True
    pts = np.full((h, w, 3), np.nan)
    image = np.zeros((h, w, 3), np.uint8)
    image[:, :40] = 120  # the left half lit (a textureless hull), the right half sky
    assert ring_open_share(mask, pts, image, "stereo") == pytest.approx(0.5, abs=0.05)
    # sensor depth: a pixel without depth is no return, lit or not
    assert ring_open_share(mask, pts, image, "sensor") == 1.0
    # with depth everywhere nothing is open
    pts[:] = (0.0, 0.0, 1.0)
    assert ring_open_share(mask, pts, image, "stereo") == 0.0
    assert ring_open_share(mask, pts, None, "stereo") == 0.0
    assert ring_open_share(np.zeros((h, w), bool), pts, image, "sensor") == 0.0


@pytest.mark.parametrize("open_share, ring, feet, expect", [
    (0.0, "surface", False, "support_points"),  # mounted: the surface decides
    (0.5, "surface", False, None),              # open space around: no surface is sought
    (0.5, "none", False, "standoff_points"),    # ... with nothing in reach, the standoffs
    (0.5, "none", True, None),                  # ... unless a foot was fitted: S measured
    (0.0, "none", False, None),                 # no surface, not open space: the fit stays
])
def test_the_fit_uses_the_surface_when_mounted_and_the_standoffs_in_open_space(
        open_share, ring, feet, expect):
    from orbitsight.catalog import get_template
    from orbitsight.fit.joint import JointResult
    from orbitsight.fit.object import FitConfig, _on_support

    T_true, s = _pose(), 0.055
    best = JointResult(_shifted(T_true, s - 0.075), {"A": 0.5, "S": 0.075}, 0.0, 0.0, 0.0, 1,
                       True)
    pts = np.vstack([_bar(T_true, 0.5, s), _standoffs(T_true, 0.5, s)])
    support = _surface(T_true) if ring == "surface" else np.zeros((0, 3))
    out, extra = _on_support(get_template("handrail"), best, support, pts, open_share, feet,
                             FitConfig())
    if expect is None:  # the height stays the fit's: unmeasured unless a foot was fitted
        assert out is best and extra == ({} if feet else {"unmeasured": ("S",)})
    else:
        assert expect in extra and "unmeasured" not in extra
        assert out.params["S"] == pytest.approx(s, abs=0.003)


def test_a_fitted_foot_is_a_base_keypoint_in_either_order():
    from orbitsight.catalog import get_template
    from orbitsight.fit.object import _base_seen

    tpl = get_template("handrail")  # foot_a, foot_b, end_a, end_b, grip
    ends = np.array([False, False, True, True, True])
    assert not _base_seen(tpl, np.arange(5), ends)
    assert _base_seen(tpl, np.arange(5), ends | [True, False, False, False, False])
    # the half turn about z: observed foot_a is the template's foot_b
    assert _base_seen(tpl, np.array([1, 0, 3, 2, 4]), ends | [False, True, False, False, False])
    assert not _base_seen(get_template("oru_box"), np.arange(11), np.ones(11, bool))


def test_a_row_of_points_along_the_rail_is_no_surface():
    # all the ring has is a 2-cm strip beside the rail (a hull seam: the only stereo
    # depth on a plain hull); the plane through it is free to turn about it
    T_true = _pose()
    T_fit = _shifted(T_true, 0.055 - 0.075)
    x, y = RNG.uniform(-0.5, 0.5, 400), RNG.uniform(0.04, 0.06, 400)
    seam = transform_points(T_true, np.c_[x, y, np.zeros_like(x)])
    args = ("handrail", T_fit, {"A": 0.5, "S": 0.075}, seam)
    assert onto_support(*args) is None
    assert onto_support(*args, SupportConfig(min_across_z=0.0)) is not None


def test_a_surface_the_camera_sees_from_behind_is_not_the_rails():
    # the rail's +z points away from the camera: its mounting surface would hide it
    T_true = _pose(180.0)
    assert T_true[:3, 2] @ -T_true[:3, 3] < 0  # the camera on the surface's far side
    T_fit = _shifted(T_true, 0.055 - 0.075)
    args = ("handrail", T_fit, {"A": 0.5, "S": 0.075}, _surface(T_true))
    assert onto_support(*args) is None
    assert onto_support(*args, SupportConfig(camera_side=False)) is not None


def test_a_rail_fitted_upside_down_with_its_height_unmeasured_is_turned_by_the_depth():
    # FitConfig.turn_past_margin: a rail rendered on the plane of its feet; the fit upside
    # down (standoffs towards the camera) stands where the camera sees the hull behind
    # it, the half turn about the bar does not
    import scenes as S

    from orbitsight.catalog import get_template
    from orbitsight.fit.evidence import measured_result
    from orbitsight.fit.object import FitConfig, _turn_by_view

    fr, params, T = S.scene("handrail", 2, distance=1.2, neighbour=False)
    # the hull it is mounted on: the plane of its feet, wherever the rail is not
    n, p0 = T[:3, 2], T[:3, 3]
    along = S.RAYS @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        hull = np.where(np.abs(along) > 1e-6, (p0 @ n) / along, np.nan) * S.RAYS[..., 2]
    rail = fr.instances_left == 1
    z = np.where(rail, fr.depth_left, np.where(hull > 0, hull, np.nan)).astype(np.float64)
    pts = S.depth_frame(fr.depth_left).points_cam[rail].astype(np.float64)
    tpl, cfg = get_template("handrail"), FitConfig()
    view = (z, S.RIG.K_left, S.RIG.dist_left)
    h = params["S"] + 0.0125  # the bar's axis
    half = np.diag([1.0, -1.0, -1.0, 1.0])
    half[2, 3] = 2.0 * h
    right = measured_result(tpl, T, params, pts, cfg)
    upside_down = measured_result(tpl, T @ half, params, pts, cfg)
    guess = {"unmeasured": ("S",)}
    turned, extra = _turn_by_view(tpl, upside_down, guess, pts, view, cfg)
    assert np.allclose(turned.T_cam_obj, T, atol=1e-9) and extra["turned_by_view"] > 0.1
    kept, extra = _turn_by_view(tpl, right, guess, pts, view, cfg)
    assert kept is right and extra == guess
    # measured S, no depth to tell, or the check off: the fit stands as it is
    for best, ex, v, c in ((upside_down, {}, view, cfg),
                           (upside_down, guess, (np.full_like(z, np.nan),) + view[1:], cfg),
                           (upside_down, guess, None, cfg),
                           (upside_down, guess, view, FitConfig(turn_past_margin=None))):
        assert _turn_by_view(tpl, best, ex, pts, v, c)[0] is best


def test_the_rings_standoff_ends_count_with_sensor_depth_only():
    # stereo spreads a rail's depth past its silhouette, into the ring
    from orbitsight.fit.object import FitConfig

    assert FitConfig().for_depth("sensor").support.standoff_ring
    assert not FitConfig().for_depth("stereo").support.standoff_ring
