"""Obstacles kept across frames: merging, boxes, hulls, targets never reported."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import synthetic as S
import trimesh

from orbitsight.map.obstacle_map import (
    ObstacleMap,
    ObstacleMapConfig,
    convex_hull,
    oriented_box,
    voxel_downsample,
)
from orbitsight.map.obstacles import ObstacleObservation
from orbitsight.map.types import MapObject

ONE = ObstacleMapConfig(min_support=1)
"""The merging, carving and output rules alone: every kept voxel is output."""


def _box_points(size, T, n=3000, seed=0):
    pts = trimesh.creation.box(extents=size).sample(n, seed=seed)
    return pts @ T[:3, :3].T + T[:3, 3]


def _obs(points):
    return ObstacleObservation(points, np.zeros((2, 2), bool), "residual")


def test_oriented_box_of_a_rotated_box():
    T = S.pose([0.3, -0.2, 1.5], [0.4, -0.3, 0.8])
    Tb, size = oriented_box(_box_points((0.4, 0.2, 0.05), T))
    assert np.allclose(np.sort(size), [0.05, 0.2, 0.4], atol=0.01)  # 3-degree steps
    assert np.allclose(Tb[:3, 3], T[:3, 3], atol=0.005)
    assert np.isclose(np.linalg.det(Tb[:3, :3]), 1.0)
    with pytest.raises(ValueError, match="at least one point"):
        oriented_box(np.zeros((0, 3)))


def test_convex_hull_is_closed_and_outward_even_when_flat():
    pts = _box_points((0.3, 0.2, 0.1), np.eye(4))
    v, f = convex_hull(pts)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.volume > 0
    assert abs(mesh.volume - 0.006) < 0.0003
    flat = np.random.default_rng(0).random((50, 3)) * [1, 1, 0]
    v, f = convex_hull(flat)
    assert len(f) > 0
    assert len(convex_hull(flat[:3])[1]) == 0


def test_voxel_downsample_caps_the_count():
    pts = np.random.default_rng(1).random((5000, 3))
    out = voxel_downsample(pts, 0.01, 500)
    assert len(out) <= 500 and np.all((out >= 0) & (out <= 1))


def test_overlapping_observations_merge_and_distinct_ones_do_not():
    a = _box_points((0.2, 0.2, 0.2), S.pose([0, 0, 1.5]))
    b = _box_points((0.2, 0.2, 0.2), S.pose([0.05, 0, 1.5]), seed=1)  # overlaps a
    c = _box_points((0.1, 0.1, 0.1), S.pose([1.0, 0, 1.5]))
    om = ObstacleMap(ONE)
    ida = om.update(0, [_obs(a), _obs(c)])
    idb = om.update(1, [_obs(b)])
    assert idb[0] == ida[0] and len(om.entries) == 2
    out = om.obstacles()
    assert [o.id for o in out] == [ida[0]]  # c was seen once
    (o,) = out
    assert o.observations == 2 and o.first_frame == 0 and o.last_frame == 1
    q = (o.points - o.T_world_box[:3, 3]) @ o.T_world_box[:3, :3]
    assert np.all(np.abs(q) <= o.size / 2 + 1e-9)  # the box holds every point
    assert 0.2 * 0.2 * 0.25 * 0.95 < np.prod(o.size) < 1.6 * 0.2 * 0.2 * 0.25


def test_a_bridging_observation_merges_two_obstacles():
    a = _box_points((0.1, 0.1, 0.1), S.pose([0, 0, 1.5]))
    b = _box_points((0.1, 0.1, 0.1), S.pose([0.3, 0, 1.5]))
    bridge = _box_points((0.4, 0.1, 0.1), S.pose([0.15, 0, 1.5]))
    om = ObstacleMap(ONE)
    om.update(0, [_obs(a), _obs(b)])
    om.update(1, [_obs(bridge)])
    assert len(om.entries) == 1


def test_points_on_a_map_target_are_not_an_obstacle():
    T = S.pose([0, 0, 2.0])
    target = MapObject(1, "oru_box", 1, 1.0, 2, {"L": 0.45, "W": 0.325, "H": 0.25}, T)
    on_target = _box_points((0.45, 0.325, 0.25), T)
    om = ObstacleMap(ONE)
    for f in range(2):
        om.update(f, [_obs(on_target)])
    assert len(om.obstacles()) == 1
    assert om.obstacles([target]) == []


def _sphere_points(depth, idx, which):
    """World points (camera at the origin) of the pixels that see surface ``which``."""
    return depth.points_cam[idx == which].astype(np.float64)


def test_a_moved_obstacle_leaves_no_trail_and_an_unseen_one_stays():
    r = S.rays()
    wall = S.plane_hits(r, [0, 0, -1], [0, 0, 3.0])
    at_a = S.sphere_hits(r, [-0.3, 0, 1.5], 0.1)
    at_b = S.sphere_hits(r, [0.3, 0, 1.5], 0.1)
    om = ObstacleMap(ONE)
    d0, i0 = S.depth_frame(wall, at_a)
    for f in range(2):
        om.carve(np.eye(4), S.K, S.DIST, d0.depth)
        om.update(f, [_obs(_sphere_points(d0, i0, 1))])
    # frame 2: the ball has moved from A to B; the wall is seen where it was
    d2, i2 = S.depth_frame(wall, at_b)
    removed = om.carve(np.eye(4), S.K, S.DIST, d2.depth)
    om.update(2, [_obs(_sphere_points(d2, i2, 1))])
    pts = np.vstack([e.points for e in om.entries])
    assert removed > 0
    assert np.all(pts[:, 0] > 0.15), "no point of the ball at A is left"
    # what the camera cannot see through is kept: a hole in the depth at A,
    # something nearer in front of A, or A outside the image
    for depth in (np.where(i2 == -1, np.nan, d2.depth) * np.where(at_a < np.inf, np.nan, 1.0),
                  S.depth_frame(wall, S.sphere_hits(r, [-0.3, 0, 1.0], 0.2))[0].depth):
        om = ObstacleMap(ONE)
        om.update(0, [_obs(_sphere_points(d0, i0, 1))])
        assert om.carve(np.eye(4), S.K, S.DIST, depth) == 0
    om = ObstacleMap(ONE)
    om.update(0, [_obs(_sphere_points(d0, i0, 1))])
    turned = S.pose([0, 0, 0], [0, np.pi / 2, 0])  # looking along +x, A is behind the camera's view
    assert om.carve(turned, S.K, S.DIST, S.depth_frame(wall)[0].depth) == 0


def test_a_static_obstacle_keeps_its_points_when_seen_again():
    r = S.rays()
    wall = S.plane_hits(r, [0, 0, -1], [0, 0, 3.0])
    ball = S.sphere_hits(r, [0.1, 0.05, 1.5], 0.1)
    d, i = S.depth_frame(wall, ball)
    om = ObstacleMap(ONE)
    om.update(0, [_obs(_sphere_points(d, i, 1))])
    n = len(om.entries[0].points)
    # the same view, and the view from a camera moved sideways by 5 cm
    assert om.carve(np.eye(4), S.K, S.DIST, d.depth) == 0
    T_wc = S.pose([0.05, 0, 0])
    c = np.linalg.inv(T_wc)[:3, 3]
    d2, _ = S.depth_frame(S.plane_hits(r, [0, 0, -1], [0, 0, 3.0]),
                          S.sphere_hits(r, np.array([0.1, 0.05, 1.5]) + c, 0.1))
    assert om.carve(T_wc, S.K, S.DIST, d2.depth) == 0
    assert len(om.entries[0].points) == n


def test_touching_obstacles_are_reported_as_one_and_apart_ones_are_not():
    # two halves of one plate, each seen in two frames, never together: an
    # observation of one shares too few points with the other to join it (20 %)
    T = S.pose([0, 0, 1.5])
    plate = _box_points((0.6, 0.4, 0.02), T, n=6000)
    left, right = plate[plate[:, 0] < 0], plate[plate[:, 0] >= 0.01]
    om = ObstacleMap(ONE)
    for f, part in enumerate((left, left, right, right)):
        om.update(f, [_obs(part)])
    assert len(om.entries) == 2
    (ob,) = om.obstacles()
    assert np.allclose(np.sort(ob.size), [0.02, 0.4, 0.6], atol=0.02)
    assert ob.observations == 4 and ob.id == min(e.id for e in om.entries)
    # 10 cm apart: two obstacles
    om = ObstacleMap(ONE)
    for f, part in enumerate((left, left, right + [0.1, 0, 0], right + [0.1, 0, 0])):
        om.update(f, [_obs(part)])
    assert len(om.obstacles()) == 2
    # touching, but with too few points in contact for touch_points
    om = ObstacleMap(replace(ONE, touch_points=10**6))
    for f, part in enumerate((left, left, right, right)):
        om.update(f, [_obs(part)])
    assert len(om.obstacles()) == 2



def test_an_obstacle_whose_kept_points_fall_apart_is_reported_as_its_parts():
    # two boxes 10 cm apart, seen together in every frame; in one frame stereo's scatter
    # bridges them, so their observations join one map obstacle, but the bridge is no
    # kept voxel (min_support) and the two are reported apart
    a = _box_points((0.3, 0.2, 0.1), S.pose([0, 0, 1.5]))
    b = _box_points((0.12, 0.08, 0.04), S.pose([0.31, 0, 1.5]))
    bridge = np.c_[np.linspace(0.15, 0.25, 40), np.zeros(40), np.full(40, 1.5)]
    speck = _box_points((0.01, 0.01, 0.01), S.pose([-0.25, 0, 1.5]), n=50)  # 10 cm off a
    om = ObstacleMap()
    n = ObstacleMapConfig().min_support
    for f in range(n):
        om.update(f, [_obs(np.vstack([a, b, speck] + ([bridge] if f == 0 else [])))])
    assert len(om.entries) == 1
    big, small = om.obstacles()
    assert np.allclose(np.sort(big.size), [0.1, 0.2, 0.3], atol=0.02)
    assert np.allclose(np.sort(small.size), [0.04, 0.08, 0.12], atol=0.02)
    assert big.id == om.entries[0].id and small.id != big.id
    assert big.observations == small.observations == n
    # the same ids on every call; the speck, too small for an obstacle, is in neither
    assert [o.id for o in om.obstacles()] == [big.id, small.id]
    assert all(np.linalg.norm(o.points - [-0.25, 0, 1.5], axis=1).min() > 0.08
               for o in (big, small))

def test_voxels_fewer_frames_saw_than_min_support_are_not_output():
    T = S.pose([0, 0, 1.5])
    blip = _box_points((0.04, 0.04, 0.04), S.pose([0.14, 0, 1.5]), n=300)  # on a's side
    for cfg, kept in ((ObstacleMapConfig(), False), (ONE, True)):
        om = ObstacleMap(cfg)
        n = ObstacleMapConfig().min_support
        for f in range(n):  # the box in as many frames as it takes, the blip beside it in one
            pts = _box_points((0.2, 0.2, 0.2), T, seed=f)
            om.update(f, [_obs(np.vstack([pts, blip]) if f == 1 else pts)])
        (o,) = om.obstacles()
        assert o.observations == n
        beyond = ((o.points - T[:3, 3]) @ T[:3, :3])[:, 0] > 0.115  # past the box's +x face
        assert beyond.any() == kept
        # the box's own faces stay: every face of it holds output points
        q = (o.points - T[:3, 3]) @ T[:3, :3]
        assert all((np.abs(q[:, k] - s * 0.1) < 0.01).sum() > 50 for k in range(3) for s in (-1, 1))


def test_a_sensor_frame_confirms_its_voxels_at_once():
    om = ObstacleMap()
    pts = _box_points((0.2, 0.2, 0.2), S.pose([0, 0, 1.5]))
    for f in range(2):  # seen twice, as stereo: not yet confirmed
        om.update(f, [_obs(pts)])
    assert om.obstacles() == []
    om = ObstacleMap()
    for f in range(2):  # the same by a depth sensor
        om.update(f, [_obs(pts)], support=om.cfg.min_support)
    (o,) = om.obstacles()
    assert len(o.points) > 100


def _moving_box_views(n_frames, step_m, spin_rad, noise_m, seed=0):
    """One face-and-a-half of a 30 x 20 x 10 cm box per frame, moving ``step_m`` and
    turning ``spin_rad`` per frame, with Gaussian noise: (its poses, its views)."""
    rng = np.random.default_rng(seed)
    poses, views = [], []
    for f in range(n_frames):
        T = S.pose(np.array([0.0, 0.0, 1.5]) + [step_m * f, 0.3 * step_m * f, 0],
                   [0, 0, spin_rad * f])
        local = trimesh.creation.box(extents=(0.3, 0.2, 0.1)).sample(3000, seed=seed + f)
        local = local[local[:, 0] < 0.05]  # the part a camera sees this frame
        pts = local @ T[:3, :3].T + T[:3, 3] + rng.normal(0, noise_m, local.shape)
        poses.append(T)
        views.append(pts)
    return poses, views


def _box_distance(size, q):
    """Unsigned distance of box-frame points (N, 3) to the surface of a box of ``size``."""
    e = np.abs(q) - np.asarray(size) / 2
    outside = np.linalg.norm(np.maximum(e, 0), axis=1)
    return np.where(outside > 0, outside, -e.max(axis=1))


def test_a_moving_obstacle_is_followed_so_its_frames_confirm_it_where_it_is():
    n = ObstacleMapConfig().min_support + 3
    poses, views = _moving_box_views(n, 0.01, 0.03, 0.005)
    on = {}
    for follow in (True, False):
        om = ObstacleMap(ObstacleMapConfig(follow=follow))
        moved = 0
        for f, pts in enumerate(views):
            moved += om.follow(f, [_obs(pts)])
            om.update(f, [_obs(pts)])
        (o,) = om.obstacles() or [None]
        if o is None:
            on[follow] = 0.0
            continue
        # output points on the box at its last pose (within 1.5 cm of its surface)
        q = (o.points - poses[-1][:3, 3]) @ poses[-1][:3, :3]
        on[follow] = float((_box_distance((0.3, 0.2, 0.1), q) < 0.015).mean())
        if follow:
            assert moved >= 2
    assert on[True] > 0.95
    assert on[False] < 0.75, "without following, a third of its confirmed voxels are where it was"


def test_a_static_obstacle_is_not_moved_by_its_noise():
    poses, views = _moving_box_views(8, 0.0, 0.0, 0.005)
    om = ObstacleMap()
    for f, pts in enumerate(views):
        assert om.follow(f, [_obs(pts)]) == 0
        om.update(f, [_obs(pts)])
    (o,) = om.obstacles()
    q = (o.points - poses[0][:3, 3]) @ poses[0][:3, :3]
    assert np.median(_box_distance((0.3, 0.2, 0.1), q)) < 0.005


def test_a_jump_beyond_the_per_frame_limits_is_not_followed():
    # 3 cm a frame: more than follow_max_m allows, within what ICP finds
    poses, views = _moving_box_views(3, 0.03, 0.0, 0.002)
    for limit, followed in ((ObstacleMapConfig().follow_max_m, False), (0.1, True)):
        om = ObstacleMap(ObstacleMapConfig(follow_max_m=limit))
        moved = 0
        for f, pts in enumerate(views):
            moved += om.follow(f, [_obs(pts)])
            om.update(f, [_obs(pts)])
        assert (moved > 0) == followed
