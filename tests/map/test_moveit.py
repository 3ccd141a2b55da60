"""MoveIt planning-scene exports: SolidPrimitive conventions, round trips, bad files."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from map_fixtures import all_classes_map, pose

from orbitsight.catalog.primitives import Box, Cone, Cylinder, Sphere
from orbitsight.map.export import write_scene
from orbitsight.map.lod import object_model
from orbitsight.map.moveit import (
    PlanningSceneError,
    SolidShape,
    _f,
    matrix_from_quat,
    parse_scene_text,
    planning_scene_yaml,
    primitive_shape,
    read_planning_scene,
    scene_objects,
    scene_text,
)
from orbitsight.map.types import SceneMap

TOL = {"surface": 1e-9, "roundtrip": 1e-12}
"""Reconstructed MoveIt shape surfaces vs the catalog SDF; values through the files."""


@pytest.fixture(scope="module")
def scene() -> SceneMap:
    return all_classes_map()


def moveit_surface(shape: SolidShape, n: int, rng) -> np.ndarray:
    """(n, 3) points on the MoveIt shape's surface, in its own frame (shape_msgs conventions)."""
    d = shape.dimensions
    th = rng.uniform(0, 2 * np.pi, n)
    if shape.kind == "box":
        p = rng.uniform(-1, 1, (n, 3))
        face = rng.integers(0, 3, n)
        p[np.arange(n), face] = np.sign(rng.uniform(-1, 1, n))
        return p * d / 2
    if shape.kind == "sphere":
        v = rng.normal(size=(n, 3))
        return d[0] * v / np.linalg.norm(v, axis=1, keepdims=True)
    h, r = d
    cap = rng.uniform(size=n) < 0.3
    rho = np.where(cap, r * np.sqrt(rng.uniform(size=n)), r)
    if shape.kind == "cylinder":  # centred, along z
        z = np.where(cap, np.sign(rng.uniform(-1, 1, n)) * h / 2, rng.uniform(-h / 2, h / 2, n))
    else:  # cone: tip at +h/2 on z, base disc of radius r at -h/2
        s = rng.uniform(size=n)
        rho = np.where(cap, rho, s * r)
        z = np.where(cap, -h / 2, h / 2 - s * h)
    return np.stack([rho * np.cos(th), rho * np.sin(th), z], axis=1)


def to_world(shape: SolidShape, p_shape: np.ndarray) -> np.ndarray:
    return p_shape @ matrix_from_quat(shape.quat_xyzw).T + shape.position


@pytest.mark.parametrize("lod", [0, 1, 2])
def test_every_exported_primitive_lies_on_the_replacing_model(scene, lod):
    rng = np.random.default_rng(lod)
    objects = scene_objects(scene, lod)
    for obj, co in zip(scene.objects, objects, strict=False):
        parts = object_model(obj, lod).parts
        assert co.id == f"{obj.class_name}_{obj.id}" and len(co.shapes) == len(parts)
        R, t = obj.T_world_obj[:3, :3], obj.T_world_obj[:3, 3]
        for part, shape in zip(parts, co.shapes, strict=True):
            assert shape.kind == part.primitive.kind
            p_obj = (to_world(shape, moveit_surface(shape, 300, rng)) - t) @ R
            assert np.abs(part.primitive.sdf(p_obj)).max() < TOL["surface"], part.name


