"""A handrail seen with fewer than 2 keypoints: its bar from the cloud, its ends from the
outline (``fit.bar``), and how the map keeps the end it saw."""

from __future__ import annotations

import numpy as np
import pytest
import scenes as S
import trimesh

from orbitsight.fit import FitConfig, Skip, fit_object
from orbitsight.fit.bar import Bar, place_bar
from orbitsight.fit.sides import keep_seen_sides, lower_bounds
from orbitsight.fit.support import ring_support
from orbitsight.refine import lift_keypoints, refine_mask
from orbitsight.synth.render import render_frame
from orbitsight.synth.scene import Scene, SceneObject

EYE = np.eye(4)
PARAMS = {"A": 0.6, "S": 0.08}
NAMES = ("foot_a", "foot_b", "end_a", "end_b", "grip")
OVER = 0.015  # the bar's overhang past the standoffs (catalog: A + 0.03 long)


def _pose(shift: float = 0.0, turn_deg: float = 120.0) -> np.ndarray:
    """T_cam_obj of a rail 1.2 m ahead, its mounting surface turned 180 - ``turn_deg``
    degrees towards the camera, moved ``shift`` along its bar."""
    a = np.radians(turn_deg)
    T = np.eye(4)
    T[:3, :3] = [[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]]
    T[:3, 3] = (0.05 + shift, -0.02, 1.2)
    return T


def _render(T: np.ndarray, mounted: bool = True):
    objs = [SceneObject.target(1, "handrail", PARAMS, T, lod=2)]
    if mounted:  # a 2 x 2 m plate under the rail, its top face the rail's z = 0
        plate = trimesh.creation.box(extents=(2.0, 2.0, 0.01))
        plate.apply_translation((0.0, 0.0, -0.005))
        objs.append(SceneObject.from_mesh(201, "structure", "plate", plate, T))
    return render_frame(Scene.from_objects(objs, EYE, effects=None, stars=False), S.RIG, 0)


def _fit(T: np.ndarray, keep: tuple[str, ...], mounted: bool = True, ring: bool = True,
         depth_for: tuple[str, ...] | None = None, cfg: FitConfig | None = None):
    """fit_object on the rendered rail seen with only the keypoints ``keep`` (with
    depth, or only those in ``depth_for`` and the others as rays), exact depth, a clean
    mask."""
    fr = _render(T, mounted)
    det = S.detection_seeing(fr, keep)
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth)
    if depth_for is not None:
        valid = lifted.valid & np.isin(NAMES, depth_for)
        lifted = type(lifted)(np.where(valid[:, None], lifted.points_cam, np.nan), valid,
                              np.where(valid, lifted.weight, 0.0), lifted.rays,
                              lifted.presence)
    refined = refine_mask(det, depth, lifted)
    support, open_share = ring_support(det.mask, depth.points_cam, fr.left_rgb, depth.source)
    if not ring:  # a mounted rail whose surface is not found
        support, open_share = np.zeros((0, 3)), 0.0
    return fit_object(det, lifted, refined, EYE, cfg or FitConfig(), support=support,
                      open_share=open_share, depth=depth, K=S.RIG.K_left,
                      dist=S.RIG.dist_left, image=fr.left_rgb)


def _errors(est, T: np.ndarray) -> tuple[float, float]:
    rot = S.rotation_error_deg("handrail", est.T_cam_obj[:3, :3], T[:3, :3])
    return rot, float(np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3]))


def test_a_rail_seen_whole_with_its_grip_is_placed_and_measured():
    T = _pose()
    est = _fit(T, ("grip",))
    assert not isinstance(est, Skip), est
    assert est.extra["outline"] and est.extra["open_sides"] == []
    assert "A" not in est.extra.get("unmeasured", ())
    rot, trans = _errors(est, T)
    assert rot < 3.0 and trans < 0.02, (rot, trans)
    assert abs(est.params["A"] - PARAMS["A"]) < 0.03
    assert abs(est.params["S"] - PARAMS["S"]) < 0.01


def test_a_rail_cut_by_the_border_keeps_its_seen_end_and_bounds_its_length():
    T = _pose(shift=-0.6)  # its -x end out of view on the left
    est = _fit(T, ("end_b",))
    assert not isinstance(est, Skip), est
    assert len(est.extra["open_sides"]) == 1 and est.extra["unmeasured"] == ("A",)
    assert est.params["A"] < PARAMS["A"] - 0.1
    assert _errors(est, T)[0] < 3.0
    # the end seen is where it is (either way round: the rail's half turn is a symmetry)
    R, t = est.T_cam_obj[:3, :3], est.T_cam_obj[:3, 3]
    true_end = T[:3, 3] + T[:3, 0] * (PARAMS["A"] / 2 + OVER)
    ends = [t + sign * R[:, 0] * (est.params["A"] / 2 + OVER) for sign in (-1, 1)]
    assert min(np.linalg.norm(e - true_end) for e in ends) < 0.02


