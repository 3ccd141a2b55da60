"""The residual layer on analytic depth images: background planes, clusters, the
indirect signs (partial and full overlap), target fringes."""

from __future__ import annotations

import warnings
from dataclasses import replace

import cv2
import numpy as np
import pytest
import synthetic as S

from orbitsight.map.builder import MapBuilder, MapConfig
from orbitsight.map.obstacles import ObstacleConfig, ObstacleObservation, Plane, residual_obstacles
from orbitsight.map.voxel import VoxelConfig

R = S.rays()
WALL = S.plane_hits(R, [0, 0.3, -1], [0, 0, 2.5])  # a tilted hull panel 2.5 m away
BALL_C, BALL_R = np.array([0.25, -0.1, 1.6]), 0.12


def _frame(*extra):
    return S.depth_frame(WALL, *extra)


CFG = ObstacleConfig()


def _run(depth, masks=(), scores=(), models=(), hidden=(), planes=(), cfg=CFG, **kw):
    return residual_obstacles(depth, list(masks), list(scores), np.eye(4), S.K, S.DIST,
                              list(models), list(hidden), list(planes), cfg, **kw)


def test_panel_alone_is_background_and_gives_no_obstacle():
    depth, _ = _frame()
    res = _run(depth)
    assert res.obstacles == [] and len(res.planes) == 1
    n = res.planes[0].normal
    assert abs(abs(n @ np.array([0, 0.3, -1]) / np.linalg.norm([0, 0.3, -1])) - 1) < 1e-3
    assert res.background.sum() > 0.9 * (depth.valid[::2, ::2]).sum()


def test_ball_in_front_of_the_panel_is_one_obstacle():
    depth, idx = _frame(S.sphere_hits(R, BALL_C, BALL_R))
    res = _run(depth)
    (ob,) = res.obstacles
    assert ob.sign == "residual"
    d = np.linalg.norm(ob.points_world - BALL_C, axis=1)
    assert np.all(np.abs(d - BALL_R) < 0.01)  # every point on the ball's surface
    ball = idx == 1
    assert (ob.mask & ball).sum() / ball.sum() > 0.9 and (ob.mask & ~ball).sum() < 0.05 * ball.sum()


def test_known_plane_is_reused_and_small_planes_are_not_background():
    depth, _ = _frame(S.sphere_hits(R, BALL_C, BALL_R))
    known = _run(depth).planes
    res = _run(depth, planes=known)
    assert len(res.planes) == 1 and len(res.obstacles) == 1
    # a panel smaller than plane_min_area_m2 in view is not background
    small = S.plane_hits(R, [0, 0, -1], [0, 0, 1.2])
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    small[(np.abs(u - 80) > 20) | (np.abs(v - 60) > 15)] = np.inf
    depth, _ = S.depth_frame(small)
    res = _run(depth)
    assert res.planes == [] and len(res.obstacles) == 1


def test_hull_seen_only_in_strips_across_the_view_is_background_and_a_blanket_is_not():
    # a textureless hull panel has stereo depth only along its seams: strips 2 px wide
    # every 25 px, under plane_min_area_m2 in all, but spread over the whole view
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    seams = WALL.copy()
    seams[(u % 25 >= 2) & (v % 25 >= 2)] = np.inf
    depth, _ = S.depth_frame(seams)
    seen = depth.valid[::2, ::2].sum()
    old = _run(depth, cfg=replace(CFG, plane_wide_m=np.inf, plane_long_m=np.inf))  # area alone
    assert old.planes == [] and old.residual.sum() > 0.9 * seen
    res = _run(depth)
    assert len(res.planes) == 1 and res.obstacles == [] and res.residual.sum() == 0
    # the largest blanket the catalog's obstacles come in, flat, 0.8 x 0.8 m: too
    # small and too narrow to be hull, an obstacle whole
    plate = S.plane_hits(R, [0, 0, -1], [0, 0, 1.5])
    x, y = (u - S.K[0, 2]) / S.K[0, 0] * 1.5, (v - S.K[1, 2]) / S.K[1, 1] * 1.5
    plate[(np.abs(x) > 0.4) | (np.abs(y) > 0.4)] = np.inf
    depth, idx = S.depth_frame(plate)
    res = _run(depth)
    assert res.planes == []
    (ob,) = res.obstacles
    assert (ob.mask & (idx == 0)).sum() > 0.9 * (idx[::2, ::2] == 0).sum()


