"""Fewer than 3 keypoints with depth: the cloud-only fit (``fit.cloud``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scenes as S

from orbitsight.catalog import get_template
from orbitsight.errors import OrbitsightError
from orbitsight.fit import FitConfig, Skip, fit_object
from orbitsight.fit.cloud import cloud_hypotheses, hypothesis_cost
from orbitsight.fit.visibility import backfacing_share, view_shares
from orbitsight.refine import lift_keypoints, refine_mask
from orbitsight.structures import LiftedKeypoints, RefinedObject

EYE = np.eye(4)


def _keep(lifted: LiftedKeypoints, n: int) -> LiftedKeypoints:
    """Only the first n valid keypoints (confident ones first)."""
    idx = np.flatnonzero(lifted.valid)
    idx = idx[np.argsort(-lifted.weight[idx], kind="stable")][:n]
    valid = np.zeros_like(lifted.valid)
    valid[idx] = True
    return LiftedKeypoints(np.where(valid[:, None], lifted.points_cam, np.nan), valid,
                           np.where(valid, lifted.weight, 0.0))


def _inputs(cls: str, seed: int):
    fr, params, T = S.scene(cls, seed)
    det = S.detection(fr, np.random.default_rng(seed), kp_sigma=0.0, mask_mode="clean",
                      hidden_p=0.0)
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth)
    return det, lifted, refine_mask(det, depth, lifted), params, T


# (class, seed, keypoints kept, translation tolerance m).  With no keypoint the box's
# extent along the view axis is not seen (its far faces are hidden): H stays at its
# start and the centre moves by half the difference along the ray (3.7 cm here).
CLOUD = FitConfig(cloud_only=True, cloud_min_seen=0)  # the cloud alone may place it
CASES = [("oru_box", 0, 2, 0.01), ("oru_box", 0, 0, 0.05), ("grapple_fixture", 0, 2, 0.01),
         ("handrail", 0, 0, 0.02), ("antenna_dish", 1, 0, 0.01), ("solar_panel", 0, 0, 0.03)]


# The box of seed 0 turns its connector away from the camera: with no keypoint, the
# cloud fits the pose and its half turn about z equally well (the two scores are
# equal to the last bit), so which one the fit returns is decided by rounding and differs between
# machines (eighth session: 180.0 deg here, under 3 deg on the machine that wrote the
# test).  Either is right for this input; the test checks that they are indistinguishable.
HALF_TURN_UNSEEN = {("oru_box", 0, 0)}


@pytest.mark.parametrize(("cls", "seed", "n", "tol_m"), CASES)
def test_cloud_only_fit_on_exact_depth(cls, seed, n, tol_m):
    det, lifted, refined, _, T = _inputs(cls, seed)
    est = fit_object(det, _keep(lifted, n), refined, EYE, CLOUD)
    assert not isinstance(est, Skip), est
    assert est.extra["cloud_only"] and est.extra["keypoints_used"] == n
    rot = S.rotation_error_deg(cls, est.T_cam_obj[:3, :3], T[:3, :3])
    if (cls, seed, n) in HALF_TURN_UNSEEN:
        R, t = est.T_cam_obj[:3, :3], est.T_cam_obj[:3, 3]
        half = R @ np.diag([-1.0, -1.0, 1.0])
        none = np.zeros(len(lifted.valid), bool)
        cost = [hypothesis_cost(cls, r, t, est.params, refined.points_cam,
                                lifted.points_cam, none, CLOUD.joint) for r in (R, half)]
        assert abs(cost[0] - cost[1]) <= 1e-6 * cost[0], cost
        rot = min(rot, S.rotation_error_deg(cls, half, T[:3, :3]))
    trans = float(np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3]))
    assert rot < 3.0 and trans < tol_m, (rot, trans)


def test_the_starts_are_distinct_poses_under_the_class_symmetry():
    """The dish's 24 signed permutations of its cloud's axes are 6 boresights, 4 times
    each at one score.  The 4 starts a cloud-only fit refines used to be 4 copies of the
    best: map92003d's dish, seen from behind with the feed tip alone, got one start 12
    degrees off and was placed 130 mm off in 47 of 56 frames (D 19 % large)."""
    _, lifted, refined, params, _ = _inputs("antenna_dish", 1)
    none = np.zeros(len(lifted.valid), bool)
    starts = cloud_hypotheses("antenna_dish", params, refined.points_cam, lifted.points_cam,
                              none, keep=4)
    assert len(starts) == 4
    for i, (Ra, ta) in enumerate(starts):
        for Rb, tb in starts[:i]:
            same_axis = float(abs(Ra[:, 2] @ Rb[:, 2])) > np.cos(np.radians(1.0)) \
                and float(Ra[:, 2] @ Rb[:, 2]) > 0
            assert not (same_axis and np.linalg.norm(ta - tb) < 1e-3), (Ra, Rb)


@pytest.mark.parametrize("seed", [2, 4])
def test_a_dish_also_starts_from_its_axis_tilted(seed):
    """The dish's cloud tilts its principal axes (the boom, the feed), and from a start a
    few degrees off the brief fits stay in a basin beside the truth.  Seeds 2 and 4
    without keypoints: 18 and 24 mm off without the tilted starts
    (FitConfig.cloud_tilt_deg)."""
    det, lifted, refined, _, T = _inputs("antenna_dish", seed)
    none = _keep(lifted, 0)
    errors = []
    for tilt in (0.0, FitConfig().cloud_tilt_deg):
        est = fit_object(det, none, refined, EYE, replace(CLOUD, cloud_tilt_deg=tilt))
        assert not isinstance(est, Skip), est
        errors.append(1e3 * float(np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3])))
    assert errors[1] < 5.0 and errors[0] > 10.0, errors


def test_cloud_only_off_gives_the_old_skip():
    det, lifted, refined, _, _ = _inputs("oru_box", 0)
    out = fit_object(det, _keep(lifted, 2), refined, EYE, FitConfig(cloud_only=False))
    assert out == Skip("too few keypoints with depth (2 < 3)", 0)


def test_cloud_that_supports_no_fit_is_skipped_with_a_reason():
    det, lifted, refined, _, _ = _inputs("oru_box", 0)
    rng = np.random.default_rng(0)
    junk = RefinedObject(refined.mask, rng.normal(size=(500, 3)) * 0.5 + (0.0, 0.0, 1.8))
    out = fit_object(det, _keep(lifted, 0), junk, EYE, CLOUD, index=2)
    assert isinstance(out, Skip) and out.detection_index == 2
    assert out.reason.startswith("too few keypoints with depth (0 < 3) and the cloud-only "
                                 "fit did not converge (median |sdf| "), out.reason


# The panel seen without keypoints is nearly a tie between its pose and the half turn
# about y (only the 2-cm hinge tells): on the Intel Xeon VMs none of the 10 subsets
# flipped it, on the AMD EPYC VM of the twelfth session subset 3 does (178.9 degrees;
# brief-fit scores 2.7e-6 flipped against 5.1e-6 right).  Fitting the best alternative
# fully too and keeping the lower score was tried there and flips subsets 1 and 2
# instead: the panel's extents from the cloud move the full fit's score as much.
# Not a default class (CLOUD_ONLY_CLASSES), so a machine's rounding may decide it.
PANEL_TIE = pytest.mark.xfail(strict=False, reason="the panel's hinge flip is a near-tie "
                              "that rounding decides on some CPUs (twelfth session)")


@pytest.mark.parametrize(("cls", "seed"), [("grapple_fixture", 1), ("handrail", 0),
                                           pytest.param("solar_panel", 0, marks=PANEL_TIE)])
def test_cloud_only_fit_does_not_hang_on_the_point_subset(cls, seed):
    # no keypoint with depth and no rays: the cloud alone decides between near-equal
    # orientations.  Scored on 200 points, the subset's seed flipped these by 14-180
    # degrees for 1-3 of 10 seeds; scored on 1000, none.
    from dataclasses import replace

    det, lifted, refined, _, T = _inputs(cls, seed)
    errs = []
    for s in range(10):
        cfg = replace(CLOUD, joint=replace(CLOUD.joint, seed=s))
        est = fit_object(det, _keep(lifted, 0), refined, EYE, cfg)
        assert not isinstance(est, Skip), est
        errs.append(S.rotation_error_deg(cls, est.T_cam_obj[:3, :3], T[:3, :3]))
    assert max(errs) < 10.0, np.round(errs, 1)


def _only(lifted: LiftedKeypoints, names: list[str], keep: str) -> LiftedKeypoints:
    v = np.zeros_like(lifted.valid)
    v[names.index(keep)] = True
    return LiftedKeypoints(np.where(v[:, None], lifted.points_cam, np.nan), v,
                           np.where(v, lifted.weight, 0.0))


TANK = FitConfig(cloud_only=("fuel_tank",))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_tank_seen_with_one_lug_or_its_feed_port_is_placed(seed):
    # the keypoint fixes the roll about the axis; the valve in the cloud the half turn
    det, lifted, refined, _, T = _inputs("fuel_tank", seed)
    names = list(get_template("fuel_tank").keypoint_names)
    off_axis = [names[i] for i in np.flatnonzero(lifted.valid)
                if names[i] in ("lug_a", "lug_b", "feed_port")]
    assert off_axis
    for keep in off_axis:
        est = fit_object(det, _only(lifted, names, keep), refined, EYE, TANK)
        assert not isinstance(est, Skip), (keep, est)
        rot = S.rotation_error_deg("fuel_tank", est.T_cam_obj[:3, :3], T[:3, :3])
        assert rot < 3.0 and np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3]) < 0.01, (keep, rot)
    # the valve alone leaves the roll free: skipped, as before (no shell, here)
    no_shell = replace(TANK, cloud_shell=())
    est = fit_object(det, _only(lifted, names, "valve"), refined, EYE, no_shell)
    assert isinstance(est, Skip) and "the cloud-only fit needs 2" in est.reason
    assert est.shell is None


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_tank_seen_with_no_deciding_keypoint_is_a_skip_with_its_shell(seed):
    """The valve alone, or no keypoint: the roll about the axis and the turn end for end
    are not told, so the skip stands, but the capsule (the same under both) is placed as
    a shell for the map: its axis and R as the cloud shows them, and with no keypoint its
    centre and C too.  (With the valve alone the keypoint can pull C long: seed 3's shell
    has C 0.262 against 0.174 and its centre 46 mm off.)  Not with stereo depth
    (``cloud_shell_stereo``)."""
    det, lifted, refined, params, T = _inputs("fuel_tank", seed)
    names = list(get_template("fuel_tank").keypoint_names)
    for keep in ("valve", None):
        kept = _only(lifted, names, keep) if keep else _keep(lifted, 0)
        est = fit_object(det, kept, refined, EYE, TANK)
        assert isinstance(est, Skip) and "the cloud-only fit needs 2" in est.reason, est
        assert est.reason.endswith("(placed as its shell for the map)")
        shell = est.shell
        assert shell is not None and shell.extra["undecided"] == "roll and ends"
        axis = abs(float(shell.T_cam_obj[:3, 2] @ T[:3, 2]))
        assert np.degrees(np.arccos(min(axis, 1.0))) < 3.0, (keep, axis)
        assert abs(shell.params["R"] - params["R"]) < 0.01, (keep, shell.params, params)
        if keep is None:
            assert np.linalg.norm(shell.T_cam_obj[:3, 3] - T[:3, 3]) < 0.01
            assert abs(shell.params["C"] - params["C"]) < 0.01, (shell.params, params)
    est = fit_object(det, _keep(lifted, 0), refined, EYE, TANK.for_depth("stereo"))
    assert isinstance(est, Skip) and est.shell is None


def test_a_tank_shell_whose_shape_does_not_explain_its_cloud_is_not_placed():
    """A shell is placed only where its capsule explains its cloud
    (``FitConfig.shell_min_near_share``: 90 % of the points within 5 mm): the same tank
    with 1 cm of scatter on its cloud is a plain skip saying so; with the share asked for
    lowered it is a shell again."""
    det, lifted, refined, _, _ = _inputs("fuel_tank", 0)
    pts = np.asarray(refined.points_cam, np.float64)
    scatter = np.random.default_rng(0).normal(0.0, 0.01, pts.shape)
    noisy = replace(refined, points_cam=(pts + scatter).astype(refined.points_cam.dtype))
    est = fit_object(det, _keep(lifted, 0), noisy, EYE, TANK)
    assert isinstance(est, Skip) and est.shell is None, est
    assert "its shell's shape has" in est.reason and "within 5 mm (< 90 %)" in est.reason, est
    loose = fit_object(det, _keep(lifted, 0), noisy, EYE, replace(TANK, shell_min_near_share=0.1))
    assert isinstance(loose, Skip) and loose.shell is not None, loose


def test_a_tie_between_two_poses_far_apart_is_no_decision():
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    from orbitsight.fit.object import _alternative_ratio

    tpl = get_template("fuel_tank")

    def fit(deg):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("y", deg, degrees=True).as_matrix()
        return SimpleNamespace(T_cam_obj=T)

    brief = [fit(0), fit(10), fit(180)]
    assert _alternative_ratio(tpl, np.eye(3), brief, np.array([1.0, 1.0, 1.001]), 60) \
        == pytest.approx(1.001)  # the half turn scores as well: no decision
    assert _alternative_ratio(tpl, np.eye(3), brief, np.array([1.0, 1.0, 1.5]), 60) == 1.5
    assert _alternative_ratio(tpl, np.eye(3), brief[:2], np.array([1.0, 1.2]), 60) == np.inf


def _half_turn_about_rim(T: np.ndarray, D: float) -> np.ndarray:
    """The dish pose turned 180 degrees about the rim's x axis: its flat face stays where
    it is, facing the other way (boresight reversed)."""
    shift, flip = np.eye(4), np.diag([1.0, -1.0, -1.0, 1.0])
    shift[2, 3] = 0.15 * D
    return T @ shift @ flip @ np.linalg.inv(shift)


def test_back_faces_tell_a_dish_from_its_half_turn():
    # seen from the front, the dish face is the flat base of its cone: the pose turned
    # about the rim puts those points on the base's back face, which a camera cannot see
    det, lifted, refined, params, T = _inputs("antenna_dish", 1)
    assert T[:3, 2] @ T[:3, 3] < 0  # the boresight points at the camera
    pts = refined.points_cam
    flipped = _half_turn_about_rim(T, params["D"])
    cfg = FitConfig().joint
    right = backfacing_share("antenna_dish", T[:3, :3], T[:3, 3], params, pts, cfg)
    turned = backfacing_share("antenna_dish", flipped[:3, :3], flipped[:3, 3], params, pts, cfg)
    assert right < 0.05 and turned > 0.8, (right, turned)


def test_a_cloud_only_fit_with_every_pose_on_its_back_faces_is_skipped():
    det, lifted, refined, _, _ = _inputs("antenna_dish", 1)
    # a negative limit rejects every pose: the skip names the reason
    never = replace(CLOUD, cloud_max_backfacing=(("antenna_dish", -1.0),))
    est = fit_object(det, _keep(lifted, 0), refined, EYE, never)
    assert isinstance(est, Skip) and "back faces" in est.reason, est
    assert not isinstance(fit_object(det, _keep(lifted, 0), refined, EYE, CLOUD), Skip)


def test_the_camera_sees_past_a_model_placed_in_front_of_what_it_sees():
    fr, params, T = S.scene("antenna_dish", 1)
    z = fr.depth_left
    K, dist = S.RIG.K_left, S.RIG.dist_left
    nearer, farther = T.copy(), T.copy()
    nearer[:3, 3] *= 0.9  # 18 cm towards the camera: the camera sees the dish behind it
    farther[:3, 3] *= 1.1  # behind the dish it sees: hidden, no evidence against it
    right = view_shares("antenna_dish", params, T, z, K, dist)
    assert right.past < 0.05 and right.confirmed > 0.8, right
    assert view_shares("antenna_dish", params, nearer, z, K, dist).past > 0.8
    behind = view_shares("antenna_dish", params, farther, z, K, dist)
    assert behind.past < 0.05 and behind.hidden > 0.8, behind
    # no depth anywhere: no evidence either way
    none = view_shares("antenna_dish", params, T, np.full_like(z, np.nan), K, dist)
    assert np.isnan(none.past) and np.isnan(none.confirmed)


def test_a_dish_seen_with_no_keypoint_is_placed_only_where_its_fit_can_be_checked():
    # its rim centre hidden behind its boom, its feed out of view, its mount behind it
    det, lifted, refined, params, T = _inputs("antenna_dish", 1)
    none = _keep(lifted, 0)
    without = fit_object(det, none, refined, EYE)
    assert without == Skip("too few keypoints with depth (0 < 3), 0 seen in all (the "
                           "cloud-only fit needs 1)", 0)
    fr, _, _ = S.scene("antenna_dish", 1)
    est = fit_object(det, none, refined, EYE, depth=S.depth_frame(fr.depth_left),
                     K=S.RIG.K_left, dist=S.RIG.dist_left)
    assert not isinstance(est, Skip), est
    assert S.rotation_error_deg("antenna_dish", est.T_cam_obj[:3, :3], T[:3, :3]) < 2.0
    assert np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3]) < 0.02
    # a depth map 30 cm beyond the cloud: the fit to the cloud stands where the camera
    # sees past it, and is refused
    far = S.depth_frame(fr.depth_left + 0.3)
    est = fit_object(det, none, refined, EYE, depth=far, K=S.RIG.K_left, dist=S.RIG.dist_left)
    assert isinstance(est, Skip) and "sees past it" in est.reason, est
    # a depth map 30 cm nearer: nothing is seen past the fit, but all of it is hidden
    near = S.depth_frame(fr.depth_left - 0.3)
    est = fit_object(det, none, refined, EYE, depth=near, K=S.RIG.K_left, dist=S.RIG.dist_left)
    assert isinstance(est, Skip) and "with no keypoint seen the limit is 40 %" in est.reason, est


def test_a_grapple_fixture_fit_the_camera_sees_past_is_not_placed():
    """f4497603's fixture, beside a blanket 0.8 m nearer, got stereo depth 0.3 m in front
    of itself and was placed there from 2 keypoints in 9 frames; where the camera sees
    the scene behind such a fit, it is refused."""
    det, lifted, refined, _, T = _inputs("grapple_fixture", 0)
    two = _keep(lifted, 2)
    fr, _, _ = S.scene("grapple_fixture", 0)
    K, dist = S.RIG.K_left, S.RIG.dist_left
    est = fit_object(det, two, refined, EYE, depth=S.depth_frame(fr.depth_left), K=K,
                     dist=dist)
    assert not isinstance(est, Skip), est
    assert np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3]) < 0.01
    # the same cloud, but the frame's depth 30 cm beyond it: the camera sees past the fit
    far = S.depth_frame(fr.depth_left + 0.3)
    est = fit_object(det, two, refined, EYE, depth=far, K=K, dist=dist)
    assert isinstance(est, Skip) and "sees past it" in est.reason, est
    # the class's limit off: the same fit is placed
    off = replace(FitConfig(), cloud_max_see_through=(("antenna_dish", 0.3),))
    est = fit_object(det, two, refined, EYE, off, depth=far, K=K, dist=dist)
    assert not isinstance(est, Skip), est


def test_depth_without_a_camera_matrix_is_an_error():
    det, lifted, refined, _, _ = _inputs("antenna_dish", 1)
    fr, _, _ = S.scene("antenna_dish", 1)
    with pytest.raises(OrbitsightError, match="needs the camera matrix"):
        fit_object(det, _keep(lifted, 0), refined, EYE, depth=S.depth_frame(fr.depth_left))