def test_a_rail_with_no_surface_is_turned_by_its_foot_and_skipped_without_one():
    T = _pose(turn_deg=80.0)  # seen from below its bar: its feet in view
    est = _fit(T, ("foot_b",), mounted=False)
    assert not isinstance(est, Skip), est
    assert est.extra["foot_height"]  # turned, and its height measured, by its foot
    rot, trans = _errors(est, T)
    assert rot < 3.0 and trans < 0.02, (rot, trans)
    assert abs(est.params["S"] - PARAMS["S"]) < 0.01
    est = _fit(T, ("foot_b",), mounted=False, ring=False)  # mounted, no surface found
    assert not isinstance(est, Skip) and est.extra["foot_height"], est
    est = _fit(_pose(turn_deg=100.0), ("grip",), mounted=False)  # feet hidden
    assert isinstance(est, Skip) and "in open space, and no foot seen" in est.reason


def test_with_no_keypoint_the_end_seen_places_the_rail():
    T = _pose(shift=-0.6)
    est = _fit(T, ())
    assert not isinstance(est, Skip), est
    assert len(est.extra["open_sides"]) == 1 and est.extra["keypoints_used"] == 0
    R, t = est.T_cam_obj[:3, :3], est.T_cam_obj[:3, 3]
    true_end = T[:3, 3] + T[:3, 0] * (PARAMS["A"] / 2 + OVER)
    ends = [t + sign * R[:, 0] * (est.params["A"] / 2 + OVER) for sign in (-1, 1)]
    assert min(np.linalg.norm(e - true_end) for e in ends) < 0.02


def test_with_stereo_one_keypoint_with_depth_and_a_ray_go_to_the_bar_fit():
    """A ray makes up the cloud-only fit's 2 keypoints seen, but with stereo depth that
    fit is unreliable (FitConfig.bar_min_depth_stereo); with a sensor's it is kept."""
    T = _pose()
    stereo = FitConfig().for_depth("stereo")
    assert stereo.bar_min_depth == 2 and FitConfig().for_depth("sensor").bar_min_depth == 0
    est = _fit(T, ("end_b", "grip"), depth_for=("end_b",),
               cfg=FitConfig(bar_min_depth=2))
    assert not isinstance(est, Skip) and est.extra.get("outline"), est
    assert est.extra["rays_used"] == 1
    rot, trans = _errors(est, T)
    assert rot < 3.0 and trans < 0.02, (rot, trans)
    est = _fit(T, ("end_b", "grip"), depth_for=("end_b",))
    assert not isinstance(est, Skip) and est.extra.get("cloud_only"), est


def _bar(lo: float, hi: float, closed=(True, True)) -> Bar:
    return Bar(np.array([0.0, 0.0, 1.5]), np.array([1.0, 0.0, 0.0]),
               np.array([0.0, 0.0, -1.0]), lo, hi, np.array(closed))


def _kp(**at) -> np.ndarray:
    return np.array([at.get(n, np.nan) for n in NAMES])


def test_both_ends_seen_measure_the_length_and_the_centre():
    out = place_bar("handrail", _bar(-0.2, 0.43), _kp())
    assert out.params["A"] == pytest.approx(0.6) and out.open_sides == ()
    assert out.centre @ out.x == pytest.approx(0.115)


def test_an_end_keypoint_near_an_open_end_closes_it():
    out = place_bar("handrail", _bar(-0.3, 0.2, (True, False)), _kp(foot_b=0.25))
    assert out.open_sides == () and out.params["A"] == pytest.approx(0.535)


def test_an_end_keypoint_at_the_closed_end_leaves_the_other_open():
    out = place_bar("handrail", _bar(-0.3, 0.2, (False, True)), _kp(foot_b=0.185))
    assert out.unmeasured == ("A",) and len(out.open_sides) == 1
    # the closed end stays at 0.2, the length at least what was seen
    assert out.params["A"] == pytest.approx(0.47)
    assert (out.centre + out.x * (out.params["A"] / 2 + OVER))[0] == pytest.approx(0.2)


def test_the_grip_with_one_end_seen_mirrors_it():
    out = place_bar("handrail", _bar(-0.1, 0.3, (False, True)), _kp(grip=0.0))
    assert out.open_sides == () and out.params["A"] == pytest.approx(0.57)
    out = place_bar("handrail", _bar(-0.1, 0.3, (False, False)), _kp(grip=0.0))
    assert set(out.open_sides) == {"-x", "+x"} and out.centre[0] == pytest.approx(0.0)


def test_inconsistent_or_uncatalogued_bars_are_refused():
    assert "lie off" in place_bar("handrail", _bar(-0.3, 0.3), _kp(foot_a=0.0))
    assert "longer" in place_bar("handrail", _bar(-0.6, 0.6), _kp())
    assert "shorter" in place_bar("handrail", _bar(-0.1, 0.1), _kp())
    assert "neither end" in place_bar("handrail", _bar(-0.3, 0.3, (False, False)), _kp())


def test_the_map_keeps_a_rails_seen_end_when_its_length_grows():
    assert lower_bounds("handrail", ("+x",)) == {"A"}
    assert lower_bounds("grapple_fixture", ("+x",)) == frozenset()  # a class with no sides
    T = keep_seen_sides("handrail", EYE, {"A": 0.4, "S": 0.08}, {"A": 0.6, "S": 0.08}, ("-x",))
    assert T[0, 3] == pytest.approx(-0.1)  # the +x end stays at 0.2 + the overhang
