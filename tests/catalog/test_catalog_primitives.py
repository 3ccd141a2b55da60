"""Primitives: analytic volume vs mesh, exact SDF vs a mesh reference, normals, bounds."""

import numpy as np
import open3d as o3d
import pytest
import trimesh

from orbitsight.catalog import Box, Cone, Cylinder, Sphere
from orbitsight.catalog.primitives import SECTIONS, TESSELLATION_REL_ERROR

PRIMS = [
    Box((0.3, 0.2, 0.1), (0.1, -0.2, 0.05)),
    Cylinder(0.12, 0.4, (0, 0, 1), (0.0, 0.1, -0.2)),
    Cylinder(0.05, 0.2, (-1, 0, 0), (0.3, 0.0, 0.0)),
    Cylinder(0.08, 0.1, (0, 1, 1), (0.0, 0.0, 0.0)),
    Sphere(0.25, (0.1, 0.1, 0.1)),
    Cone(0.3, 0.1, (0.0, 0.0, 0.0), (0, 0, 1)),
    Cone(0.1, 0.35, (0.2, 0.0, 0.1), (0, -1, 0)),
    Cone(0.2, 0.2, (0.0, 0.0, 0.5), (0, 0, -1)),
]
IDS = ["box", "cyl_z", "cyl_mx", "cyl_oblique", "sphere", "cone_flat", "cone_my", "cone_mz"]


