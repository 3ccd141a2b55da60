"""Distance queries: agreement with brute force on the meshes, swept spheres, edge cases."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from map_fixtures import all_classes_map, box_obstacle, hull_obstacle, map_object, pose

from orbitsight.map.lod import MapGeometryError, object_mesh_world, obstacle_mesh_world
from orbitsight.map.query import (
    OCCUPIED_ID,
    MapQuery,
    distance_to_point,
    swept_sphere_distance,
)
from orbitsight.map.types import SceneMap
from orbitsight.map.voxel import VoxelConfig, VoxelMap

TOL = {"mesh": 6e-4, "exact": 1e-9, "swept": 1e-4}
"""Analytic distance vs the tessellated meshes (inscribed cylinders, cones and icospheres
sag by up to 0.25 mm here: the fuel tank's 0.21 m spheres); exact cases; the
swept-sphere search tolerance."""


@pytest.fixture(scope="module")
def scene() -> SceneMap:
    return all_classes_map()


@pytest.fixture(scope="module")
def query(scene) -> MapQuery:
    return MapQuery(scene, lod=2)


def brute_distance(meshes: list[trimesh.Trimesh], points: np.ndarray) -> np.ndarray:
    """(N,) unsigned distance to the nearest triangle of any mesh: every point-triangle pair."""
    best = np.full(len(points), np.inf)
    for m in meshes:
        tri = m.triangles
        for i in range(0, len(points), 50):
            p = points[i:i + 50]
            pairs = np.repeat(p, len(tri), axis=0)
            c = trimesh.triangles.closest_point(np.tile(tri, (len(p), 1, 1)), pairs)
            d = np.linalg.norm(c - pairs, axis=1).reshape(len(p), len(tri)).min(axis=1)
            best[i:i + 50] = np.minimum(best[i:i + 50], d)
    return best


def world_meshes(scene, lod=2):
    return [object_mesh_world(o, lod) for o in scene.objects] + [
        obstacle_mesh_world(o) for o in scene.obstacles]


def test_point_distance_agrees_with_brute_force_on_the_meshes(scene, query):
    rng = np.random.default_rng(0)
    meshes = world_meshes(scene)
    # points near every item: surface samples pushed out along random directions
    pts = []
    for m in meshes:
        s, _ = trimesh.sample.sample_surface(m, 40, seed=rng)
        pts.append(s + rng.normal(size=s.shape) * 0.05)
    pts = np.concatenate(pts)
    d = query.distance(pts)
    outside = d > 3e-3
    assert outside.sum() > 150
    ref = brute_distance(meshes, pts[outside])
    assert np.abs(d[outside] - ref).max() < TOL["mesh"]


def test_inside_is_negative(scene, query):
    centres = np.array([o.T_world_obj[:3, 3] for o in scene.objects[:1]]
                       + [scene.obstacles[0].hull_vertices.mean(axis=0)])
    d = query.distance(centres)
    assert np.all(d < 0)
    H = scene.objects[0].params["H"]  # oru_box centre: half the smallest side inside
    assert d[0] == pytest.approx(-H / 2, abs=TOL["exact"])


def test_box_obstacle_distance_is_exact():
    T = pose((0.2, 0.1, 0.4), (3.0, -1.5, 2.0))
    q = MapQuery(SceneMap(1, [], [box_obstacle(4, T, (0.3, 0.1, 0.2))]))
    local = np.array([[0.15 + 0.05, 0, 0], [0, 0, 0], [0.15 + 0.03, 0.05 + 0.04, 0]])
    d = q.distance(local @ T[:3, :3].T + T[:3, 3])
    np.testing.assert_allclose(d, [0.05, -0.05, 0.05], atol=TOL["exact"])


def test_nearest_names_the_map_item(scene, query):
    pts = np.array([o.T_world_obj[:3, 3] for o in scene.objects])
    _, ids = query.nearest(pts)
    assert ids.tolist() == [o.id for o in scene.objects]


def test_swept_sphere_agrees_with_fine_sampling(scene, query):
    p0, p1, r = np.array([-0.5, 0.4, 2.6]), np.array([8.0, 0.1, 1.7]), 0.05
    hit = query.swept_sphere(p0, p1, r)
    s = np.linspace(0, 1, 20001)
    d = query.distance(p0 + s[:, None] * (p1 - p0)) - r
    brute, spacing = d.min(), np.linalg.norm(p1 - p0) / 20000
    assert hit.clearance_lower_bound <= brute + 1e-12
    assert brute - spacing / 2 <= hit.clearance <= brute + TOL["swept"]
    np.testing.assert_allclose(hit.point_world, p0 + hit.t * (p1 - p0), atol=1e-12)
    assert query.distance(hit.point_world[None])[0] - r == pytest.approx(hit.clearance)
    assert hit.evaluations < 20001


def test_swept_sphere_does_not_skip_a_thin_panel():
    panel = map_object(1, "solar_panel", pose(t=(0.0, 0.0, 0.0)))
    T = panel.params["T"]
    q = MapQuery(SceneMap(1, [panel], []))
    # a 20 m segment through the 2-4 cm plate, off-centre so no initial sample lands on it
    hit = q.swept_sphere((0.1, 0.05, -7.3), (0.1, 0.05, 12.7), radius=0.01)
    assert hit.clearance == pytest.approx(-T / 2 - 0.01, abs=TOL["swept"])
    assert abs(hit.point_world[2]) <= T / 2


def test_swept_sphere_degenerate_and_empty(scene, query):
    p = np.array([0.2, 0.3, 3.0])
    hit = query.swept_sphere(p, p, 0.1)
    assert hit.t == 0.0 and hit.clearance == pytest.approx(query.distance(p[None])[0] - 0.1)
    empty = swept_sphere_distance(SceneMap(), (0, 0, 0), (1, 0, 0), 0.1)
    assert empty.clearance == np.inf and empty.t == 0.0
    assert np.all(distance_to_point(SceneMap(), np.zeros((4, 3))) == np.inf)
    assert distance_to_point(scene, np.zeros((0, 3))).shape == (0,)


@pytest.mark.parametrize("args, message", [
    (((0, 0, 0), (1, 0, 0), -0.1), "radius must be a non-negative"),
    (((0, 0, 0), (1, 0, 0), float("nan")), "radius must be a non-negative"),
    (((0, 0), (1, 0, 0), 0.1), "p0 must be 3 finite numbers"),
    (((0, 0, 0), (1, np.inf, 0), 0.1), "p1 must be 3 finite numbers"),
])
def test_swept_sphere_bad_arguments(query, args, message):
    with pytest.raises(ValueError, match=message):
        query.swept_sphere(*args)
    with pytest.raises(ValueError, match=message):
        swept_sphere_distance(SceneMap(), *args)


def test_bad_tolerance_and_points(query):
    with pytest.raises(ValueError, match="tol must be a positive"):
        query.swept_sphere((0, 0, 0), (1, 0, 0), 0.1, tol=0.0)
    with pytest.raises(ValueError, match=r"points_world must have shape \(N, 3\)"):
        query.distance(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="points_world must be finite"):
        query.distance(np.array([[0, 0, np.nan]]))
    with pytest.raises(MapGeometryError, match="lod must be 0, 1 or 2"):
        MapQuery(SceneMap(), lod=5)


def test_lod_zero_is_coarser_and_conservative_lod_zero_bounds(scene):
    rng = np.random.default_rng(3)
    pts = np.concatenate([trimesh.sample.sample_surface(m, 60, seed=rng)[0]
                          for m in world_meshes(scene, 2)])
    pts = pts + rng.normal(size=pts.shape) * 0.04
    d2 = MapQuery(scene, 2).distance(pts)
    outside = d2 > 0
    d0 = MapQuery(scene, 0).distance(pts)
    d0c = MapQuery(scene, 0, conservative=True).distance(pts)
    assert np.all(d0[outside] >= d2[outside] - TOL["exact"])
    assert (d0[outside] > d2[outside] + 1e-3).any()  # lod 0 misses the handles and details
    assert np.all(d0c[outside] <= d2[outside] + TOL["exact"])


def test_hull_obstacle_alone_matches_brute_force():
    obs = hull_obstacle(3, (0.0, 0.0, 0.0), seed=5, scale=0.2)
    q = MapQuery(SceneMap(1, [], [obs]))
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(80, 3)) * 0.6
    d = q.distance(pts)
    ref = brute_distance([obstacle_mesh_world(obs)], pts)
    out = d > 0
    np.testing.assert_allclose(d[out], ref[out], atol=TOL["exact"])
    np.testing.assert_allclose(-d[~out], ref[~out], atol=TOL["exact"])  # convex: exact inside


def _occupied_wall() -> VoxelMap:
    """A voxel map that saw a wall 1.2 m ahead twice (sensor depth, camera at the origin)."""
    import synthetic as S

    depth, _ = S.depth_frame(S.plane_hits(S.rays(), [0.3, 0, -1], [0, 0, 1.2]))
    vm = VoxelMap(VoxelConfig(pixel_step=4))
    for _ in range(2):
        vm.integrate(depth.points_cam, np.eye(4))
    return vm


def brute_voxel_distance(centres: np.ndarray, h: float, points: np.ndarray) -> np.ndarray:
    """(N,) exact signed distance to the union of cubes (outside), every cube tried."""
    q = np.abs(points[:, None, :] - centres[None]) - h
    d = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)
    return d.min(axis=1)


def test_occupancy_adds_the_voxels_at_their_distance_never_above_it():
    vm = _occupied_wall()
    centres, h = vm.occupied_points(), vm.cfg.voxel_m / 2
    assert len(centres) > 50
    q = MapQuery(SceneMap(1, [], [], free_space=vm), occupancy=True)
    rng = np.random.default_rng(3)
    near = centres[rng.integers(len(centres), size=300)] + rng.normal(size=(300, 3)) * 0.03
    far = rng.uniform([-1.0, -1.0, -0.5], [1.0, 1.0, 0.8], size=(300, 3))
    for pts in (near, far):
        d, ids = q.nearest(pts)
        ref = brute_voxel_distance(centres, h, pts)
        assert np.all(d <= ref + 1e-12)  # never claims more clearance than there is
        assert np.all(d >= ref - (np.sqrt(3) - 1) * h - 1e-12)
        assert set(ids.tolist()) == {OCCUPIED_ID}
    d = q.distance(near)
    ref = brute_voxel_distance(centres, h, near)
    assert np.mean(np.abs(d - ref) < 1e-12) > 0.95  # exact next to the voxels
    # a sphere swept through the wall hits it; without occupancy the map is empty
    hit = q.swept_sphere((0.0, 0.0, 0.0), (0.0, 0.0, 3.0), 0.05)
    assert hit.clearance < 0 and abs(hit.point_world[2] - 1.2) < 0.1
    assert MapQuery(SceneMap(1, [], [], free_space=vm)).distance(near).min() == np.inf


def test_occupancy_without_a_voxel_map_is_a_clear_error(scene):
    with pytest.raises(MapGeometryError, match="occupancy=True needs the map's voxel map"):
        MapQuery(scene, occupancy=True)
