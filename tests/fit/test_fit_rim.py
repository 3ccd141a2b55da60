"""An antenna dish with little depth on its face, placed from its rim (``fit.rim``)."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
import scenes as S
from scipy.spatial.transform import Rotation

from orbitsight.fit import FitConfig, Skip, fit_object
from orbitsight.fit.rim import (
    RimConfig,
    circle_poses,
    ellipse_conic,
    fit_ellipse,
    measure_rim,
    rim_candidates,
)
from orbitsight.refine import lift_keypoints, refine_mask

EYE = np.eye(4)
PARAMS = {"D": 0.7, "F": 0.4}


def _pose(tilt_deg: float, back: bool = False, shift=(0.05, -0.03), z: float = 1.6):
    """T_cam_obj of a dish ``z`` ahead, its boresight towards the camera (its back with
    ``back``) tilted by ``tilt_deg`` about an oblique axis."""
    R_face = np.diag([1.0, 1.0, 1.0]) if back else np.diag([1.0, -1.0, -1.0])
    axis = np.array([0.6, 0.8, 0.0])
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(axis * np.radians(tilt_deg)).as_matrix() @ R_face
    T[:3, 3] = (*shift, z)
    return T


def _fit(T: np.ndarray, keep: tuple[str, ...], keep_depth: float = 0.06, seed: int = 0,
         cfg: FitConfig | None = None):
    """fit_object on the rendered dish seen with the keypoints ``keep`` as rays, depth on
    a random ``keep_depth`` of the pixels (stereo's share on a white face)."""
    fr = S.render("antenna_dish", PARAMS, T)
    det = S.detection_seeing(fr, keep)
    depth = S.depth_frame(fr.depth_left, np.random.default_rng(seed), holes=1 - keep_depth)
    lifted = lift_keypoints(det, depth, K=S.RIG.K_left, dist=S.RIG.dist_left)
    lifted = type(lifted)(np.full_like(lifted.points_cam, np.nan),
                          np.zeros_like(lifted.valid), np.zeros_like(lifted.weight),
                          lifted.rays, lifted.presence)
    refined = refine_mask(det, depth, lifted)
    return fit_object(det, lifted, refined, EYE, cfg or FitConfig(), depth=depth,
                      K=S.RIG.K_left, dist=S.RIG.dist_left, image=fr.left_rgb)


def _errors(est, T: np.ndarray) -> tuple[float, float]:
    rot = S.rotation_error_deg("antenna_dish", est.T_cam_obj[:3, :3], T[:3, :3])
    return rot, float(np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3]))


def _circle_image(n, c, r, f=500.0):
    e1 = np.cross(n, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    P = c + r * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2)
    return f * P[:, :2] / P[:, 2:]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_circle_poses_recovers_the_circle_an_ellipse_is_the_image_of(seed):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    c = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(1.0, 2.0)])
    n = -n if n @ c > 0 else n
    box = cv2.fitEllipseDirect(_circle_image(n, c, 0.35).astype(np.float32))
    S_ = np.diag([500.0, 500.0, 1.0])
    sols = circle_poses(S_ @ ellipse_conic(box) @ S_)
    assert len(sols) == 2
    assert all(nn @ cc < 0 for nn, cc in sols)  # normals towards the camera
    errs = [(np.degrees(np.arccos(np.clip(nn @ n, -1, 1))), np.linalg.norm(0.35 * cc - c))
            for nn, cc in sols]
    assert min(errs) < (0.05, 1e-3), errs


def test_circle_poses_refuses_a_conic_that_is_not_a_circle_s_image():
    assert circle_poses(np.diag([1.0, 1.0, 1.0])) == []  # no real point
    assert circle_poses(np.diag([1.0, -1.0, -1.0])) == []  # a hyperbola's sign pattern


