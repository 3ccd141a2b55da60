"""scene.json (schema), scene.glb and the level of detail of the exports."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from map_fixtures import all_classes_map, map_object, pose

from orbitsight.catalog import get_template
from orbitsight.catalog.contract import CONTRACT
from orbitsight.errors import OrbitsightError
from orbitsight.map.export import (
    OCCUPANCY_FILE,
    OUTPUT_FILES,
    SceneValidationError,
    load_schema,
    read_scene,
    scene_dict,
    scene_glb,
    validate_scene,
    write_scene,
)
from orbitsight.map.lod import (
    CLASS_COLOURS,
    OBSTACLE_COLOUR,
    MapGeometryError,
    lod_margin,
    object_mesh_world,
    object_model,
    obstacle_mesh_world,
)
from orbitsight.map.types import MapObstacle, SceneMap
from orbitsight.map.voxel import VoxelConfig, VoxelMap

TOL = {"xyz": 1e-9, "bounds": 1e-6}
"""Tolerances: coordinates written with 9 decimals; mesh bounds after a GLB round trip."""


@pytest.fixture(scope="module")
def scene() -> SceneMap:
    return all_classes_map()


@pytest.fixture(scope="module")
def data(scene) -> dict:
    return scene_dict(scene)


# ---- scene.json ----

def test_scene_dict_has_the_formats_md_fields_and_validates(data, scene):
    assert data["frame_of_reference"] == "world" and data["frames_processed"] == 60
    assert [o["id"] for o in data["objects"]] == [o.id for o in scene.objects]
    for o in data["objects"]:
        assert {"id", "class", "score", "observations", "params", "T_world_obj",
                "keypoints"} <= set(o)
        assert o["T_world_obj"][3] == [0, 0, 0, 1]
    for o in data["obstacles"]:
        assert {"id", "points", "obb"} <= set(o) and {"T_world_box", "size"} <= set(o["obb"])
    assert validate_scene(data) is data
    json.dumps(data, allow_nan=False)  # strict JSON: no NaN anywhere


def test_keypoints_are_every_template_keypoint_in_the_world_frame(data, scene):
    for entry, obj in zip(data["objects"], scene.objects, strict=True):
        model = object_model(obj, 2)
        T = obj.T_world_obj
        assert list(entry["keypoints"]) == list(model.keypoint_names)
        expect = model.keypoints @ T[:3, :3].T + T[:3, 3]
        got = np.array([entry["keypoints"][n]["xyz"] for n in model.keypoint_names])
        np.testing.assert_allclose(got, expect, atol=TOL["xyz"])
        assert [entry["keypoints"][n]["function"] for n in model.keypoint_names] == list(
            model.keypoint_functions)


@pytest.mark.parametrize("class_name, keypoint, normal_obj", [
    ("oru_box", "handle", (0, 0, 1)), ("grapple_fixture", "knob", (0, 0, 1)),
    ("handrail", "grip", (0, 0, 1)), ("oru_box", "connector", (1, 0, 0)),
    ("oru_box", "button", (0, 0, 1)), ("fuel_tank", "valve", (0, 0, 1)),
    ("fuel_tank", "feed_port", (1, 0, 0)),
])
def test_approach_is_the_outward_normal_in_the_world(data, scene, class_name, keypoint,
                                                     normal_obj):
    k = [o.class_name for o in scene.objects].index(class_name)
    approach = np.array(data["objects"][k]["keypoints"][keypoint]["approach"])
    np.testing.assert_allclose(approach, scene.objects[k].T_world_obj[:3, :3] @ normal_obj,
                               atol=1e-8)


def test_keypoints_and_approach_do_not_depend_on_the_lod(data, scene):
    coarse = scene_dict(scene, lod=0)
    assert [o["keypoints"] for o in coarse["objects"]] == [o["keypoints"] for o in data["objects"]]


def test_obstacle_hull_is_written_only_where_there_is_one(data, scene):
    hull, box = data["obstacles"]
    assert len(hull["hull"]["faces"]) == len(scene.obstacles[0].hull_faces)
    np.testing.assert_allclose(hull["hull"]["vertices"], scene.obstacles[0].hull_vertices,
                               atol=TOL["xyz"])
    assert "hull" not in box and box["points"] == []


def test_corners_mounts_and_hinges_have_no_approach(data):
    for o in data["objects"]:
        for kp in o["keypoints"].values():
            if kp["function"] in ("corner", "mount", "hinge", "center", "apex"):
                assert "approach" not in kp


def test_nan_std_is_written_as_null():
    obj = map_object(1, "oru_box", pose())
    obj.pose_std = np.full(6, np.nan)
    d = scene_dict(SceneMap(1, [obj], []))
    assert d["objects"][0]["pose_std"] == [None] * 6
    validate_scene(d)


def test_schema_names_every_class_parameter_and_keypoint_of_the_contract():
    blocks = load_schema()["$defs"]["object"]["allOf"]
    by_class = {b["if"]["properties"]["class"]["const"]: b["then"]["properties"] for b in blocks}
    assert set(by_class) == set(CONTRACT)
    for name, c in CONTRACT.items():
        assert by_class[name]["params"]["required"] == [p[0] for p in c.params]
        kps = by_class[name]["keypoints"]
        assert kps["required"] == [k for k, _ in c.keypoints]
        assert {k: v["properties"]["function"]["const"] for k, v in kps["properties"].items()} \
            == dict(c.keypoints)


def _broken(data, change):
    d = json.loads(json.dumps(data))
    change(d)
    return d


@pytest.mark.parametrize("change, path", [
    (lambda d: d.update(frame_of_reference="camera"), "$.frame_of_reference"),
    (lambda d: d.pop("obstacles"), "$"),
    (lambda d: d["objects"][0]["T_world_obj"].__setitem__(3, [0, 0, 1, 1]),
     "$.objects[0].T_world_obj[3][2]"),
    (lambda d: d["objects"][0]["T_world_obj"][1].pop(), "$.objects[0].T_world_obj[1]"),
    (lambda d: d["objects"][1]["keypoints"].pop("hinge_a"), "$.objects[1].keypoints"),
    (lambda d: d["objects"][0]["keypoints"]["handle"].update(function="corner"),
     "$.objects[0].keypoints.handle.function"),
    (lambda d: d["objects"][0]["keypoints"]["c000"].update(xyz=[1, 2]),
     "$.objects[0].keypoints.c000.xyz"),
    (lambda d: d["objects"][0]["params"].pop("L"), "$.objects[0].params"),
    (lambda d: d["objects"][0]["params"].update(L=0.9), "$.objects[0].params.L"),
    (lambda d: d["objects"][0].update({"class": "satellite"}), "$.objects[0].class"),
    (lambda d: d["objects"][0].update(score="high"), "$.objects[0].score"),
    (lambda d: d["obstacles"][0]["obb"]["size"].append(1.0), "$.obstacles[0].obb.size"),
    (lambda d: d["obstacles"][0]["points"].append([0, 0]), "$.obstacles[0].points[40]"),
])
def test_schema_rejects_and_names_the_json_path(data, change, path):
    with pytest.raises(SceneValidationError) as e:
        validate_scene(_broken(data, change), name="out/scene.json")
    assert str(e.value).startswith(f"out/scene.json: {path}:"), str(e.value)


def test_extras_are_allowed(data):
    validate_scene(_broken(data, lambda d: d["objects"][0].update(my_extra={"a": 1})))


def test_duplicate_ids_are_rejected(data, scene):
    d = _broken(data, lambda d: d["obstacles"][0].update(id=1))
    with pytest.raises(SceneValidationError, match=r"\$\.obstacles\[0\]\.id: id 1 already used"):
        validate_scene(d)
    bad = SceneMap(1, [scene.objects[0]], [MapObstacle(1, np.zeros((0, 3)), np.eye(4),
                                                       np.ones(3), np.zeros((0, 3)),
                                                       np.zeros((0, 3), int))])
    with pytest.raises(MapGeometryError, match="map id 1 is used twice"):
        scene_dict(bad)


def test_validate_file_errors_name_the_file(tmp_path, data):
    with pytest.raises(SceneValidationError, match="missing.json: cannot read"):
        validate_scene(tmp_path / "missing.json")
    p = tmp_path / "scene.json"
    p.write_text('{"frame_of_reference": "world",\n "objects": [}')
    with pytest.raises(SceneValidationError, match=r"scene.json: line 2 column .*malformed JSON"):
        validate_scene(p)
    p.write_text(json.dumps(data))
    assert validate_scene(p)["frames_processed"] == 60


@pytest.mark.parametrize("mutate, message", [
    (lambda o: setattr(o, "T_world_obj", np.eye(3)), "T_world_obj: must be a finite 4x4"),
    (lambda o: setattr(o, "T_world_obj", np.diag([1.0, 1.0, -1.0, 1.0])), "not a proper"),
    (lambda o: o.params.update(L=2.0), "parameter L = 2.0 outside"),
    (lambda o: setattr(o, "class_name", "satellite"), "map object 1 .'satellite'."),
])
def test_bad_map_objects_raise_clear_errors(mutate, message):
    obj = map_object(1, "oru_box", pose())
    mutate(obj)
    with pytest.raises(MapGeometryError, match=message):
        scene_dict(SceneMap(1, [obj], []))


@pytest.mark.parametrize("lod", [-1, 3, 1.0, True, "2"])
def test_bad_lod_is_rejected(scene, lod):
    with pytest.raises(MapGeometryError, match="lod must be 0, 1 or 2"):
        scene_dict(scene, lod=lod)


# ---- write_scene ----

def test_write_scene_writes_every_file_and_json_validates(tmp_path, scene):
    paths = write_scene(scene, tmp_path / "run", lod=1)
    assert list(paths) == list(OUTPUT_FILES)
    assert all(p.is_file() and p.parent == tmp_path / "run" for p in paths.values())
    data = validate_scene(paths["scene.json"])
    assert data["lod"] == 1 and all(o["lod"] == 1 for o in data["objects"])
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == sorted(OUTPUT_FILES)


def test_write_scene_leaves_nothing_half_written(tmp_path, scene):
    out = tmp_path / "run"
    write_scene(scene, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    bad = SceneMap(5, [map_object(1, "oru_box", pose(), params={"L": 0.9, "W": 0.3,
                                                               "H": 0.2})], [])
    with pytest.raises(MapGeometryError, match="outside the allowed range"):
        write_scene(bad, out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_empty_map_exports(tmp_path):
    paths = write_scene(SceneMap(frames_processed=3), tmp_path)
    assert validate_scene(paths["scene.json"])["objects"] == []
    loaded = trimesh.load(paths["scene.glb"])
    assert len(loaded.geometry) == 0


# ---- scene.glb ----

def test_glb_loads_back_with_names_bounds_and_colours(tmp_path, scene):
    path = tmp_path / "scene.glb"
    path.write_bytes(scene_glb(scene, lod=2))
    loaded = trimesh.load(path)
    names = ["oru_box_1", "solar_panel_2", "fuel_tank_3", "grapple_fixture_4",
             "antenna_dish_5", "handrail_6", "obstacle_10", "obstacle_11"]
    assert sorted(loaded.geometry) == sorted(names)
    assert sorted(loaded.graph.nodes_geometry) == sorted(names)
    world = [object_mesh_world(o, 2) for o in scene.objects] + [
        obstacle_mesh_world(o) for o in scene.obstacles]
    lo = np.min([m.bounds[0] for m in world], axis=0)
    hi = np.max([m.bounds[1] for m in world], axis=0)
    np.testing.assert_allclose(loaded.bounds, [lo, hi], atol=TOL["bounds"])
    for obj in scene.objects:
        g = loaded.geometry[f"{obj.class_name}_{obj.id}"]
        assert tuple(g.visual.material.baseColorFactor) == CLASS_COLOURS[obj.category_id]
        T, _ = loaded.graph[f"{obj.class_name}_{obj.id}"]
        np.testing.assert_allclose(T, obj.T_world_obj, atol=1e-6)
    assert tuple(loaded.geometry["obstacle_10"].visual.material.baseColorFactor) == \
        OBSTACLE_COLOUR


# ---- level of detail ----

def test_lod_zero_is_coarser_and_lod_two_is_full(scene):
    for obj in scene.objects:
        n = [len(object_model(obj, lod).parts) for lod in (0, 1, 2)]
        assert n[0] <= n[1] <= n[2]
        assert n[2] == len(get_template(obj.class_name).part_specs)
    oru = scene.objects[0]
    assert [len(object_model(oru, lod).parts) for lod in (0, 1, 2)] == [1, 4, 6]
    glb = [trimesh.load(trimesh.util.wrap_as_stream(scene_glb(scene, lod)), file_type="glb")
           for lod in (0, 2)]
    assert len(glb[0].geometry["oru_box_1"].faces) < len(glb[1].geometry["oru_box_1"].faces)


def test_lod_margin_pads_the_coarse_model_to_bound_the_full_one(scene):
    oru = scene.objects[0]
    H = oru.params["H"]
    # the handle bar's top is 0.08 m above the body's face
    assert lod_margin(oru, 0) == pytest.approx(0.08, abs=1.2e-3)
    assert lod_margin(oru, 2) == 0.0
    assert lod_margin(scene.objects[5], 0) == 0.0  # handrail: every part is lod 0
    full = object_model(oru, 2).mesh()
    assert object_model(oru, 0).sdf(full.vertices).max() <= lod_margin(oru, 0)
    assert full.bounds[1, 2] == pytest.approx(H / 2 + 0.08)


# ---- read_scene and occupancy.npz ----

def _voxels() -> VoxelMap:
    vm = VoxelMap(VoxelConfig(voxel_m=0.05, pixel_step=1))
    pts = np.array([[0.11, 0.21, 1.01], [0.32, 0.21, 1.01], [-0.39, 0.01, 2.01]])
    for _ in range(2):
        vm.integrate(pts.reshape(1, 3, 3), np.eye(4))
    assert len(vm.occupied_points()) == 3
    return vm


def _with_voxels(scene: SceneMap) -> SceneMap:
    return SceneMap(scene.frames_processed, scene.objects, scene.obstacles, _voxels())


def test_read_scene_gives_back_the_map_the_queries_take(tmp_path, scene):
    from orbitsight.map.query import MapQuery

    full = _with_voxels(scene)
    paths = write_scene(full, tmp_path / "run", lod=2)
    assert list(paths) == [*OUTPUT_FILES, OCCUPANCY_FILE]
    back = read_scene(paths["scene.json"])
    assert back.frames_processed == scene.frames_processed
    assert [(o.id, o.class_name, o.observations) for o in back.objects] == [
        (o.id, o.class_name, o.observations) for o in scene.objects]
    assert [o.id for o in back.obstacles] == [o.id for o in scene.obstacles]
    rng = np.random.default_rng(2)
    pts = rng.uniform(-1.5, 1.5, size=(200, 3)) + [0.0, 0.0, 2.0]
    # scene.json keeps 9 decimals, so the distances agree to far below a micrometre
    np.testing.assert_allclose(MapQuery(back).distance(pts), MapQuery(scene).distance(pts),
                               atol=1e-7)
    with_voxels = MapQuery(full, occupancy=True).distance(pts)
    assert (with_voxels < MapQuery(scene).distance(pts) - 1e-3).any()  # the voxels count
    np.testing.assert_allclose(MapQuery(back, occupancy=True).distance(pts), with_voxels,
                               atol=1e-7)
    assert np.array_equal(back.free_space.keys, full.free_space.keys)
    assert back.free_space.cfg == full.free_space.cfg


def test_a_map_without_voxels_removes_an_earlier_runs_occupancy(tmp_path, scene):
    out = tmp_path / "run"
    write_scene(_with_voxels(scene), out)
    assert (out / OCCUPANCY_FILE).is_file()
    write_scene(scene, out)
    assert not (out / OCCUPANCY_FILE).exists()
    assert read_scene(out / "scene.json").free_space is None


def test_read_scene_names_a_bad_file(tmp_path, scene):
    paths = write_scene(scene, tmp_path / "run")
    (tmp_path / "run" / OCCUPANCY_FILE).write_bytes(b"not an npz")
    with pytest.raises(OrbitsightError, match=r"occupancy\.npz: not a voxel map"):
        read_scene(paths["scene.json"])
    with pytest.raises(SceneValidationError, match="nope.json: cannot read"):
        read_scene(tmp_path / "nope.json")


@pytest.mark.parametrize(("field", "cls", "names"), [
    ("lower_bounds", "solar_panel", ("L",)),  # a side never seen
    ("unmeasured", "antenna_dish", ("F",)),  # a boom never measured
])
def test_bounded_or_unmeasured_parameters_are_written_validated_and_read_back(
        tmp_path, field, cls, names):
    """scene.json names the parameters a map object holds as lower bounds or guesses."""
    from dataclasses import replace

    obj = replace(map_object(1, cls, pose()), **{field: names})
    data = scene_dict(SceneMap(3, [obj], []))
    assert data["objects"][0][field] == list(names)
    assert validate_scene(data) is data
    bad = json.loads(json.dumps(data))
    bad["objects"][0][field] = names[0]
    with pytest.raises(SceneValidationError):
        validate_scene(bad)
    paths = write_scene(SceneMap(3, [obj], []), tmp_path / "run")
    assert getattr(read_scene(paths["scene.json"]).objects[0], field) == names


def test_an_undecided_object_is_exported_as_its_lod0_shell_with_its_keypoints_named(tmp_path):
    """A solar panel whose hinge side no frame decided (``MapObject.undecided``): every
    export gives its lod-0 plate at any lod asked for (the hinge would be on a guessed
    side), scene.json names the keypoints the half turn moves (all six: the corners swap
    places, the hinges go to the other end) and the turn, validates and reads back; the
    MoveIt scene has no subframes for it; the conservative distance query pads the
    plate by the hinge's reach."""
    from dataclasses import replace

    from orbitsight.map.moveit import object_collision
    from orbitsight.map.query import MapQuery

    obj = replace(map_object(1, "solar_panel", pose()), undecided="hinge side")
    decided = map_object(2, "solar_panel", pose(t=(3.0, 0.0, 0.0)))
    scene = SceneMap(3, [obj, decided], [])
    data = validate_scene(scene_dict(scene, lod=2))
    a, b = data["objects"]
    assert a["undecided"] == "hinge side" and a["lod"] == 0 and b["lod"] == 2
    assert "undecided" not in b
    assert all(kp["decided"] is False for kp in a["keypoints"].values())
    assert all("decided" not in kp for kp in b["keypoints"].values())
    from orbitsight.map.types import UNDECIDED_TURNS

    enum = load_schema()["$defs"]["object"]["properties"]["undecided"]["enum"]
    assert sorted(enum) == sorted(UNDECIDED_TURNS)
    bad = json.loads(json.dumps(data))
    bad["objects"][0]["undecided"] = "roll"
    with pytest.raises(SceneValidationError):
        validate_scene(bad)
    paths = write_scene(scene, tmp_path / "run", lod=2)
    assert read_scene(paths["scene.json"]).objects[0].undecided == "hinge side"
    glb = trimesh.load(paths["scene.glb"], force="scene")
    shell = object_model(obj, 0).mesh().bounds
    assert np.allclose(glb.geometry["solar_panel_1"].bounds, shell, atol=TOL["bounds"])
    assert len(object_collision(obj, 2).shapes) == 1 and not object_collision(obj, 2).subframes
    assert object_collision(decided, 2).subframes
    far = np.array([[-obj.params["L"] / 2 - 0.05, 0.0, 0.0]])  # 5 cm past the plate's -x end
    d = MapQuery(SceneMap(3, [obj], []), lod=2, conservative=True).distance(far)[0]
    assert d < 0.05 - 0.03, d  # the hinge's 4 cm reach taken off, whichever side it is on