@pytest.mark.parametrize("prim", [
    Cone(0.2, 0.5, apex=(0.1, -0.2, 0.3), axis=(0, 0, 1)),
    Cone(0.1, 0.3, apex=(0.0, 0.4, 0.0), axis=(-1, 0, 0)),
    Cone(0.1, 0.3, apex=(0.0, 0.0, 0.0), axis=(0, 0, -1)),
    Cylinder(0.05, 0.4, axis=(0, -1, 0), center=(0.3, 0, 0)),
    Cylinder(0.05, 0.4, axis=(1, 0, 0), center=(0, 0.1, 0)),
    Cylinder(0.05, 0.4, axis=(0, 0, -1), center=(0, 0, 0.2)),
    Box((0.1, 0.2, 0.3), (0.5, 0.0, -0.1)), Sphere(0.2, (0.0, 0.3, 0.1)),
])
def test_axis_and_apex_conventions(prim):
    rng = np.random.default_rng(7)
    T = pose((0.4, -1.1, 2.0), (1.0, -2.0, 0.5))
    shape = primitive_shape(prim, T)
    p_obj = (to_world(shape, moveit_surface(shape, 500, rng)) - T[:3, 3]) @ T[:3, :3]
    assert np.abs(prim.sdf(p_obj)).max() < TOL["surface"]
    if prim.kind == "cone":  # MoveIt's tip (+z) is the catalog apex
        tip = to_world(shape, np.array([[0, 0, prim.h / 2]]))
        np.testing.assert_allclose((tip - T[:3, 3]) @ T[:3, :3], [prim.apex], atol=1e-12)
        assert list(shape.dimensions) == [prim.h, prim.r]
    if prim.kind == "cylinder":
        assert list(shape.dimensions) == [prim.h, prim.r]


def test_obstacles_are_boxes_from_their_oriented_box(scene):
    objects = scene_objects(scene)
    co = objects[-1]
    assert co.id == "obstacle_11" and [s.kind for s in co.shapes] == ["box"]
    obs = scene.obstacles[1]
    np.testing.assert_allclose(co.shapes[0].dimensions, obs.size)
    np.testing.assert_allclose(co.shapes[0].position, obs.T_world_box[:3, 3])
    np.testing.assert_allclose(matrix_from_quat(co.shapes[0].quat_xyzw),
                               obs.T_world_box[:3, :3], atol=1e-12)


def _same(a, b):
    assert [o.id for o in a] == [o.id for o in b]
    for oa, ob in zip(a, b, strict=True):
        assert [s.kind for s in oa.shapes] == [s.kind for s in ob.shapes]
        for sa, sb in zip(oa.shapes, ob.shapes, strict=True):
            np.testing.assert_allclose(sb.dimensions, sa.dimensions, atol=TOL["roundtrip"])
            np.testing.assert_allclose(sb.position, sa.position, atol=TOL["roundtrip"])
            np.testing.assert_allclose(matrix_from_quat(sb.quat_xyzw),
                                       matrix_from_quat(sa.quat_xyzw), atol=TOL["roundtrip"])
            np.testing.assert_allclose(sb.color, sa.color, atol=1e-12)
        assert [n for n, _, _ in oa.subframes] == [n for n, _, _ in ob.subframes]
        for (_, pa, _), (_, pb, _) in zip(oa.subframes, ob.subframes, strict=True):
            np.testing.assert_allclose(pb, pa, atol=TOL["roundtrip"])


@pytest.mark.parametrize("fname", ["planning_scene.yaml", "scene.scene"])
def test_planning_scene_files_round_trip(tmp_path, scene, fname):
    paths = write_scene(scene, tmp_path, lod=2)
    _same(scene_objects(scene, 2), read_planning_scene(paths[fname]))


def test_yaml_is_a_planning_scene_diff_in_json_compatible_yaml(tmp_path, scene):
    text = write_scene(scene, tmp_path)["planning_scene.yaml"].read_text()
    msg = json.loads("\n".join(ln for ln in text.splitlines() if not ln.startswith("#")))
    assert msg["is_diff"] is True and msg["name"] == "orbitsight"
    co = msg["world"]["collision_objects"][0]
    assert co["header"]["frame_id"] == "world" and co["id"] == "oru_box_1"
    assert co["operation"] == 0 and [p["type"] for p in co["primitives"]] == [1] * 4 + [3, 3]
    assert set(co["primitive_poses"][0]["orientation"]) == {"x", "y", "z", "w"}
    # floats keep a '.' so YAML 1.1 readers (PyYAML) see floats, not strings
    assert _f(1e-05) == "1.0e-05" and _f(2.0) == "2.0" and _f(-3e20) == "-3.0e+20"
    assert not re.search(r"[0-9]e[-+]", text.replace(".0e", ""))