def test_fit_ellipse_ignores_what_sticks_out_of_the_rim():
    n, c = np.array([0.3, -0.2, -0.93]), np.array([0.1, 0.0, 1.5])
    rim = _circle_image(n / np.linalg.norm(n), c, 0.35)
    boom = np.linspace(rim.mean(axis=0), rim.mean(axis=0) + (160.0, 40.0), 120)
    box, inl = fit_ellipse(np.concatenate([rim, boom]), RimConfig())
    assert inl[:400].mean() > 0.95 and inl[400:].mean() < 0.2
    truth = cv2.fitEllipseDirect(rim.astype(np.float32))
    assert np.allclose(box[0], truth[0], atol=0.5) and np.allclose(box[1], truth[1], atol=1.0)


@pytest.mark.parametrize(("tilt", "back", "keep"), [
    (35.0, False, ("feed_tip",)),
    (50.0, False, ("rim_center", "feed_tip")),
    (40.0, True, ("mount_base",)),
    (30.0, True, ()),
])
def test_a_dish_with_little_depth_is_placed_from_its_rim(tilt, back, keep):
    T = _pose(tilt, back)
    est = _fit(T, keep)
    assert not isinstance(est, Skip), est
    assert est.extra.get("rim"), est.extra
    rot, trans = _errors(est, T)
    assert rot < 2.0 and trans < 0.02, (rot, trans)
    assert abs(est.params["D"] - PARAMS["D"]) / PARAMS["D"] < 0.03, est.params
    if "feed_tip" in keep:  # the feed keypoint measures the boom
        assert "F" not in est.extra["unmeasured"]
        assert abs(est.params["F"] - PARAMS["F"]) < 0.02, est.params
    else:
        assert est.extra["unmeasured"] == ("F",)


@pytest.mark.parametrize("tilt, keep_depth", [(20.0, 0.06), (40.0, 0.4)])
def test_the_depth_tells_a_dish_s_face_from_its_back_where_the_scores_do_not(tilt, keep_depth):
    # seen from the front with no keypoint: the face is the flat base of a cone, and
    # the dish turned 180 degrees about its rim fits the points on it as well
    T = _pose(tilt)
    blind = FitConfig(rim=RimConfig(view_decisive_m=float("inf")))
    skip = _fit(T, (), keep_depth=keep_depth, cfg=blind)
    assert isinstance(skip, Skip) and "two boresights fit about as well" in skip.reason, skip
    assert "nor does the depth" in skip.reason
    est = _fit(T, (), keep_depth=keep_depth)
    assert not isinstance(est, Skip), est
    assert est.extra["rim_view_margin_m"] > RimConfig().view_decisive_m
    rot, trans = _errors(est, T)
    assert rot < 2.0 and trans < 0.02, (rot, trans)


@pytest.mark.parametrize(("tilt", "back"), [(35.0, False), (50.0, False), (20.0, False)])
def test_no_boresight_puts_the_seen_feed_behind_the_dish(tilt, back):
    # each circle's normal gives two boresights, the face towards the camera and away;
    # the one turned about the rim puts the boom the feed keypoint's ray meets on the
    # wrong side of the dish (f3096201's dish 1 was placed so in 4 of 13 stereo frames)
    T = _pose(tilt, back)
    fr = S.render("antenna_dish", PARAMS, T)
    det = S.detection_seeing(fr, ("feed_tip",))
    depth = S.depth_frame(fr.depth_left, np.random.default_rng(0), holes=0.94)
    lifted = lift_keypoints(det, depth, K=S.RIG.K_left, dist=S.RIG.dist_left)
    refined = refine_mask(det, depth, lifted)
    rim = measure_rim(refined.mask, refined.points_cam, S.RIG.K_left, S.RIG.dist_left,
                      depth.depth)
    assert not isinstance(rim, str), rim
    rays = np.asarray(lifted.rays, np.float64)
    seen = np.all(np.isfinite(rays), axis=1)
    rays[seen] /= np.linalg.norm(rays[seen], axis=1, keepdims=True)
    none = np.zeros(len(seen), bool)
    args = ("antenna_dish", rim, refined.points_cam, np.full_like(rays, np.nan), none, rays,
            seen)
    assert seen.tolist() == [False, True, False]
    truth = T[:3, 2]
    everything = rim_candidates(*args, cfg=RimConfig(feed_slack_m=np.inf))
    assert any(b @ truth < -0.99 for _, b, _ in everything)  # the turned one is there
    kept = rim_candidates(*args)
    assert len(kept) < len(everything)
    assert all(b @ truth > -0.99 for _, b, _ in kept), [b @ truth for _, b, _ in kept]
    best = kept[0][1]
    assert np.degrees(np.arccos(np.clip(best @ truth, -1, 1))) < 2.0