def test_target_mask_and_model_explain_their_points():
    depth, idx = _frame(S.sphere_hits(R, BALL_C, BALL_R))
    ball = idx == 1
    res = _run(depth, masks=[ball], scores=[1.0])
    assert res.obstacles == []
    # a mask that fell short: the fringe left outside is still the target's
    inner = ball.copy()
    inner[:, :int(np.median(np.nonzero(ball)[1]))] = False
    assert _run(depth, masks=[inner], scores=[1.0]).obstacles == []


def test_partial_overlap_with_a_low_score_detection_is_extended_by_the_min_cut():
    ball_hits = S.sphere_hits(R, BALL_C, BALL_R)
    box_t = S.plane_hits(R, [0, 0, -1], [0, 0, 2.0])
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    box_t[(np.abs(u - 105) > 18) | (np.abs(v - 55) > 18)] = np.inf
    depth, idx = _frame(ball_hits, box_t)
    target = idx == 2
    res = _run(depth, masks=[target], scores=[0.5])
    (ob,) = res.obstacles
    assert ob.sign == "partial"
    ball = idx == 1
    assert (ob.mask & ball).sum() / ball.sum() > 0.9
    assert not (ob.mask & target).any()
    # the same with a confident detection: an ordinary residual obstacle
    (ob,) = _run(depth, masks=[target], scores=[1.0]).obstacles
    assert ob.sign == "residual"


def test_obstacle_wholly_hiding_a_mapped_target_keeps_the_target_and_adds_the_obstacle():
    T_box = S.pose([0.0, 0.0, 2.0])
    builder = MapBuilder(S.K, S.DIST, MapConfig(voxel=VoxelConfig(pixel_step=4)))
    box_hits = S.plane_hits(R, [0, 0, -1], [0, 0, 2.0 - 0.125])
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    box_hits[(np.abs(u - 79.5) > 16.8) | (np.abs(v - 59.5) > 12.1)] = np.inf  # its front face
    for f in range(2):  # the box is seen and mapped
        depth, idx = _frame(box_hits)
        builder.update(f, np.eye(4), depth, [idx == 1], [1.0],
                       [S.estimate("oru_box", T_box)])
    occluder = S.sphere_hits(R, [0.0, 0.0, 1.2], 0.3)  # nearer and wider than the box
    for f in range(2, 4):
        depth, idx = _frame(box_hits, occluder)
        assert not (idx == 1).any()  # wholly hidden
        builder.update(f, np.eye(4), depth, [], [], [])
        assert builder.last.hidden == [builder.fusion.tracks[0].id]
        (ob,) = builder.last.obstacles
        assert ob.sign == "hidden" and ob.hides == (builder.fusion.tracks[0].id,)
    scene = builder.scene()
    (obj,) = scene.objects
    assert obj.class_name == "oru_box" and obj.observations == 2
    (obs,) = scene.obstacles
    assert obs.observations == 2
    d = np.linalg.norm(obs.points - [0.0, 0.0, 1.2], axis=1)
    assert np.all(np.abs(d - 0.3) < 0.01)
    assert obs.id != obj.id


def test_bad_inputs_are_named():
    depth, _ = _frame()
    with pytest.raises(ValueError, match="masks but 0 scores"):
        _run(depth, masks=[np.zeros((S.H, S.W), bool)])
    with pytest.raises(ValueError, match="mask shape"):
        _run(depth, masks=[np.zeros((5, 5), bool)], scores=[1.0])


def test_plane_distance():
    p = Plane(np.array([0.0, 0.0, 1.0]), -2.0)
    assert np.allclose(p.distance(np.array([[0, 0, 2.5], [1, 1, 1.0]])), [0.5, 1.0])


