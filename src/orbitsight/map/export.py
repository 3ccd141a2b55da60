"""What the map hands to the outside: scene.json, scene.glb and the planning-scene files.

    from orbitsight.map.export import read_scene, write_scene
    paths = write_scene(scene_map, out_dir, lod=2)   # {"scene.json": Path, ...}
    scene_map = read_scene(out_dir / "scene.json")  # and occupancy.npz beside it, if any

``scene.json`` follows shared/spec/formats.md exactly and validates against the
JSON Schema ``scene.schema.json`` shipped beside this module (draft 2020-12);
the extras it adds are listed in docs/map.md.  ``scene.glb`` holds each replacing
model at the chosen lod, placed by its node transform (T_world_obj) and coloured
by class (``CLASS_COLOURS``), and each obstacle's convex hull.  The planning-scene
files come from map/moveit.py.  Every file is assembled in memory first and
renamed into place whole, so a failure leaves no half-written file.  A map with a
voxel map (``SceneMap.free_space``) also gets ``occupancy.npz`` (``VoxelMap.npz_bytes``),
which formats.md does not define: the occupied, free and unknown space that
``MapQuery(occupancy=True)`` asks.  ``read_scene`` turns the files back into the
``SceneMap`` the queries take.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from functools import lru_cache
from pathlib import Path

import jsonschema
import numpy as np
import trimesh

from orbitsight.catalog import get_template
from orbitsight.errors import OrbitsightError
from orbitsight.io.recording import atomic_path
from orbitsight.map.lod import (
    OBSTACLE_COLOUR,
    MapGeometryError,
    check_lod,
    class_colour,
    object_label,
    object_model,
    object_pose,
    obstacle_box,
    obstacle_label,
    obstacle_mesh_world,
    shown_lod,
    world_keypoints,
)
from orbitsight.map.moveit import planning_scene_yaml, scene_objects, scene_text
from orbitsight.map.types import MapObject, MapObstacle, SceneMap
from orbitsight.map.voxel import VoxelMap

SCHEMA_PATH = Path(__file__).with_name("scene.schema.json")
"""The JSON Schema scene.json validates against (package data)."""

DECIMALS = 9
"""Decimal places of every coordinate written to scene.json (nanometres)."""

OUTPUT_FILES = ("scene.json", "scene.glb", "planning_scene.yaml", "scene.scene")
"""Files ``write_scene`` writes, in order."""

OCCUPANCY_FILE = "occupancy.npz"
"""The voxel map beside the scene files, when the map has one."""


class SceneValidationError(OrbitsightError, ValueError):
    """scene.json (a file or a dict) does not follow formats.md / scene.schema.json."""


def _num(x: float, what: str) -> float:
    v = float(x)
    if not math.isfinite(v):
        raise MapGeometryError(f"{what}: not a finite number ({x!r})")
    return round(v, DECIMALS)


def _opt(x: float) -> float | None:
    """A rounded number, or None for NaN (JSON has no NaN)."""
    v = float(x)
    return round(v, DECIMALS) if math.isfinite(v) else None


def _arr(a, what: str) -> list:
    a = np.asarray(a, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise MapGeometryError(f"{what}: contains non-finite values")
    return np.round(a, DECIMALS).tolist()


def _pose(T: np.ndarray) -> list:
    out = np.round(np.asarray(T, dtype=np.float64)[:3], DECIMALS).tolist()
    return out + [[0, 0, 0, 1]]


def object_dict(obj: MapObject, lod: int = 2) -> dict:
    """One ``objects`` entry of scene.json (formats.md fields first, then extras)."""
    T = object_pose(obj)
    lod = shown_lod(obj, lod)
    model = object_model(obj, lod)
    keypoints = {}
    for kp in world_keypoints(obj):
        entry = {"xyz": _arr(kp.xyz_world, f"object {obj.id} keypoint {kp.name}"),
                 "function": kp.function}
        if kp.approach_world is not None:
            entry["approach"] = _arr(kp.approach_world, f"object {obj.id} approach")
        if not kp.decided:  # the object's undecided turn may put it elsewhere
            entry["decided"] = False
        keypoints[kp.name] = entry
    return {
        "id": int(obj.id),
        "class": obj.class_name,
        "score": _num(obj.score, f"object {obj.id} score"),
        "observations": int(obj.observations),
        "params": dict(model.params),
        "T_world_obj": _pose(T),
        "keypoints": keypoints,
        "category_id": int(model.template.category_id),
        "lod": int(lod),
        "pose_std": [_opt(v) for v in np.asarray(obj.pose_std, dtype=np.float64).reshape(-1)],
        "param_std": {k: _opt(v) for k, v in obj.param_std.items()},
        "first_frame": int(obj.first_frame),
        "last_frame": int(obj.last_frame),
        "moving": bool(obj.moving),
        "lower_bounds": list(obj.lower_bounds),
        "unmeasured": list(obj.unmeasured),
        **({"undecided": obj.undecided} if obj.undecided else {}),
    }


def obstacle_dict(obs: MapObstacle) -> dict:
    """One ``obstacles`` entry of scene.json (formats.md fields, then extras; ``hull``
    only where the obstacle has one)."""
    T, size = obstacle_box(obs)
    points = np.asarray(obs.points, dtype=np.float64).reshape(-1, 3)
    out = {
        "id": int(obs.id),
        "points": _arr(points, f"obstacle {obs.id} points"),
        "obb": {"T_world_box": _pose(T), "size": _arr(size, f"obstacle {obs.id} size")},
        "observations": int(obs.observations),
        "first_frame": int(obs.first_frame),
        "last_frame": int(obs.last_frame),
    }
    if len(np.asarray(obs.hull_faces).reshape(-1, 3)) >= 4:  # else the box stands in
        hull = obstacle_mesh_world(obs)
        out["hull"] = {"vertices": _arr(hull.vertices, f"obstacle {obs.id} hull"),
                       "faces": np.asarray(hull.faces, dtype=np.int64).tolist()}
    return out


def _check_ids(scene: SceneMap) -> None:
    seen: dict[int, str] = {}
    for what, item in [("object", o) for o in scene.objects] + [
            ("obstacle", o) for o in scene.obstacles]:
        i = int(item.id)
        if i in seen:
            raise MapGeometryError(f"map id {i} is used twice ({seen[i]} and {what}); ids "
                                   f"must be unique across objects and obstacles")
        seen[i] = what


def scene_dict(scene: SceneMap, lod: int = 2) -> dict:
    """scene.json as a dict: formats.md's fields, keypoints in the world frame, extras."""
    lod = check_lod(lod)
    _check_ids(scene)
    return {
        "frame_of_reference": "world",
        "frames_processed": int(scene.frames_processed),
        "objects": [object_dict(o, lod) for o in scene.objects],
        "obstacles": [obstacle_dict(o) for o in scene.obstacles],
        "lod": lod,
    }