def test_scene_text_grammar(scene):
    text = scene_text(scene_objects(SceneMap(1, scene.objects[4:5], []), 2))
    lines = text.splitlines()
    # name, '* id', object pose (2 lines), shape count, shapes (5 lines each), subframes, '.'
    assert lines[:5] == ["orbitsight", "* antenna_dish_5", "0 0 0", "0 0 0 1", "4"]
    assert lines[5] == "cone" and lines[-1] == "."
    r, length = map(float, lines[6].split())  # text order: radius length
    D = scene.objects[4].params["D"]
    assert (r, length) == (pytest.approx(D / 2), pytest.approx(0.15 * D))


def test_old_scene_format_without_object_pose_reads():
    text = "old\n* thing\n1\nbox\n1 2 3\n0.5 0 0\n0 0 0 1\n0 0 0 0\n.\n"
    name, objects = parse_scene_text(text)
    assert name == "old" and objects[0].id == "thing"
    np.testing.assert_allclose(objects[0].shapes[0].dimensions, [1, 2, 3])
    np.testing.assert_allclose(objects[0].shapes[0].position, [0.5, 0, 0])


@pytest.mark.parametrize("text, message", [
    ("s\n* a\n0 0 0\n0 0 0 1\n1\nbox\n1 2 3\n", r"x.scene: unexpected end of file"),
    ("s\n* a\n0 0 0\n0 0 0 1\n1\nmesh\n", r"x.scene:6: .*unsupported shape 'mesh'"),
    ("s\n* a\n0 0 0\n0 0 0 1\n1\nbox\n1 two 3\n", r"x.scene:7: .*expected 3 numbers"),
    ("s\n* a\n0 0 0\n0 0 0 1\nmany\n", r"x.scene:5: .*expected a count"),
    ("s\n* a\n0 0 0\n0 0 0 0\n0\n0\n.\n", r"x.scene:4: .*not all zero"),
    ("s\n# a\n.\n", r"x.scene:2: object marker: '# a' is neither"),
    ("", r"x.scene: empty file"),
])
def test_bad_scene_text_names_file_and_line(tmp_path, text, message):
    p = tmp_path / "x.scene"
    p.write_text(text)
    with pytest.raises(PlanningSceneError, match=message):
        read_planning_scene(p)


def test_bad_planning_scene_yaml(tmp_path, scene):
    p = tmp_path / "ps.yaml"
    with pytest.raises(PlanningSceneError, match="ps.yaml: cannot read"):
        read_planning_scene(p)
    p.write_text("{not json")
    with pytest.raises(PlanningSceneError, match="ps.yaml: line 1"):
        read_planning_scene(p)
    p.write_text('{"name": "x"}')
    with pytest.raises(PlanningSceneError, match="no world.collision_objects"):
        read_planning_scene(p)
    msg = json.loads("\n".join(ln for ln in planning_scene_yaml(scene_objects(scene)).splitlines()
                               if not ln.startswith("#")))
    msg["world"]["collision_objects"][0]["primitive_poses"].pop()
    p.write_text(json.dumps(msg))
    with pytest.raises(PlanningSceneError, match=r"collision_objects\[0\]: 6 primitives but 5"):
        read_planning_scene(p)
    msg["world"]["collision_objects"][1]["header"]["frame_id"] = "camera"
    msg["world"]["collision_objects"].pop(0)
    p.write_text(json.dumps(msg))
    with pytest.raises(PlanningSceneError, match=r"\[0\]\.header\.frame_id: expected 'world'"):
        read_planning_scene(p)
