"""Sun shadows sampled on a pixel lattice: the same images as one shadow ray per pixel."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from orbitsight.camera import invert_transform, project, transform_points
from orbitsight.io.rig import default_rig
from orbitsight.synth import render, shadows
from orbitsight.synth.render import render_frame
from orbitsight.synth.scene import Scene, SceneConfig, SceneObject, sample_scene
from orbitsight.synth.trajectory import look_at

pytest.importorskip("orbitsight.catalog")

RIG = default_rig()


def _render(scene, lattice: bool, monkeypatch):
    """Render frame 0 with the lattice and the right view's reuse of the left's answers,
    or with one ray per pixel in both views; returns the frame and the rays cast."""
    rays = []
    cast = shadows._unoccluded_at

    def counting(rc, idx, *args):
        rays.append(len(idx))
        return cast(rc, idx, *args)

    monkeypatch.setattr(shadows, "LATTICE", lattice)
    monkeypatch.setattr(render, "REUSE_SHADOWS", lattice)  # the right view from the left's
    monkeypatch.setattr(shadows, "_unoccluded_at", counting)
    return render_frame(scene, RIG, 0), sum(rays)


def _rod_scene() -> Scene:
    """A 1 cm rod and a box floating over the hull, lit from the side (long thin shadows)."""
    rod = trimesh.creation.cylinder(radius=0.005, height=0.9)
    rod.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    T_rod = np.eye(4)
    T_rod[:3, 3] = (0.0, 0.1, 0.12)
    box = trimesh.creation.box((0.15, 0.15, 0.15))
    T_box = np.eye(4)
    T_box[:3, 3] = (0.25, -0.2, 0.2)
    objects = [SceneObject.from_mesh(101, "obstacle", "cable", rod, T_rod),
               SceneObject.from_mesh(102, "obstacle", "debris", box, T_box)]
    T = look_at(np.array([0.0, -0.9, 1.1]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    return Scene.from_objects(objects, T, background="hull", sun_dir_world=(0.2, 0.45, 0.6))


@pytest.mark.parametrize("which", ["rod", "sampled"])
def test_lattice_shadows_match_one_ray_per_pixel(which, monkeypatch):
    scene = _rod_scene() if which == "rod" else sample_scene(1234, SceneConfig(), 1, RIG)
    exact, n_exact = _render(scene, False, monkeypatch)
    fast, n_fast = _render(scene, True, monkeypatch)
    # two lattice levels (a sixteenth, then a quarter), plus edges; on the right only
    # what the left view does not answer
    assert n_fast < 0.12 * n_exact
    for a, b in ((exact.left_rgb, fast.left_rgb), (exact.right_rgb, fast.right_rgb)):
        differ = np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 8
        assert differ.mean() < 1e-3  # thin features between lattice pixels, nothing else
    np.testing.assert_array_equal(exact.depth_left, fast.depth_left)
    if which == "rod":
        # The rod's shadow on the hull plane z = 0, projected: dark in both renders.
        sun = scene.sun_dir_world
        axis = np.stack([np.linspace(-0.4, 0.4, 200), np.full(200, 0.1), np.full(200, 0.12)], 1)
        on_hull = axis - (axis[:, 2:] / sun[2]) * sun
        p_cam = transform_points(invert_transform(scene.T_world_cam[0]), on_hull)
        u, v = np.rint(project(RIG.K_left, RIG.dist_left, p_cam)).astype(int).T
        for fr in (exact, fast):
            grey = fr.left_rgb.mean(axis=2)
            hull = fr.instances_left == 201
            lit_level = np.percentile(grey[hull], 90)
            # Where the hull's top face is seen there (not a seam, not behind the box).
            seen = hull[v, u] & (np.abs(fr.depth_left[v, u] - p_cam[:, 2]) < 0.005)
            assert seen.sum() > 100
            assert np.all(grey[v[seen], u[seen]] < 0.3 * lit_level)