def reference_sdf(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Signed distance to a watertight mesh, negative inside.

    trimesh's signed_distance (positive inside) needs rtree; without it use Open3D's
    RaycastingScene, whose sign is already negative inside.
    """
    try:
        import rtree  # noqa: F401
    except ImportError:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                            o3d.core.Tensor(mesh.faces.astype(np.uint32)))
        q = o3d.core.Tensor(points.astype(np.float32))
        return scene.compute_signed_distance(q).numpy().astype(np.float64)
    return -trimesh.proximity.signed_distance(mesh, points)


def sagitta(prim) -> float:
    """Largest gap between the analytic surface and its mesh, metres."""
    if isinstance(prim, Box):
        return 1e-6
    if isinstance(prim, Sphere):
        return prim.r * 2.5e-3
    return prim.r * (1.0 - np.cos(np.pi / SECTIONS)) + 1e-6


def near_surface_points(prim, rng, n=600, spread=0.03):
    mesh = prim.mesh()
    pts, fid = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(1 << 30)))
    off = rng.uniform(-spread, spread, size=(n, 1))
    return pts + off * mesh.face_normals[fid]


@pytest.mark.parametrize("prim", PRIMS, ids=IDS)
def test_mesh_watertight_and_volume(prim):
    mesh = prim.mesh()
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    rel = (prim.volume - mesh.volume) / prim.volume
    tol = TESSELLATION_REL_ERROR[prim.kind]
    assert -1e-9 <= rel <= tol + 1e-9, rel


@pytest.mark.parametrize("prim", PRIMS, ids=IDS)
def test_bounds_match_mesh(prim):
    np.testing.assert_allclose(prim.mesh().bounds, prim.bounds, atol=sagitta(prim) + 3e-3)
    # the exact bounds enclose the inscribed mesh
    assert np.all(prim.mesh().bounds[0] >= prim.bounds[0] - 1e-9)
    assert np.all(prim.mesh().bounds[1] <= prim.bounds[1] + 1e-9)


def test_analytic_volumes():
    assert Box((1, 2, 3), (0, 0, 0)).volume == pytest.approx(6.0)
    assert Cylinder(2, 3, (0, 0, 1), (0, 0, 0)).volume == pytest.approx(12 * np.pi)
    assert Sphere(2, (0, 0, 0)).volume == pytest.approx(32 / 3 * np.pi)
    assert Cone(3, 2, (0, 0, 0), (1, 0, 0)).volume == pytest.approx(6 * np.pi)


@pytest.mark.parametrize("prim", PRIMS, ids=IDS)
def test_sdf_matches_mesh_reference(prim):
    rng = np.random.default_rng(3)
    pts = near_surface_points(prim, rng)
    ours = prim.sdf(pts)
    ref = reference_sdf(prim.mesh(), pts)
    # the mesh is inscribed: it differs from the analytic surface by at most the sagitta
    np.testing.assert_allclose(ours, ref, atol=sagitta(prim) + 2e-6)
    clear = np.abs(ref) > sagitta(prim) + 1e-5
    assert np.all(np.sign(ours[clear]) == np.sign(ref[clear]))


@pytest.mark.parametrize("prim", PRIMS, ids=IDS)
def test_contains_agrees_with_sdf_sign(prim):
    rng = np.random.default_rng(4)
    lo, hi = prim.bounds
    pts = rng.uniform(lo - 0.05, hi + 0.05, size=(4000, 3))
    d = prim.sdf(pts)
    inside = prim.contains(pts)
    assert np.all(inside[d < -1e-12]) and not np.any(inside[d > 1e-12])


def test_sdf_exact_values():
    box = Box((2, 2, 2), (0, 0, 0))
    np.testing.assert_allclose(box.sdf(np.array([[0, 0, 0], [3, 0, 0], [2, 2, 1]])),
                               [-1.0, 2.0, np.sqrt(2)])
    cyl = Cylinder(1, 2, (0, 0, 1), (0, 0, 0))
    np.testing.assert_allclose(cyl.sdf(np.array([[0, 0, 0], [0, 0, 3], [2, 0, 2], [0, 0.5, 0]])),
                               [-1.0, 2.0, np.sqrt(2), -0.5])
    # cone apex at origin, base radius 1 at z = 1: the axis is not a surface
    cone = Cone(1, 1, (0, 0, 0), (0, 0, 1))
    np.testing.assert_allclose(cone.sdf(np.array([[0, 0, 0.5], [0, 0, -1], [0, 0, 2], [1, 0, 0]])),
                               [-0.5 / np.sqrt(2), 1.0, 1.0, 1 / np.sqrt(2)])


def test_box_normals_match_mesh_face_normals():
    box = PRIMS[0]
    mesh = box.mesh()
    np.testing.assert_allclose(box.normals(mesh.triangles_center), mesh.face_normals, atol=1e-12)


def test_cylinder_normals_analytic():
    cyl = Cylinder(0.1, 0.3, (0, 0, 1), (0.2, 0.0, 0.0))
    rng = np.random.default_rng(5)
    phi = rng.uniform(0, 2 * np.pi, 50)
    z = rng.uniform(-0.14, 0.14, 50)
    side = np.stack([0.2 + 0.1 * np.cos(phi), 0.1 * np.sin(phi), z], axis=1)
    np.testing.assert_allclose(cyl.normals(side),
                               np.stack([np.cos(phi), np.sin(phi), 0 * phi], axis=1), atol=1e-12)
    rr = np.sqrt(rng.uniform(0, 0.09**2, 50))
    cap = np.stack([0.2 + rr * np.cos(phi), rr * np.sin(phi), np.full(50, 0.15)], axis=1)
    np.testing.assert_allclose(cyl.normals(cap), np.tile([0, 0, 1.0], (50, 1)), atol=1e-12)
    np.testing.assert_allclose(cyl.normals(cap * [1, 1, -1]), np.tile([0, 0, -1.0], (50, 1)),
                               atol=1e-12)


@pytest.mark.parametrize("prim", PRIMS[1:], ids=IDS[1:])
def test_curved_normals_close_to_facets(prim):
    mesh = prim.mesh()
    n = prim.normals(mesh.triangles_center)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    cos = np.sum(n * mesh.face_normals, axis=1)
    # facets of a 64-gon (or a level-4 icosphere) turn by at most a few degrees
    assert np.all(cos > np.cos(np.radians(4.0))), cos.min()


def test_cone_side_normal_perpendicular_to_generator():
    cone = Cone(0.3, 0.2, (0.1, 0.0, 0.0), (0, 0, 1))
    rng = np.random.default_rng(6)
    phi, t = rng.uniform(0, 2 * np.pi, 40), rng.uniform(0.1, 0.9, 40)
    pts = np.stack([0.1 + 0.3 * t * np.cos(phi), 0.3 * t * np.sin(phi), 0.2 * t], axis=1)
    n = cone.normals(pts)
    gen = pts - cone.apex
    np.testing.assert_allclose(np.sum(n * gen, axis=1), 0.0, atol=1e-12)
    assert np.all(n[:, 2] < 0)  # the side faces away from the base
    np.testing.assert_allclose(n[:, 2], -0.3 / np.hypot(0.3, 0.2), atol=1e-12)


def test_cone_orientation():
    cone = Cone(0.2, 0.5, (0.0, 0.0, 1.0), (0, 0, -1))
    mesh = cone.mesh()
    np.testing.assert_allclose(mesh.bounds[:, 2], [0.5, 1.0], atol=1e-12)
    assert cone.contains(np.array([[0.0, 0.0, 0.51], [0.19, 0.0, 0.501]])).all()
    assert not cone.contains(np.array([[0.19, 0.0, 0.99]])).any()


@pytest.mark.parametrize("bad", [
    lambda: Box((0.1, -0.1, 0.1), (0, 0, 0)),
    lambda: Box((0.1, 0.1), (0, 0, 0)),
    lambda: Cylinder(0.0, 1.0, (0, 0, 1), (0, 0, 0)),
    lambda: Cylinder(0.1, 1.0, (0, 0, 0), (0, 0, 0)),
    lambda: Sphere(float("nan"), (0, 0, 0)),
    lambda: Cone(0.1, -1.0, (0, 0, 0), (0, 0, 1)),
])
def test_bad_primitive_arguments(bad):
    with pytest.raises(ValueError):
        bad()


def test_points_shape_checked():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        Sphere(1.0, (0, 0, 0)).sdf(np.zeros((4, 2)))
