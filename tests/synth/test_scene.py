"""Scene sampling: determinism, counts and ranges, placement, motion, hand-built scenes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from orbitsight.camera import invert_transform, transform_points
from orbitsight.io.rig import default_rig
from orbitsight.synth.render import render_frame
from orbitsight.synth.sampling import _obb, obb_overlap
from orbitsight.synth.scene import Scene, SceneConfig, SceneObject, sample_scene
from orbitsight.synth.trajectory import look_at

pytest.importorskip("orbitsight.catalog")

SMALL = default_rig(image_size=(160, 120))
CFG = SceneConfig()


def test_same_seed_same_images_other_seed_differs():
    a = render_frame(sample_scene(7, CFG, 3, SMALL), SMALL, 2)
    b = render_frame(sample_scene(7, CFG, 3, SMALL), SMALL, 2)
    c = render_frame(sample_scene(8, CFG, 3, SMALL), SMALL, 2)
    for name in ("left_rgb", "right_rgb", "depth_left", "instances_left"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.left_rgb, c.left_rgb)
    # A frame does not depend on which frames were rendered before it.
    scene = sample_scene(7, CFG, 3, SMALL)
    render_frame(scene, SMALL, 0)
    np.testing.assert_array_equal(render_frame(scene, SMALL, 2).left_rgb, a.left_rgb)


@pytest.mark.parametrize("seed", range(8))
def test_sampled_scene_respects_counts_ranges_and_ids(seed):
    n = 12
    scene = sample_scene(seed, CFG, n, SMALL)
    targets, obstacles = scene.targets, scene.obstacles
    assert CFG.n_targets[0] <= len(targets) <= CFG.n_targets[1]
    assert CFG.n_obstacles[0] <= len(obstacles) <= CFG.n_obstacles[1]
    assert [t.id for t in targets] == list(range(1, len(targets) + 1))
    assert [o.id for o in obstacles] == list(range(101, 101 + len(obstacles)))
    assert scene.T_world_cam.shape == (n, 4, 4)
    for t in targets:
        for i in range(n):
            d = np.linalg.norm(t.pose(scene.time(i))[:3, 3] - scene.T_world_cam[i, :3, 3])
            assert CFG.distance_m[0] <= d <= CFG.distance_m[1]
    boxes = [_obb(o, o.T_world_obj) for o in targets]
    for i in range(len(boxes)):
        for j in range(i):
            assert not obb_overlap(boxes[i], boxes[j])
    assert scene.background in ("space", "hull")
    assert any(o.kind == "structure" for o in scene.objects) == (scene.background == "hull")


def test_camera_path_is_smooth_and_looks_at_the_workspace():
    scene = sample_scene(3, CFG, 40, SMALL)
    pos = scene.T_world_cam[:, :3, 3]
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert step.max() < 0.1 and np.abs(np.diff(step)).max() < 0.01
    for T in scene.T_world_cam:
        R = T[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        to_center = -T[:3, 3] + np.array([0, 0, CFG.center_height_m * (scene.background == "hull")])
        cosang = R[:, 2] @ to_center / np.linalg.norm(to_center)
        assert cosang > np.cos(np.radians(10))
        assert R[:, 1] @ np.array([0.0, 0.0, 1.0]) < 0  # image down is world down: upright


def test_mounted_targets_sit_on_the_hull():
    from orbitsight.catalog import get_template

    found = 0
    for seed in range(20):
        scene = sample_scene(seed, SceneConfig(p_hull=1.0, p_mounted=1.0), 2, SMALL)
        for t in scene.targets:
            if not t.mounted:
                continue
            p_obj, n_obj = get_template(t.name).mount_at(t.params)
            p_w = transform_points(t.T_world_obj, np.asarray(p_obj)[None])[0]
            n_w = t.T_world_obj[:3, :3] @ np.asarray(n_obj)
            assert abs(p_w[2]) < 1e-9 and n_w[2] == pytest.approx(-1.0)
            found += 1
        if found >= 3:
            break
    assert found >= 3


def test_moving_objects_move_smoothly_and_others_stay():
    scene = sample_scene(5, SceneConfig(n_moving=2, n_targets=(3, 4), p_hull=0.0), 20, SMALL)
    moving = [o for o in scene.objects if np.any(o.velocity_world) or np.any(o.omega_world)]
    assert 1 <= len(moving) <= 2
    fr0, fr9 = render_frame(scene, SMALL, 0), render_frame(scene, SMALL, 9)
    states0 = {t.id: t for t in fr0.targets}
    for t in fr9.targets:
        moved = not np.allclose(t.T_world_obj, states0[t.id].T_world_obj)
        assert moved == any(m.id == t.id for m in moving)


def test_distorted_rig_keypoints_fall_on_their_masks():
    rig = default_rig(image_size=(320, 240), dist=(-0.28, 0.09, 0.0005, -0.0005, -0.01))
    hits = total = 0
    for seed in range(6):
        scene = sample_scene(seed, CFG, 1, rig)
        fr = render_frame(scene, rig, 0)
        for t in fr.targets:
            for (x, y), vis in zip(t.keypoints_image, t.keypoints_visibility, strict=True):
                if vis != 2:
                    continue
                xi, yi = int(np.rint(x)), int(np.rint(y))
                win = fr.instances_left[max(yi - 1, 0):yi + 2, max(xi - 1, 0):xi + 2]
                total += 1
                hits += bool(np.any(win == t.id))
    assert total >= 10
    assert hits / total > 0.95


def test_obstacles_in_state_and_occluders_hide_targets():
    hidden = 0
    for seed in range(10):
        scene = sample_scene(seed, SceneConfig(p_occluder=1.0, n_obstacles=(2, 3)), 1, SMALL)
        fr = render_frame(scene, SMALL, 0)
        assert [o.id for o in fr.obstacles] == [o.id for o in scene.obstacles]
        for o in fr.obstacles:
            assert isinstance(o.mesh, trimesh.Trimesh) and o.kind in (
                "cable", "tool", "bracket", "debris", "blanket")
        hidden += sum(int(np.sum(t.keypoints_visibility == 1)) for t in fr.targets)
        assert np.any(fr.instances_left >= 101)
    assert hidden > 0


def test_from_objects_checks_its_arguments_and_builds_a_hull():
    cube = SceneObject.from_mesh(101, "obstacle", "debris", trimesh.creation.box((0.2,) * 3),
                                 np.eye(4))
    with pytest.raises(ValueError, match="background"):
        Scene.from_objects([cube], np.eye(4), background="moon")
    with pytest.raises(ValueError, match="T_world_cam"):
        Scene.from_objects([cube], np.eye(3))
    T = look_at(np.array([0.0, -1.5, 1.2]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    scene = Scene.from_objects([cube], T, background="hull", sun_dir_world=(0.3, 0.2, 0.9))
    fr = render_frame(scene, SMALL, 0)
    assert np.any(fr.instances_left == 201) and np.any(fr.instances_left == 101)
    # The cube stands on nothing but its shadow falls on the hull: some hull is dark.
    hull = fr.left_rgb[fr.instances_left == 201].mean(axis=1)
    assert hull.max() > 100 and np.percentile(hull, 1) < hull.max() * 0.4
    depth = fr.depth_left[fr.instances_left == 101]
    dist = np.linalg.norm(invert_transform(T)[:3, 3])
    assert np.all((depth > dist - 0.3) & (depth < dist + 0.3))
    with pytest.raises(IndexError):
        render_frame(scene, SMALL, 1)


@pytest.mark.parametrize(
    "cfg, n, match",
    [
        (SceneConfig(n_targets=(3, 1)), 2, "n_targets"),
        (SceneConfig(distance_m=(-1.0, 2.0)), 2, "distance_m"),
        (SceneConfig(lod=5), 2, "lod"),
        (SceneConfig(), 0, "n_frames"),
    ],
)
def test_impossible_configs_are_refused_clearly(cfg, n, match):
    with pytest.raises(ValueError, match=match):
        sample_scene(0, cfg, n, SMALL)
