"""The background: a hull plane taken from one frame's long strip, and depth behind a
plane where it was seen."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import synthetic as S

from orbitsight.camera import transform_points
from orbitsight.map.background import Background, Plane
from orbitsight.map.obstacle_map import ObstacleMap
from orbitsight.map.obstacles import ObstacleConfig, residual_obstacles

R = S.rays()
CFG = ObstacleConfig()
U, V = np.meshgrid(np.arange(S.W), np.arange(S.H))


def _run(depth, known=(), cfg=CFG):
    return residual_obstacles(depth, [], [], np.eye(4), S.K, S.DIST, [], [], known, cfg)


def _xy(z):
    """(H, W) x and y of each pixel's ray at depth z."""
    return (U - S.K[0, 2]) / S.K[0, 0] * z, (V - S.K[1, 2]) / S.K[1, 1] * z


def _patch(x0, x1, y0, y1, step=0.01, z=0.0):
    """(N, 3) points of the rectangle [x0, x1] x [y0, y1] in the plane z."""
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)


def test_a_long_strip_of_hull_is_background_and_a_blanket_turned_on_its_diagonal_is_not():
    # a textureless hull panel seen in one strip: 1.8 x 0.25 m, 0.45 m^2, under the
    # area rule and narrow, but longer than any flat obstacle
    strip = S.plane_hits(R, [0, 0, -1], [0, 0, 2.0])
    x, y = _xy(2.0)
    strip[(np.abs(x) > 0.9) | (np.abs(y) > 0.125)] = np.inf
    depth, _ = S.depth_frame(strip)
    old = _run(depth, cfg=replace(CFG, plane_long_m=np.inf))
    assert old.planes == [] and len(old.obstacles) == 1
    res = _run(depth)
    assert len(res.planes) == 1 and res.obstacles == []
    # the largest blanket, 0.8 m a side, turned 45 degrees: its longest extent is its
    # diagonal, still short of plane_long_m
    plate = S.plane_hits(R, [0, 0, -1], [0, 0, 1.5])
    x, y = _xy(1.5)
    a = 0.4 * np.sqrt(2)
    plate[(np.abs(x + y) > a) | (np.abs(x - y) > a)] = np.inf
    depth, _ = S.depth_frame(plate)
    res = _run(depth)
    assert res.planes == [] and len(res.obstacles) == 1
    # the blanket and a small plate in its plane 55 cm away spread 1.4 m together, but
    # no part of them is long
    pair = S.plane_hits(R, [0, 0, -1], [0, 0, 1.5])
    sheet = (x > -0.8) & (x < 0.0) & (np.abs(y) < 0.4)
    pair[~(sheet | ((x > 0.55) & (x < 0.8) & (np.abs(y) < 0.15)))] = np.inf
    depth, _ = S.depth_frame(pair)
    assert _run(depth, cfg=replace(CFG, plane_gap_m=1.0)).planes != []  # one part: long
    res = _run(depth)
    assert res.planes == [] and len(res.obstacles) == 2


def test_depth_behind_a_background_plane_is_background_only_where_the_plane_was_seen():
    wall = S.plane_hits(R, [0, 0, -1], [0, 0, 2.0])
    x, _ = _xy(2.0)
    first = wall.copy()
    first[x > 0.3] = np.inf  # the first frame sees the panel's left part only
    depth, _ = S.depth_frame(first)
    bg = Background(CFG)
    res = _run(depth, bg)
    assert len(res.planes) == 1
    bg.observe(res.plane_points, res.plane_seen)
    # the next frame sees the whole panel, with stereo's error putting two patches
    # 10 cm behind it: one where the panel was seen, one beyond what was seen of it
    later = wall.copy()
    seen, unseen = (np.abs(V - 60) < 12) & (np.abs(U - 40) < 12), \
        (np.abs(V - 60) < 12) & (np.abs(U - 140) < 12)
    later[seen | unseen] += 0.1
    depth, _ = S.depth_frame(later)
    res = _run(depth, bg)
    (ob,) = res.obstacles
    assert (ob.mask & unseen).sum() > 0.9 * unseen[::2, ::2].sum()
    assert not (ob.mask & seen).any() and res.background[seen].any()
    off = _run(depth, bg, replace(CFG, plane_behind=False))
    assert len(off.obstacles) == 2
    # in front of the plane is never the background's
    front = wall.copy()
    front[seen] -= 0.1
    depth, _ = S.depth_frame(front)
    (ob,) = _run(depth, bg).obstacles
    assert (ob.mask & seen).sum() > 0.9 * seen[::2, ::2].sum()


def test_the_map_drops_points_the_background_explains_later():
    # two obstacles: one on a hull panel (and 5 cm behind it), one 30 cm in front
    hull = Plane(np.array([0.0, 0.0, 1.0]), 0.0)
    bg = Background(CFG, [])
    panel = _patch(-1, 1, -1, 1, 0.03)
    bg.observe([(hull, panel)])
    camera = np.array([0.0, 0.0, 2.0])
    assert not bg.explains(_patch(0, 0.1, 0, 0.1, z=-0.05), camera, CFG.plane_distance_m).any()
    bg.observe([], bg.count(panel, camera, np.full(len(panel), CFG.plane_distance_m)))
    assert bg.opaque(bg.tracks[0])  # depth seen on it, none beyond
    on = np.vstack([_patch(0, 0.1, 0, 0.1, z=0.0), _patch(0, 0.1, 0, 0.1, z=-0.05)])
    ahead = _patch(0.5, 0.6, 0.5, 0.6, z=0.3)
    m = ObstacleMap()
    from orbitsight.map.obstacles import ObstacleObservation

    mask = np.zeros((2, 2), bool)
    m.update(0, [ObstacleObservation(on, mask, "residual"),
                 ObstacleObservation(ahead, mask, "residual")])
    n_ahead = len(m.entries[1].points)
    dropped = m.drop(lambda p: bg.explains(p, camera, CFG.plane_distance_m))
    assert dropped > 0 and len(m.entries) == 1 and len(m.entries[0].points) == n_ahead
    # seen from the far side, the points in front are the behind ones
    assert bg.explains(ahead, np.array([0.0, 0.0, -2.0]), CFG.plane_distance_m).all()