@lru_cache(maxsize=1)
def _validator() -> jsonschema.Draft202012Validator:
    schema = json.loads(SCHEMA_PATH.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def load_schema() -> dict:
    """The scene.json JSON Schema (a copy)."""
    return json.loads(json.dumps(_validator().schema))


def validate_scene(scene: str | Path | Mapping, name: str | None = None) -> dict:
    """Check scene.json (a path or an already-parsed dict) against the schema.

    Returns the parsed dict.  Raises SceneValidationError ``"<file>: <JSON path>:
    <problem>"``, e.g. ``scene.json: $.objects[0].T_world_obj[3]: [0, 0, 1, 1] ...``;
    also for duplicate ids across objects and obstacles.
    """
    if isinstance(scene, str | Path):
        path = Path(scene)
        label = name or str(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise SceneValidationError(f"{label}: cannot read ({exc.strerror})") from None
        except UnicodeDecodeError as exc:
            raise SceneValidationError(f"{label}: not UTF-8 text ({exc.reason})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SceneValidationError(f"{label}: line {exc.lineno} column {exc.colno}: "
                                       f"malformed JSON: {exc.msg}") from None
    else:
        data, label = scene, name or "scene.json"
    errors = list(_validator().iter_errors(data))
    if errors:
        err = jsonschema.exceptions.best_match(errors)
        more = f" (and {len(errors) - 1} more problems)" if len(errors) > 1 else ""
        raise SceneValidationError(f"{label}: {err.json_path}: {err.message}{more}")
    ids: dict[int, str] = {}
    for key in ("objects", "obstacles"):
        for i, item in enumerate(data[key]):
            where = f"$.{key}[{i}].id"
            if item["id"] in ids:
                raise SceneValidationError(f"{label}: {where}: id {item['id']} already used "
                                           f"at {ids[item['id']]}")
            ids[item["id"]] = where
    return data


def _glb_empty() -> bytes:
    """A valid glTF 2.0 binary with one empty scene (trimesh refuses to export none)."""
    js = json.dumps({"asset": {"version": "2.0", "generator": "orbitsight"},
                     "scene": 0, "scenes": [{"nodes": []}]}).encode()
    js += b" " * (-len(js) % 4)
    return struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(js)) + struct.pack(
        "<I4s", len(js), b"JSON") + js


def _material(name: str, rgba) -> trimesh.visual.TextureVisuals:
    colour = np.asarray(rgba, dtype=np.float64) / 255.0
    mat = trimesh.visual.material.PBRMaterial(
        name=name, baseColorFactor=colour, metallicFactor=0.0, roughnessFactor=0.8,
        alphaMode="BLEND" if rgba[3] < 255 else "OPAQUE", doubleSided=True)
    return trimesh.visual.TextureVisuals(material=mat)


def scene_trimesh(scene: SceneMap, lod: int = 2) -> trimesh.Scene:
    """The map as a trimesh Scene: nodes ``<class>_<id>`` (model at ``lod``, node transform
    T_world_obj) and ``obstacle_<id>`` (hull, world coordinates)."""
    lod = check_lod(lod)
    _check_ids(scene)
    out = trimesh.Scene()
    for obj in scene.objects:
        model = object_model(obj, shown_lod(obj, lod))
        mesh = model.mesh().copy()
        mesh.visual = _material(obj.class_name, class_colour(model.template.category_id))
        label = object_label(obj)
        out.add_geometry(mesh, node_name=label, geom_name=label, transform=object_pose(obj))
    for obs in scene.obstacles:
        mesh = obstacle_mesh_world(obs).copy()
        mesh.visual = _material("obstacle", OBSTACLE_COLOUR)
        label = obstacle_label(obs)
        out.add_geometry(mesh, node_name=label, geom_name=label)
    return out


def scene_glb(scene: SceneMap, lod: int = 2) -> bytes:
    """scene.glb bytes (glTF 2.0 binary, metres, world frame)."""
    tm = scene_trimesh(scene, lod)
    if not tm.geometry:
        return _glb_empty()
    return tm.export(file_type="glb")


def write_scene(scene: SceneMap, out_dir: Path, lod: int = 2,
                name: str = "orbitsight") -> dict[str, Path]:
    """Write scene.json, scene.glb, planning_scene.yaml and scene.scene into ``out_dir``.

    scene.json is validated against the schema before anything is written; each file
    is renamed into place whole.  Returns file name -> path (``OUTPUT_FILES`` order).
    """
    lod = check_lod(lod)
    out = Path(out_dir)
    data = scene_dict(scene, lod)
    validate_scene(data, name=str(out / "scene.json"))
    objects = scene_objects(scene, lod)
    payload = {
        "scene.json": (json.dumps(data, indent=1) + "\n").encode(),
        "scene.glb": scene_glb(scene, lod),
        "planning_scene.yaml": planning_scene_yaml(objects, name).encode(),
        "scene.scene": scene_text(objects, name).encode(),
    }
    if isinstance(scene.free_space, VoxelMap):
        payload[OCCUPANCY_FILE] = scene.free_space.npz_bytes()
    paths = {}
    for fname in payload:
        path = out / fname
        with atomic_path(path) as tmp:
            tmp.write_bytes(payload[fname])
        paths[fname] = path
    if OCCUPANCY_FILE not in payload:  # an earlier run's voxels must not pass for this map's
        (out / OCCUPANCY_FILE).unlink(missing_ok=True)
    return paths


def _read_object(o: dict) -> MapObject:
    return MapObject(
        id=int(o["id"]), class_name=o["class"],
        category_id=int(o.get("category_id", get_template(o["class"]).category_id)),
        score=float(o["score"]), observations=int(o["observations"]),
        params={k: float(v) for k, v in o["params"].items()},
        T_world_obj=np.asarray(o["T_world_obj"], dtype=np.float64),
        pose_std=np.array([np.nan if v is None else v for v in o.get("pose_std") or
                           [None] * 6], dtype=np.float64),
        param_std={k: np.nan if v is None else float(v)
                   for k, v in (o.get("param_std") or {}).items()},
        first_frame=int(o.get("first_frame", -1)), last_frame=int(o.get("last_frame", -1)),
        moving=bool(o.get("moving", False)),
        lower_bounds=tuple(o.get("lower_bounds", ())),
        unmeasured=tuple(o.get("unmeasured", ())), undecided=str(o.get("undecided", "")))


def _read_obstacle(o: dict) -> MapObstacle:
    hull = o.get("hull") or {"vertices": [], "faces": []}
    return MapObstacle(
        id=int(o["id"]), points=np.asarray(o["points"], dtype=np.float64).reshape(-1, 3),
        T_world_box=np.asarray(o["obb"]["T_world_box"], dtype=np.float64),
        size=np.asarray(o["obb"]["size"], dtype=np.float64),
        hull_vertices=np.asarray(hull["vertices"], dtype=np.float64).reshape(-1, 3),
        hull_faces=np.asarray(hull["faces"], dtype=np.int64).reshape(-1, 3),
        observations=int(o.get("observations", 1)),
        first_frame=int(o.get("first_frame", -1)), last_frame=int(o.get("last_frame", -1)))


def read_scene(path: str | Path) -> SceneMap:
    """The ``SceneMap`` of a scene.json (validated first: SceneValidationError naming
    the file), with ``free_space`` from ``occupancy.npz`` beside it when there is one
    (OrbitsightError naming that file if it is unreadable)."""
    path = Path(path)
    data = validate_scene(path)
    occupancy = path.with_name(OCCUPANCY_FILE)
    return SceneMap(frames_processed=int(data["frames_processed"]),
                    objects=[_read_object(o) for o in data["objects"]],
                    obstacles=[_read_obstacle(o) for o in data["obstacles"]],
                    free_space=VoxelMap.load(occupancy) if occupancy.is_file() else None)