def test_without_the_rim_fit_such_a_dish_is_skipped_for_want_of_depth():
    cfg = FitConfig(rim=RimConfig(classes=()))
    est = _fit(_pose(35.0), ("feed_tip",), cfg=cfg)
    assert isinstance(est, Skip) and "depth on" in est.reason and "needs 50 %" in est.reason


def test_a_dish_half_cut_by_the_image_border_is_placed_from_the_rim_it_shows():
    T = _pose(35.0, shift=(0.72, -0.03), z=1.3)
    est = _fit(T, ("feed_tip",))
    assert not isinstance(est, Skip), est
    assert 0.35 <= est.extra["rim_coverage"] <= 0.6
    rot, trans = _errors(est, T)
    assert rot < 2.0 and trans < 0.02, (rot, trans)


def test_a_dish_mostly_out_of_view_is_skipped_with_the_share_of_its_rim_seen():
    est = _fit(_pose(35.0, shift=(1.05, -0.03), z=1.3), ("feed_tip",))
    assert isinstance(est, Skip), est.extra
    assert "the rim fit" in est.reason and "of its length (< 35 %)" in est.reason, est.reason


def test_a_dish_seen_edge_on_is_skipped():
    est = _fit(_pose(86.0), ("feed_tip",))
    assert isinstance(est, Skip)
    assert "the rim fit" in est.reason, est.reason


def test_a_dish_whose_cloud_only_fits_are_all_refused_is_placed_from_its_rim():
    T = _pose(35.0)
    never = FitConfig(cloud_max_backfacing=(("antenna_dish", -1.0),))  # refuses every fit
    est = _fit(T, ("feed_tip",), keep_depth=1.0, cfg=never)
    assert not isinstance(est, Skip), est
    assert est.extra.get("rim") and not est.extra.get("cloud_only")
    rot, trans = _errors(est, T)
    assert rot < 2.0 and trans < 0.02, (rot, trans)
    off = _fit(T, ("feed_tip",), keep_depth=1.0,
               cfg=replace(never, rim_after_refused=False))
    assert isinstance(off, Skip) and "back faces" in off.reason, off


@pytest.mark.parametrize(("back", "keep", "guessed"), [
    (True, ("mount_base", "rim_center"), True),  # the feed behind the dish
    (False, ("rim_center", "mount_base"), False),  # no feed keypoint, but its points
    (False, ("feed_tip", "rim_center"), False),
])
def test_a_dish_fit_names_f_unmeasured_when_nothing_saw_its_feed(back, keep, guessed):
    T = _pose(35.0, back)
    fr = S.render("antenna_dish", PARAMS, T)
    det = S.detection_seeing(fr, keep)
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth, K=S.RIG.K_left, dist=S.RIG.dist_left)
    est = fit_object(det, lifted, refine_mask(det, depth, lifted), EYE, depth=depth,
                     K=S.RIG.K_left, dist=S.RIG.dist_left)
    assert not isinstance(est, Skip), est
    assert not est.extra.get("rim")
    assert ("F" in est.extra.get("unmeasured", ())) == guessed, est.extra


def test_a_dish_whose_boom_runs_out_of_view_names_f_unmeasured():
    # the dish near the top border, its boom towards it: the feed tip out of view
    T = _pose(35.0, shift=(0.05, -0.55), z=1.3)
    fr = S.render("antenna_dish", PARAMS, T)
    det = S.detection_seeing(fr, ("rim_center", "mount_base"))
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth, K=S.RIG.K_left, dist=S.RIG.dist_left)
    args = (det, lifted, refine_mask(det, depth, lifted), EYE)
    view = {"depth": depth, "K": S.RIG.K_left, "dist": S.RIG.dist_left}
    est = fit_object(*args, **view)
    assert not isinstance(est, Skip), est
    tip = est.T_cam_obj[:3, :3] @ [0.0, 0.0, est.params["F"] + 0.06] + est.T_cam_obj[:3, 3]
    assert tip[1] / tip[2] * S.RIG.K_left[1, 1] + S.RIG.K_left[1, 2] < 10  # out of view
    assert "F" in est.extra["unmeasured"], est.extra
    inside = fit_object(*args, FitConfig(part_border_px=-10**6), **view)
    assert "F" not in inside.extra.get("unmeasured", ())