def test_the_builder_drops_an_obstacle_that_a_later_frame_shows_to_be_hull():
    from orbitsight.map.builder import MapBuilder, MapConfig

    # two frames see only a 0.4 m patch of a panel (an obstacle: too small for hull),
    # the third the whole panel, a background plane: the patch was the panel's
    panel = S.plane_hits(R, [0, 0, -1], [0, 0, 2.0])
    x, y = _xy(2.0)
    patch = panel.copy()
    patch[(np.abs(x) > 0.2) | (np.abs(y) > 0.2)] = np.inf
    builder = MapBuilder(S.K, S.DIST, MapConfig(voxel_map=False))
    for f in (0, 1):
        builder.update(f, np.eye(4), S.depth_frame(patch)[0], [], [], [])
    assert len(builder.scene().obstacles) == 1 and builder.planes == []
    builder.update(2, np.eye(4), S.depth_frame(panel)[0], [], [], [])
    assert len(builder.planes) == 1 and builder.scene().obstacles == []


def test_a_plane_the_camera_sees_through_explains_nothing_beyond_it():
    # a hull panel at 2 m and, 30 cm in front of it, a flat sheet taken for a plane;
    # through the gaps around the sheet the camera sees the hull beyond its plane
    bg = Background(CFG, [])
    hull, sheet = Plane(np.array([0.0, 0.0, 1.0]), 0.0), Plane(np.array([0.0, 0.0, 1.0]), -0.3)
    camera = np.array([0.0, 0.0, 2.0])
    strip = _patch(-0.6, 0.6, -0.1, 0.1, 0.02, z=0.3)
    gaps = np.vstack([_patch(-0.6, 0.6, 0.1, 0.16, 0.02, z=0.0),
                      _patch(-0.6, 0.6, -0.16, -0.1, 0.02, z=0.0)])
    bg.observe([(hull, _patch(-1, 1, -1, 1, 0.03)), (sheet, strip)])
    frame = np.vstack([strip, gaps])
    seen = bg.count(frame, camera, np.full(len(frame), CFG.plane_distance_m))
    (hull_on, hull_beyond), (sheet_on, sheet_beyond) = seen
    assert hull_beyond == 0 and sheet_on > 0
    assert sheet_beyond > CFG.plane_behind_max_share * sheet_on  # 60 % of it, every 4th
    bg.observe([], seen)
    assert bg.opaque(bg.tracks[0]) and not bg.opaque(bg.tracks[1])
    # debris under the sheet's edge, 15 cm in front of the hull: not the background's
    debris = _patch(-0.1, 0.1, 0.08, 0.12, 0.01, z=0.15)
    assert not bg.explains(debris, camera, CFG.plane_distance_m).any()
    assert bg.explains(debris, camera, CFG.plane_distance_m, behind=False).sum() == 0
    loose = Background(replace(CFG, plane_behind_max_share=10.0), [])  # the limit off
    loose.tracks = bg.tracks
    assert loose.explains(debris, camera, CFG.plane_distance_m).all()


def test_a_plane_the_camera_sees_through_explains_nothing_on_it_either():
    # three 2.2 x 0.15 m strips 1 m in front of a hull panel at 3 m, in one plane and
    # together large enough for background (1 m^2); between them the camera sees the
    # hull: their plane is no surface, and what lies on it is three obstacles
    hull = S.plane_hits(R, [0, 0, -1], [0, 0, 3.0])
    sheet = S.plane_hits(R, [0, 0, -1], [0, 0, 2.0])
    x, y = _xy(2.0)
    strips = (np.abs(x) < 1.1) & ((np.abs(y) < 0.075) | (np.abs(np.abs(y) - 0.3) < 0.075))
    scene = np.where(strips, sheet, hull)
    depth, _ = S.depth_frame(scene)
    old = _run(depth, cfg=replace(CFG, plane_behind_max_share=np.inf))  # the limit off
    assert len(old.planes) == 2 and old.obstacles == []
    bg = Background(CFG)
    res = _run(depth, bg)
    assert len(res.planes) == 2 and len(res.obstacles) == 3
    on, beyond = res.plane_seen[1]
    assert beyond > CFG.plane_behind_max_share * on  # the hull, seen between the strips
    assert all(np.abs(ob.points_world[:, 2] - 2.0).max() < 0.02 for ob in res.obstacles)
    assert not (res.background & strips).any() and res.background[~strips].mean() > 0.2
    # the background keeps it with its count: the next frame finds the strips again
    bg.observe(res.plane_points, res.plane_seen)
    assert bg.sees_through(bg.tracks[1]) and not bg.sees_through(bg.tracks[0])
    assert len(_run(depth, bg).obstacles) == 3
    strip_points = transform_points(np.eye(4), depth.points_cam[strips & np.isfinite(depth.depth)])
    assert not bg.explains(strip_points, np.zeros(3), CFG.plane_distance_m).any()