def test_an_obstacle_beside_a_target_in_the_image_only_is_not_its_fringe():
    # a confident target patch 1.5 m away and a ball just right of it in the image,
    # 12-20 cm behind it: within the fringe's depth span, but not touching in 3-D
    patch = S.plane_hits(R, [0, 0, -1], [0, 0, 1.5])
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    patch[(u < 55) | (u > 90) | (np.abs(v - 60) > 25)] = np.inf
    depth, idx = _frame(patch, S.sphere_hits(R, [0.241, 0.0, 1.70], 0.1))
    target, ball = idx == 1, idx == 2
    assert (S.depth_frame(patch)[0].valid & ~target).sum() < 50  # the patch is in front
    ring = np.zeros_like(ball)
    ring[:, 1:] |= ball[:, :-1]
    assert not (ring & target).any() and (np.roll(ball, -4, axis=1) & target).any()  # 1-4 px apart
    (ob,) = _run(depth, masks=[target], scores=[1.0]).obstacles
    clear = ball & ~cv2.dilate(target.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert (ob.mask & clear).sum() > 0.8 * clear.sum() and not (ob.mask & target).any()
    # without the 3-D contact test (any gap allowed) it was taken for the target's fringe
    loose = ObstacleConfig(fringe_gap_m=10.0)
    assert _run(depth, masks=[target], scores=[1.0], cfg=loose).obstacles == []


def _ball_cut_by_bar(first_col: int):
    """A bar-shaped target 0.8 m away, image columns first_col..88, in front of a ball
    1 m away: (depth, target mask, ball mask, column of every pixel)."""
    u, _ = np.meshgrid(np.arange(S.W), np.arange(S.H))
    bar = S.plane_hits(R, [0, 0, -1], [0, 0, 0.8])
    bar[(u < first_col) | (u > 88)] = np.inf
    depth, idx = _frame(bar, S.sphere_hits(R, [0.0, 0.0, 1.0], 0.12))
    return depth, idx == 1, idx == 2, u


def test_a_piece_cut_off_by_a_nearer_target_joins_its_obstacle():
    # the bar cuts the ball in two; the right piece is too small to be an obstacle on
    # its own, and it joins the left one
    depth, target, ball, u = _ball_cut_by_bar(84)
    right = ball & (u > 88)
    alone = _run(depth, masks=[target], scores=[1.0], cfg=ObstacleConfig(min_piece_voxels=20))
    (ob,) = alone.obstacles
    assert not (ob.mask & right).any()  # without pieces: dropped as noise
    (ob,) = _run(depth, masks=[target], scores=[1.0]).obstacles
    clear = right & ~cv2.dilate(target.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert clear.sum() > 30  # the piece beyond the target's 4-px band
    assert (ob.mask & clear).sum() > 0.5 * clear.sum()
    assert (ob.mask & ~ball).sum() < 0.05 * ball.sum()
    # nor does it join across a gap wider than piece_gap_m (a large body between)
    narrow = ObstacleConfig(piece_gap_m=0.01)
    (ob,) = _run(depth, masks=[target], scores=[1.0], cfg=narrow).obstacles
    assert not (ob.mask & right).any()
    # a small cluster that no target cuts off is still noise
    depth, _ = _frame(S.sphere_hits(R, [0.0, 0.0, 1.0], 0.025))
    assert _run(depth).obstacles == []


def test_a_target_without_depth_beside_the_obstacle_joins_no_piece_to_it():
    # the same cut, but the target (a wider mask) has depth only beside the right
    # piece, none beside the left part: nothing shows it in front of the left part,
    # so the piece is dropped, and no empty median warns on the way
    depth, target, ball, u = _ball_cut_by_bar(76)
    hole = target & (u < 87)  # e.g. stereo found no match on the bar's left part
    depth.depth[hole] = np.nan
    depth.points_cam[hole] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (ob,) = _run(depth, masks=[target], scores=[1.0]).obstacles
    assert (ob.mask & ball & (u < 76)).sum() > 100 and not (ob.mask & (u > 88)).any()


def _patch_and_ball(dz: float):
    """A target patch 1.5 m away and, just right of it in the image, a ball dz
    farther: (depth, the patch's mask, the ball's mask)."""
    patch = S.plane_hits(R, [0, 0, -1], [0, 0, 1.5])
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    patch[(u < 55) | (u > 90) | (np.abs(v - 60) > 25)] = np.inf
    z = 1.5 + dz
    depth, idx = _frame(patch, S.sphere_hits(R, [(98 - S.K[0, 2]) / S.K[0, 0] * z, 0.0, z],
                                             0.08 * z / 1.5))
    return depth, idx == 1, idx == 2


@pytest.mark.parametrize("dz, is_obstacle", [(-0.12, False), (0.4, True)])
def test_a_part_the_min_cut_left_out_is_the_targets_own_unless_behind(dz, is_obstacle):
    # a confident target patch and a ball that the detector's mask covers but the
    # refined mask does not: 12 cm in front of the patch (an antenna's feed on a
    # stick without depth) it is the target's own part; 40 cm behind it, it is what
    # a loose mask spilled onto
    depth, refined, ball = _patch_and_ball(dz)
    detector = refined | ball
    assert (_dilate8(refined) & ball).any() and ball.sum() > 100  # they touch in the image
    # without the detector's mask the ball is an obstacle either way
    (ob,) = _run(depth, masks=[refined], scores=[1.0]).obstacles
    assert (ob.mask & ball).sum() > 0.5 * ball.sum()
    res = residual_obstacles(depth, [refined], [1.0], np.eye(4), S.K, S.DIST, [], [], [], CFG,
                             detector_masks=[detector])
    assert bool(res.obstacles) == is_obstacle
    # a low-score detection's cut parts stay candidates (the partial-overlap sign)
    low = residual_obstacles(depth, [refined], [0.5], np.eye(4), S.K, S.DIST, [], [], [], CFG,
                             detector_masks=[detector])
    assert len(low.obstacles) == 1


def test_the_far_end_of_a_receding_target_cut_off_is_its_own():
    # a large target plane receding from 0.7 to 1.4 m across the image; a frame-shaped
    # occluder 0.5 m away splits its far end off (as on fr93201d's solar panel), and
    # the min-cut drops that end; the refined mask keeps 5 rows past the occluder.
    # The end lies beyond the whole mask's depths but is as deep as the mask next to
    # it: the target's own part, not an obstacle
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    occluder = S.plane_hits(R, [0, 0, -1], [0, 0, 0.5])
    strip = (u >= 135) & (v >= 35) & (v < 85)
    ring = (u >= 125) & (v >= 25) & (v < 95) & ~strip
    occluder[~ring] = np.inf
    target = S.plane_hits(R, [0.6, 0, -1], [0, 0, 0.9])
    target[(u >= 125) & ((v < 20) | (v >= 100))] = np.inf  # the hull 2.5 m away there
    depth, idx = _frame(target, occluder)
    detector = (idx == 1) | (idx == 2)  # a loose mask over the occluder too
    refined = (idx == 1) & ~strip
    z = depth.depth
    assert np.quantile(z[refined], 0.95) + CFG.own_behind_m < np.median(z[strip])

    def on_strip(cfg):
        res = residual_obstacles(depth, [refined], [1.0], np.eye(4), S.K, S.DIST, [], [], [],
                                 cfg, detector_masks=[detector])
        return [int((ob.mask & strip).sum()) for ob in res.obstacles]

    assert max(on_strip(CFG), default=0) < 0.05 * strip.sum()
    # with the whole mask's depths alone it is an obstacle
    assert max(on_strip(ObstacleConfig(own_near_px=0))) > 0.5 * strip.sum()


def test_a_placed_targets_cut_part_in_front_is_an_obstacle():
    # the same ball in front, but the detection got a model this frame: the model
    # explains the target's parts, and what its cut left out in front is an occluder
    depth, refined, ball = _patch_and_ball(-0.12)
    far_box = S.estimate("oru_box", S.pose([0.0, 0.0, 6.0]))  # explains nothing here
    for estimates, n in (([], 0), ([far_box], 1)):
        builder = MapBuilder(S.K, S.DIST, MapConfig(voxel_map=False))
        builder.update(0, np.eye(4), depth, [refined], [1.0], estimates, [refined | ball])
        assert len(builder.last.obstacles) == n


def _dilate8(mask: np.ndarray) -> np.ndarray:
    return cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)


def test_detector_masks_must_match_the_masks():
    depth, _ = _frame()
    m = np.zeros((S.H, S.W), bool)
    with pytest.raises(ValueError, match="detector masks"):
        residual_obstacles(depth, [m], [1.0], np.eye(4), S.K, S.DIST, [], [], [], CFG,
                           detector_masks=[])
    with pytest.raises(ValueError, match="mask shape"):
        residual_obstacles(depth, [m], [1.0], np.eye(4), S.K, S.DIST, [], [], [], CFG,
                           detector_masks=[m[:10]])


def test_the_builder_names_detector_masks_that_do_not_match():
    depth, refined, ball = _patch_and_ball(-0.12)
    builder = MapBuilder(S.K, S.DIST, MapConfig(voxel_map=False))
    with pytest.raises(ValueError, match="2 detector masks but 1 masks"):
        builder.update(0, np.eye(4), depth, [refined], [1.0], [], [refined, ball])


def _bar_and_band(half_width_px: int):
    """A fronto-parallel plate 1.2 m away, columns 80 +- half_width_px, rows 20-99, in
    front of the wall; the target's mask is only its central 4 columns (a thin part's
    eroded mask): (depth, target mask, plate pixels)."""
    plate = S.plane_hits(R, [0, 0, -1], [0, 0, 1.2])
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    plate[(np.abs(u - 79.5) > half_width_px) | (v < 20) | (v > 99)] = np.inf
    depth, idx = _frame(plate)
    target = (np.abs(u - 79.5) <= 2) & (idx == 1)
    return depth, target, idx == 1


def test_a_band_hugging_a_thin_targets_mask_is_its_fringe_though_larger_than_it():
    # the 8 px either side of the mask (4 times its area) is the target's own band:
    # stereo's spill past a thin part and the part its eroded mask missed (f893903)
    depth, target, plate = _bar_and_band(10)
    assert (plate & ~target).sum() > 3 * target.sum()
    assert _run(depth, masks=[target], scores=[1.0]).obstacles == []
    # with the band no fringe (the old rule: a fringe is smaller than the mask) its two
    # sides are obstacles
    strict = ObstacleConfig(halo_px=0.0)
    obs = _run(depth, masks=[target], scores=[1.0], cfg=strict).obstacles
    clear = plate & ~cv2.dilate(target.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert len(obs) == 2
    assert (np.any([o.mask for o in obs], axis=0) & clear).sum() > 0.9 * clear.sum()
    # a plate reaching 30 px beyond the mask at its depth hugs nothing: an obstacle
    depth, target, plate = _bar_and_band(32)
    clear = plate & ~cv2.dilate(target.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    obs = _run(depth, masks=[target], scores=[1.0]).obstacles
    assert obs and (np.any([o.mask for o in obs], axis=0) & clear).sum() > 0.9 * clear.sum()


def test_an_obstacle_touching_a_target_the_fit_skipped_is_not_followed():
    # the target (ball A, 1.6 m) was detected but not placed; B touches it in 3-D, C
    # overlaps it only in the image, 40 cm nearer
    a_hits = S.sphere_hits(R, BALL_C, BALL_R)
    for centre, followed in ((BALL_C + [0.0, BALL_R + 0.045, 0.0], False),
                             (BALL_C * 1.2 / 1.6 + [0.0, 0.1, 0.0], True)):
        depth, idx = _frame(a_hits, S.sphere_hits(R, centre, 0.05))
        ob = ObstacleObservation(depth.points_cam[idx == 2].astype(np.float64), idx == 2,
                                 "residual")
        builder = MapBuilder(S.K, S.DIST)
        assert builder._followable([ob], depth, np.eye(4), [idx == 1], []) == (
            [ob] if followed else [])
        # once the target is placed, its model explains its fringe: B is followed too
        placed = [S.estimate("fuel_tank", S.pose(BALL_C), detection=0)]
        assert builder._followable([ob], depth, np.eye(4), [idx == 1], placed) == [ob]


def test_an_obstacle_against_a_placed_target_far_from_its_model_is_not_its_fringe():
    # a box's face 0.8 m away (a confident detection) and a plate lying from the box's
    # side outwards, 2 cm behind the face: it touches the box in the image and in 3-D,
    # so without a model it is taken for the box's fringe (a tool beside a panel,
    # f1394403); the box's placed model stands 0.16 m from it (median)
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    x, y = (u - S.K[0, 2]) / S.K[0, 0], (v - S.K[1, 2]) / S.K[1, 1]  # per unit depth
    face = S.plane_hits(R, [0, 0, -1], [0, 0, 0.8])
    face[(np.abs(0.8 * x + 0.1) > 0.15) | (np.abs(0.8 * y) > 0.1)] = np.inf
    plate = S.plane_hits(R, [0, 0, -1], [0, 0, 0.82])
    plate[(0.82 * x < 0.05) | (0.82 * x > 0.35) | (np.abs(0.82 * y) > 0.04)] = np.inf
    depth, idx = _frame(face, plate)
    box, flat = idx == 1, idx == 2
    assert _run(depth, masks=[box], scores=[1.0]).obstacles == []
    placed = S.estimate("oru_box", S.pose([-0.1, 0.0, 0.875]), {"L": 0.3, "W": 0.2, "H": 0.15})

    def run(cfg=CFG):
        return residual_obstacles(depth, [box], [1.0], np.eye(4), S.K, S.DIST, [], [], [],
                                  cfg, estimates=[placed]).obstacles

    (ob,) = run()
    clear = flat & ~cv2.dilate(box.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert (ob.mask & clear).sum() > 0.9 * clear.sum() and not (ob.mask & box).any()
    # a fringe may lie as far from the model as fringe_model_m
    assert run(replace(CFG, fringe_model_m=0.25)) == []


def test_the_rest_of_a_target_whose_size_was_fitted_short_is_its_fringe():
    # a solar panel's face 1.2 m away, 0.65 m across in y, of which the refined mask holds
    # 0.4 m; the model placed from it has W 0.4 (short): the rest of the face lies
    # 0.125 m (median) from it, past fringe_model_m, but on the model grown to the
    # catalog's largest W (a grapple fixture's shaft fitted short, f1794803)
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    x, y = (u - S.K[0, 2]) / S.K[0, 0], (v - S.K[1, 2]) / S.K[1, 1]  # per unit depth
    face = S.plane_hits(R, [0, 0, -1], [0, 0, 1.2])
    face[(1.2 * x < -0.45) | (1.2 * x > 0.15) | (1.2 * y < -0.2) | (1.2 * y > 0.45)] = np.inf
    depth, idx = _frame(face)
    panel = (idx == 1) & (1.2 * y <= 0.2)
    rest = (idx == 1) & ~panel
    placed = S.estimate("solar_panel", S.pose([-0.15, 0.0, 1.215], (np.pi, 0.0, 0.0)),
                        {"L": 0.6, "W": 0.4, "T": 0.03})

    def run(cfg=CFG, estimates=(placed,)):
        return residual_obstacles(depth, [panel], [1.0], np.eye(4), S.K, S.DIST, [], [], [],
                                  cfg, estimates=list(estimates)).obstacles

    assert run(estimates=()) == []  # no model: a fringe by the image and 3-D tests
    (ob,) = run(replace(CFG, fringe_grown_m=0.0))  # the placed model alone keeps it apart
    assert (ob.mask & rest).sum() > 0.75 * rest.sum() and not (ob.mask & panel).any()
    assert run() == []  # the model grown in W passes through it


def test_an_obstacle_far_from_the_plane_of_a_panel_the_fit_skipped_is_not_its_fringe():
    # a solar panel's face 1.2 m away that the fit did not place, and a bar 0.3 m in
    # front of it crossing its right edge; the panel's mask bled onto the bar where it
    # crosses the face, so the bar beyond the mask touches the mask's depth in the
    # image and in 3-D (f2695703's cable) and, with no model, was the panel's fringe.
    # The plane of the panel's own points stands 0.3 m from it.
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    x, y = (u - S.K[0, 2]) / S.K[0, 0], (v - S.K[1, 2]) / S.K[1, 1]  # per unit depth
    face = S.plane_hits(R, [0, 0, -1], [0, 0, 1.2])
    face[(1.2 * x < -0.45) | (1.2 * x > 0.15) | (1.2 * y < -0.2) | (1.2 * y > 0.45)] = np.inf
    bar = S.plane_hits(R, [0, 0, -1], [0, 0, 0.9])
    bar[(0.9 * x < -0.2) | (0.9 * x > 0.35) | (np.abs(0.9 * y - 0.1) > 0.03)] = np.inf
    depth, idx = _frame(face, bar)
    bled = (idx == 2) & (1.2 * x <= 0.15) & (1.2 * x >= -0.45)
    panel = (idx == 1) | bled
    near = cv2.dilate(panel.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    beyond = (idx == 2) & ~near
    assert beyond.sum() > 200

    def run(classes, cfg=CFG):
        return _run(depth, [panel], [1.0], cfg=cfg, classes=classes).obstacles

    assert run(None) == [] and run(["oru_box"]) == []  # no plate: a fringe as before
    (ob,) = run(["solar_panel"])
    assert (ob.mask & beyond).sum() > 0.8 * beyond.sum() and not (ob.mask & panel).any()
    assert run(["solar_panel"], replace(CFG, fringe_plane_m=0.5)) == []
    # the rest of the face past a mask that fell short lies on the plane: still a fringe
    short = (idx == 1) & (1.2 * y <= 0.2)
    depth, idx = _frame(face)
    assert _run(depth, [short], [1.0], classes=["solar_panel"]).obstacles == []
    with pytest.raises(ValueError, match="2 classes but 1 masks"):
        run(["solar_panel", "oru_box"])


def test_an_obstacle_far_from_the_line_of_a_rail_the_fit_skipped_is_not_its_fringe():
    # a handrail's bar 1.2 m away that the fit did not place, and a plate 0.3 m in front
    # of it just below it in the image, onto which the rail's mask bled along its side
    # (f1294301's bracket): without a model it was the rail's fringe; the line of the
    # rail's own points stands 0.3 m from it.  The rest of the bar past a mask that fell
    # short lies on the line.
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    x, y = (u - S.K[0, 2]) / S.K[0, 0], (v - S.K[1, 2]) / S.K[1, 1]  # per unit depth
    rail = S.plane_hits(R, [0, 0, -1], [0, 0, 1.2])
    rail[(1.2 * x < -0.5) | (1.2 * x > 0.1) | (np.abs(1.2 * y - 0.1) > 0.03)] = np.inf
    plate = S.plane_hits(R, [0, 0, -1], [0, 0, 0.9])
    plate[(x < -0.35) | (x > 0.0) | (y < 0.1) | (y > 0.2)] = np.inf
    depth, idx = _frame(rail, plate)
    bar = (idx == 1) | ((idx == 2) & (y < 0.125))
    assert (bar & (idx == 2)).sum() < 0.5 * (idx == 1).sum()  # it bled a little
    near = cv2.dilate(bar.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    beyond = (idx == 2) & ~near
    assert beyond.sum() > 100

    def run(classes, cfg=CFG):
        return _run(depth, [bar], [1.0], cfg=cfg, classes=classes).obstacles

    assert run(None) == [] and run(["fuel_tank"]) == []  # no bar: a fringe as before
    (ob,) = run(["handrail"])
    assert (ob.mask & beyond).sum() > 0.8 * beyond.sum() and not (ob.mask & bar).any()
    assert run(["handrail"], replace(CFG, fringe_line_m=0.5)) == []
    depth, idx = _frame(rail)
    short = (idx == 1) & (1.2 * x <= -0.1)
    assert _run(depth, [short], [1.0], classes=["handrail"]).obstacles == []



def test_the_far_side_of_a_round_target_cut_off_is_its_own():
    # a tank-sized ball (R 0.28 m) 1.4 m away, seen with no model; the min-cut kept its
    # front cap only, and the detector's mask covers the whole ball.  The dropped rim
    # recedes up to 0.28 m behind the front, past the cap's depths plus own_behind_m:
    # for a round class it is the target's own up to the cap's half-width, for another
    # class its far part is not (on this small image the 4-px target band then hides
    # it anyway, so the rule is checked where it acts)
    from orbitsight.map.obstacles import _own_cut_part

    c, r = np.array([0.0, 0.0, 1.4]), 0.28
    depth, idx = _frame(S.sphere_hits(R, c, r))
    ball = idx == 1
    z, valid = depth.depth, np.isfinite(depth.depth)
    cap = ball & (z < c[2] - r + 0.06)
    rim = ball & ~cap
    far = rim & (z > np.quantile(z[cap], 0.95) + CFG.own_behind_m)
    assert far.sum() > 0.2 * rim.sum()
    cfg = replace(CFG, own_near_px=0)
    plain = _own_cut_part(ball, cap, z, valid, cfg)
    round_ = _own_cut_part(ball, cap, z, valid, cfg, depth.points_cam)
    assert not (plain & far).any() and (plain & rim).sum() == (rim & ~far).sum()
    assert (round_ & rim).sum() > 0.95 * rim.sum()
    off = _own_cut_part(ball, cap, z, valid, replace(cfg, own_behind_extent_max_m=0.0),
                        depth.points_cam)
    assert np.array_equal(off, plain)


def test_an_occluder_crossing_a_target_keeps_the_band_around_the_targets_mask():
    # f3796901d: a tool 0.7 m in front of a dish, 5-20 px wide in the image; the 4-px
    # band grown around the dish's mask (for stereo's mixed pixels, which lie between a
    # target and what is behind it) ate its edges on every side and a thin shaft whole
    u, v = np.meshgrid(np.arange(S.W), np.arange(S.H))
    patch = S.plane_hits(R, [0, 0, -1], [0, 0, 1.6])
    patch[(u < 40) | (u > 120) | (v < 20) | (v > 100)] = np.inf
    bar = S.plane_hits(R, [0, 0, -1], [0, 0, 0.8])
    bar[(u < 77) | (u > 83) | (v < 30) | (v > 90)] = np.inf
    depth, idx = _frame(patch, bar)
    target, tool = idx == 1, idx == 2
    band = cv2.dilate(target.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert tool.sum() == 7 * 61 and not (tool & ~band).any()  # all within the band
    dish = S.estimate("antenna_dish", S.pose([0.0, 0.0, 1.7]))  # placed from the mask
    (ob,) = _run(depth, masks=[target], scores=[1.0], estimates=[dish]).obstacles
    # (the cluster's mask is grown from the layer's 2-px samples: 86 % of a 7-px bar)
    assert (ob.mask & tool).sum() > 0.8 * tool.sum() and not (ob.mask & target).any()
    assert _run(depth, masks=[target], scores=[1.0], estimates=[dish],
                cfg=ObstacleConfig(ring_front_m=0.0)).obstacles == []
    # a detection the fit skipped keeps its whole ring (its own surface has no model),
    # and so does every target with stereo depth (whose errors lie in front too)
    assert _run(depth, masks=[target], scores=[1.0]).obstacles == []
    assert _run(replace(depth, source="stereo"), masks=[target], scores=[1.0],
                estimates=[dish]).obstacles == []