@pytest.mark.parametrize(("fitted_f", "feed_seen", "guessed"), [
    (0.43, False, True),  # a boom fitted short: its own points about the fitted tip
    (0.43, True, True),  # ... the feed seen, but where the fit does not put it
    (0.55, True, False),  # the feed seen where the fit puts it
])
def test_points_on_the_boom_alone_are_no_sign_of_the_feed(fitted_f, feed_seen, guessed):
    from types import SimpleNamespace

    from orbitsight.catalog import get_template
    from orbitsight.fit.evidence import unevidenced

    rng = np.random.default_rng(0)
    a = rng.uniform(0, 2 * np.pi, 400)
    boom = np.column_stack([0.015 * np.cos(a), 0.015 * np.sin(a), rng.uniform(0, 0.55, 400)])
    feed = np.column_stack([0.04 * np.cos(a), 0.04 * np.sin(a), rng.uniform(0.55, 0.61, 400)])
    pts_obj = np.vstack([boom, feed]) if feed_seen else boom
    T = _pose(35.0)
    pts = pts_obj @ T[:3, :3].T + T[:3, 3]
    best = SimpleNamespace(T_cam_obj=T, params={"D": 0.6, "F": fitted_f})
    tpl, cfg = get_template("antenna_dish"), FitConfig()
    extra = unevidenced(tpl, best, pts, [], cfg, {})
    assert ("F" in extra.get("unmeasured", ())) == guessed, extra
    # counting every point near the tip, as before the off-axis distance, the boom's own
    # points pass for the feed
    on_axis = replace(cfg, part_evidence=tuple(e[:5] + (0.0,) for e in cfg.part_evidence))
    assert "F" not in unevidenced(tpl, best, pts, [], on_axis, {}).get("unmeasured", ())


@pytest.mark.parametrize(("fitted_s", "knob_seen", "guessed"), [
    (0.29, True, False),  # the knob seen where the fit puts it
    (0.29, False, True),  # the shaft alone: no sign of where it ends
    (0.15, True, True),  # a shaft fitted short (f1794803): its own points at the fitted knob
])
def test_a_grapple_fixture_names_s_unmeasured_when_nothing_saw_its_knob(fitted_s, knob_seen,
                                                                       guessed):
    from types import SimpleNamespace

    from orbitsight.catalog import get_template
    from orbitsight.fit.evidence import unevidenced

    rng = np.random.default_rng(0)
    a = rng.uniform(0, 2 * np.pi, 400)
    shaft = np.column_stack([0.025 * np.cos(a), 0.025 * np.sin(a),
                             rng.uniform(0.02, 0.31, 400)])
    ball = rng.normal(size=(400, 3))
    knob = 0.035 * ball / np.linalg.norm(ball, axis=1, keepdims=True) + [0.0, 0.0, 0.31]
    pts_obj = np.vstack([shaft, knob]) if knob_seen else shaft
    T = _pose(35.0)
    pts = pts_obj @ T[:3, :3].T + T[:3, 3]
    best = SimpleNamespace(T_cam_obj=T, params={"B": 0.3, "S": fitted_s})
    extra = unevidenced(get_template("grapple_fixture"), best, pts, [], FitConfig(), {})
    assert ("S" in extra.get("unmeasured", ())) == guessed, extra
    # the knob keypoint fitted measures S whatever the points
    used = unevidenced(get_template("grapple_fixture"), best, pts, ["knob"], FitConfig(), {})
    assert "S" not in used.get("unmeasured", ())
