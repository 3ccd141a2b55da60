"""The map as MoveIt collision objects: planning_scene.yaml and scene.scene, with readers.

Each map object becomes one collision object (id ``oru_box_3``) made of the
SolidPrimitive shapes of its catalog primitives at the chosen lod; each obstacle
one BOX from its oriented box (id ``obstacle_7``).  Conventions (verified against
moveit_msgs / shape_msgs SolidPrimitive.msg and geometric_shapes shapes.h, see
docs/map.md):

* every shape is centred on its bounding box's centre, in its own frame;
* BOX dimensions [x, y, z]; SPHERE [radius]; CYLINDER [height, radius] along z;
  CONE [height, radius] along z with the tip on +z, the base centre on -z;
* the text ``.scene`` format writes cylinder and cone as ``radius length`` (the
  other order, geometric_shapes ``saveAsText``).

A catalog cylinder (centre c, axis a) maps to position T.c with the shape's z along
R.a; a catalog cone (apex p, axis u from apex to base, height h) to position
T.(p + h/2 u) with the shape's z along -R.u (towards the apex).  Functional
keypoints become subframes (z along the approach where there is one).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from orbitsight.errors import OrbitsightError
from orbitsight.map.lod import (
    OBSTACLE_COLOUR,
    check_lod,
    class_colour,
    object_label,
    object_model,
    object_pose,
    obstacle_box,
    obstacle_label,
    shown_lod,
    world_keypoints,
)
from orbitsight.map.types import MapObject, MapObstacle, SceneMap

SOLID_TYPES: dict[str, int] = {"box": 1, "sphere": 2, "cylinder": 3, "cone": 4}
"""shape_msgs/SolidPrimitive type constants."""

SOLID_NAMES: dict[int, str] = {v: k for k, v in SOLID_TYPES.items()}

ADD = 0
"""moveit_msgs/CollisionObject operation ADD."""

FRAME_ID = "world"
"""header.frame_id of every collision object (formats.md world frame)."""


class PlanningSceneError(OrbitsightError, ValueError):
    """A planning-scene file is malformed; the message names the file and the place."""


@dataclass
class SolidShape:
    """One SolidPrimitive with its pose in the world frame."""

    kind: str
    """'box', 'sphere', 'cylinder' or 'cone'."""
    dimensions: np.ndarray
    """(3,) box [x, y, z]; (1,) sphere [r]; (2,) cylinder/cone [height, radius]; metres."""
    position: np.ndarray
    """(3,) float64 shape centre (bounding-box centre), world frame."""
    quat_xyzw: np.ndarray
    """(4,) float64 unit quaternion x, y, z, w of R_world_shape (w >= 0)."""
    color: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    """RGBA 0-1 (all zero: no colour, the .scene convention)."""


@dataclass
class CollisionObject:
    """A moveit_msgs/CollisionObject in the world frame (object pose: identity)."""

    id: str
    shapes: list[SolidShape]
    subframes: list[tuple[str, np.ndarray, np.ndarray]] = field(default_factory=list)
    """(name, position (3,), quat_xyzw (4,)) world frame."""


def rotation_z_to(direction: np.ndarray) -> np.ndarray:
    """(3, 3) a rotation taking +z onto the unit ``direction`` (shortest arc)."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    c = float(d[2])
    if c > 1.0 - 1e-12:
        return np.eye(3)
    if c < -1.0 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])  # pi about x
    axis = np.cross((0.0, 0.0, 1.0), d)
    axis /= np.linalg.norm(axis)
    return Rotation.from_rotvec(axis * math.acos(c)).as_matrix()


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """(4,) x, y, z, w with w >= 0 of a rotation matrix."""
    q = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    return -q if q[3] < 0 else q


def matrix_from_quat(q_xyzw) -> np.ndarray:
    """(3, 3) rotation of a quaternion x, y, z, w (normalised first)."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    n = np.linalg.norm(q)
    if q.shape != (4,) or not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion must be 4 finite numbers, not all zero, got {q.tolist()}")
    return Rotation.from_quat(q / n).as_matrix()


def primitive_shape(prim, T_world_obj: np.ndarray, color=(0.0, 0.0, 0.0, 0.0)) -> SolidShape:
    """The SolidPrimitive of a catalog primitive (object frame) placed by T_world_obj."""
    R, t = T_world_obj[:3, :3], T_world_obj[:3, 3]
    if prim.kind == "box":
        dims, centre, R_shape = np.array(prim.size), prim.center, R
    elif prim.kind == "sphere":
        dims, centre, R_shape = np.array([prim.r]), prim.center, R
    elif prim.kind == "cylinder":
        dims, centre = np.array([prim.h, prim.r]), prim.center
        R_shape = R @ rotation_z_to(prim.axis)
    elif prim.kind == "cone":
        dims = np.array([prim.h, prim.r])
        centre = prim.apex + 0.5 * prim.h * prim.axis
        R_shape = R @ rotation_z_to(-prim.axis)  # MoveIt's tip is on +z
    else:
        raise ValueError(f"unknown primitive kind {prim.kind!r}")
    return SolidShape(prim.kind, dims.astype(np.float64), R @ centre + t,
                      quat_from_matrix(R_shape), tuple(float(c) for c in color))


def object_collision(obj: MapObject, lod: int = 2) -> CollisionObject:
    """One collision object: every catalog primitive of ``obj`` at ``lod``, world frame."""
    T = object_pose(obj)
    model = object_model(obj, shown_lod(obj, lod))
    rgba = tuple(c / 255.0 for c in class_colour(model.template.category_id))
    shapes = [primitive_shape(p.primitive, T, rgba) for p in model.parts]
    subframes = []
    for kp in world_keypoints(obj):
        if not kp.decided:  # a subframe is a place to go: not one the turn may move
            continue
        R = T[:3, :3] if kp.approach_world is None else rotation_z_to(kp.approach_world)
        subframes.append((kp.name, kp.xyz_world, quat_from_matrix(R)))
    return CollisionObject(object_label(obj), shapes, subframes)


def obstacle_collision(obs: MapObstacle) -> CollisionObject:
    """One collision object: the obstacle's oriented box as a BOX (sides of at least
    0.1 mm, so that a flat obstacle stays a valid shape)."""
    T, size = obstacle_box(obs)
    rgba = tuple(c / 255.0 for c in OBSTACLE_COLOUR)
    shape = SolidShape("box", np.maximum(size, 1e-4), T[:3, 3].copy(),
                       quat_from_matrix(T[:3, :3]), rgba)
    return CollisionObject(obstacle_label(obs), [shape])


def scene_objects(scene: SceneMap, lod: int = 2) -> list[CollisionObject]:
    """Every map object and obstacle as a collision object, in map order."""
    lod = check_lod(lod)
    return ([object_collision(o, lod) for o in scene.objects]
            + [obstacle_collision(o) for o in scene.obstacles])


# ---- planning_scene.yaml: a moveit_msgs/PlanningScene diff, JSON-compatible YAML ----

def _f(x: float) -> str:
    """A float that YAML 1.1 (PyYAML) and 1.2 and JSON all read as a float."""
    s = repr(float(x))
    if "e" in s and "." not in s.split("e")[0]:
        s = s.replace("e", ".0e")
    if "." not in s and "e" not in s:
        s += ".0"
    return s


def _emit(value, indent: int = 0) -> str:
    pad, inner = " " * indent, " " * (indent + 2)
    if isinstance(value, dict):
        if not value:
            return "{}"
        items = [f"{inner}{json.dumps(k)}: {_emit(v, indent + 2)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(value, list | tuple):
        if not value:
            return "[]"
        if all(isinstance(v, float | int) and not isinstance(v, bool) for v in value):
            return "[" + ", ".join(_f(v) if isinstance(v, float) else str(v)
                                   for v in value) + "]"
        return "[\n" + ",\n".join(inner + _emit(v, indent + 2) for v in value) + "\n" + pad + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return _f(value)
    if isinstance(value, int):
        return str(value)
    return json.dumps(str(value))


def _pose_msg(p, q) -> dict:
    return {"position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
            "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]),
                            "w": float(q[3])}}


def planning_scene_msg(objects: list[CollisionObject], name: str = "orbitsight") -> dict:
    """moveit_msgs/PlanningScene (is_diff) as nested dicts, ROS field names."""
    cos, colours = [], []
    for co in objects:
        cos.append({
            "header": {"frame_id": FRAME_ID},
            # first, on its own line: ros2 CLI tools cannot set a byte field from an int
            # (ros2/ros2cli#760); ADD is the default, so deleting the line keeps the meaning
            "operation": ADD,
            "pose": _pose_msg((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
            "id": co.id,
            "primitives": [{"type": SOLID_TYPES[s.kind],
                            "dimensions": [float(d) for d in s.dimensions]} for s in co.shapes],
            "primitive_poses": [_pose_msg(s.position, s.quat_xyzw) for s in co.shapes],
            "subframe_names": [n for n, _, _ in co.subframes],
            "subframe_poses": [_pose_msg(p, q) for _, p, q in co.subframes],
        })
        if co.shapes and any(co.shapes[0].color):
            r, g, b, a = co.shapes[0].color
            colours.append({"id": co.id, "color": {"r": r, "g": g, "b": b, "a": a}})
    return {"name": name, "is_diff": True, "object_colors": colours,
            "world": {"collision_objects": cos}}


YAML_HEADER = (
    "# moveit_msgs/msg/PlanningScene (a diff that ADDs the map's collision objects).\n"
    "# JSON-compatible YAML. Publish with:\n"
    "#   ros2 topic pub --once /planning_scene moveit_msgs/msg/PlanningScene "
    "\"$(cat planning_scene.yaml)\"\n"
)


def planning_scene_yaml(objects: list[CollisionObject], name: str = "orbitsight") -> str:
    """planning_scene.yaml text."""
    return YAML_HEADER + _emit(planning_scene_msg(objects, name)) + "\n"


# ---- scene.scene: MoveIt's text scene geometry (RViz MotionPlanning > Scene Objects) ----

def _g(x: float) -> str:
    return repr(float(x))


def scene_text(objects: list[CollisionObject], name: str = "orbitsight") -> str:
    """The ``.scene`` text (the newer format, with object pose and subframes)."""
    lines = [name]
    for co in objects:
        lines += [f"* {co.id}", "0 0 0", "0 0 0 1", str(len(co.shapes))]
        for s in co.shapes:
            d = s.dimensions
            dims = d if s.kind in ("box", "sphere") else (d[1], d[0])  # radius length
            lines += [s.kind, " ".join(_g(v) for v in dims),
                      " ".join(_g(v) for v in s.position),
                      " ".join(_g(v) for v in s.quat_xyzw),
                      " ".join(_g(v) for v in s.color)]
        lines.append(str(len(co.subframes)))
        for n, p, q in co.subframes:
            lines += [n, " ".join(_g(v) for v in p), " ".join(_g(v) for v in q)]
    lines.append(".")
    return "\n".join(lines) + "\n"


# ---- readers ----

def _nums(tok: str, where: str, n: int) -> np.ndarray:
    parts = tok.split()
    try:
        vals = np.array([float(v) for v in parts], dtype=np.float64)
    except ValueError:
        raise PlanningSceneError(f"{where}: expected {n} numbers, got {tok!r}") from None
    if len(vals) != n or not np.all(np.isfinite(vals)):
        raise PlanningSceneError(f"{where}: expected {n} finite numbers, got {tok!r}")
    return vals


def parse_scene_text(text: str, label: str = "scene.scene") -> tuple[str, list[CollisionObject]]:
    """(scene name, collision objects) of MoveIt ``.scene`` text, old or new format.

    The shape poses are composed with each object's pose, so the result is in the
    file's frame whatever object pose the writer chose.
    """
    lines = [(i + 1, ln.strip()) for i, ln in enumerate(text.splitlines())]
    if not lines:
        raise PlanningSceneError(f"{label}: empty file (expected a scene name line)")
    name = lines[0][1]
    body = [(i, ln) for i, ln in lines[1:] if ln]
    star = next((k for k, (_, ln) in enumerate(body) if ln.startswith("*")), None)
    new_format = star is not None and star + 1 < len(body) and " " in body[star + 1][1]
    pos = 0

    def take(what: str) -> tuple[str, str]:
        nonlocal pos
        if pos >= len(body):
            raise PlanningSceneError(f"{label}: unexpected end of file while reading {what} "
                                     f"(a scene ends with a '.' line)")
        lineno, ln = body[pos]
        pos += 1
        return ln, f"{label}:{lineno}: {what}"

    def take_pose(what: str) -> np.ndarray:
        p, w = take(f"{what} position")
        p = _nums(p, w, 3)
        q, w = take(f"{what} orientation")
        T = np.eye(4)
        try:
            T[:3, :3] = matrix_from_quat(_nums(q, w, 4))
        except ValueError as exc:
            raise PlanningSceneError(f"{w}: {exc}") from None
        T[:3, 3] = p
        return T

    def take_count(what: str) -> int:
        tok, w = take(what)
        if not tok.isdigit():
            raise PlanningSceneError(f"{w}: expected a count, got {tok!r}")
        return int(tok)

    objects: list[CollisionObject] = []
    while True:
        marker, w = take("object marker")
        if marker == ".":
            return name, objects
        if not marker.startswith("*") or not marker[1:].strip():
            raise PlanningSceneError(f"{w}: {marker!r} is neither '* <id>' nor '.'")
        co = CollisionObject(marker[1:].strip(), [])
        T_obj = take_pose(f"object {co.id} pose") if new_format else np.eye(4)
        for k in range(take_count(f"object {co.id} shape count")):
            kind, w = take(f"object {co.id} shape {k} type")
            if kind not in SOLID_TYPES:
                raise PlanningSceneError(f"{w}: unsupported shape {kind!r} "
                                         f"(expected {', '.join(SOLID_TYPES)})")
            n = {"box": 3, "sphere": 1}.get(kind, 2)
            d = _nums(*take(f"object {co.id} shape {k} dimensions"), n)
            dims = d if n != 2 else d[::-1].copy()  # text: radius length
            T = T_obj @ take_pose(f"object {co.id} shape {k}")
            colour = _nums(*take(f"object {co.id} shape {k} colour"), 4)
            co.shapes.append(SolidShape(kind, dims, T[:3, 3], quat_from_matrix(T[:3, :3]),
                                        tuple(float(c) for c in colour)))
        if new_format:
            for k in range(take_count(f"object {co.id} subframe count")):
                sub, _ = take(f"object {co.id} subframe {k} name")
                T = T_obj @ take_pose(f"object {co.id} subframe {sub}")
                co.subframes.append((sub, T[:3, 3], quat_from_matrix(T[:3, :3])))
        objects.append(co)


def _msg_pose(d, where: str) -> np.ndarray:
    try:
        p = d["position"]
        o = d["orientation"]
        T = np.eye(4)
        T[:3, 3] = [float(p["x"]), float(p["y"]), float(p["z"])]
        T[:3, :3] = matrix_from_quat([float(o[k]) for k in "xyzw"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PlanningSceneError(f"{where}: bad geometry_msgs/Pose ({exc})") from None
    return T


def parse_planning_scene(msg: dict, label: str = "planning_scene.yaml") -> list[CollisionObject]:
    """Collision objects (world frame) of a moveit_msgs/PlanningScene as nested dicts."""
    try:
        cos = msg["world"]["collision_objects"]
    except (KeyError, TypeError):
        raise PlanningSceneError(f"{label}: no world.collision_objects "
                                 f"(not a moveit_msgs/PlanningScene)") from None
    colours = {c.get("id"): c.get("color", {}) for c in msg.get("object_colors") or []}
    out = []
    for i, co in enumerate(cos):
        where = f"{label}: world.collision_objects[{i}]"
        if co.get("header", {}).get("frame_id", FRAME_ID) != FRAME_ID:
            raise PlanningSceneError(f"{where}.header.frame_id: expected {FRAME_ID!r}")
        T_obj = _msg_pose(co["pose"], f"{where}.pose") if "pose" in co else np.eye(4)
        prims, poses = co.get("primitives", []), co.get("primitive_poses", [])
        if len(prims) != len(poses):
            raise PlanningSceneError(f"{where}: {len(prims)} primitives but "
                                     f"{len(poses)} primitive_poses")
        c = colours.get(co.get("id"), {})
        rgba = tuple(float(c.get(k, 0.0)) for k in "rgba")
        obj = CollisionObject(str(co.get("id", "")), [])
        for k, (pr, po) in enumerate(zip(prims, poses, strict=True)):
            kind = SOLID_NAMES.get(pr.get("type"))
            dims = np.asarray(pr.get("dimensions", []), dtype=np.float64)
            n = {"box": 3, "sphere": 1, "cylinder": 2, "cone": 2}.get(kind)
            if n is None or dims.shape != (n,):
                raise PlanningSceneError(f"{where}.primitives[{k}]: type {pr.get('type')!r} with "
                                         f"{dims.size} dimensions is not a SolidPrimitive")
            T = T_obj @ _msg_pose(po, f"{where}.primitive_poses[{k}]")
            obj.shapes.append(SolidShape(kind, dims, T[:3, 3], quat_from_matrix(T[:3, :3]),
                                         rgba))
        for k, (n, po) in enumerate(zip(co.get("subframe_names", []),
                                        co.get("subframe_poses", []), strict=False)):
            T = T_obj @ _msg_pose(po, f"{where}.subframe_poses[{k}]")
            obj.subframes.append((n, T[:3, 3], quat_from_matrix(T[:3, :3])))
        out.append(obj)
    return out


def read_planning_scene(path: str | Path) -> list[CollisionObject]:
    """Collision objects of ``planning_scene.yaml`` (PlanningScene) or ``*.scene`` (text)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise PlanningSceneError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise PlanningSceneError(f"{path}: not UTF-8 text ({exc.reason})") from None
    if path.suffix == ".scene":
        return parse_scene_text(text, str(path))[1]
    try:
        import yaml  # optional: any YAML; without it, the JSON-compatible form we write
        msg = yaml.safe_load(text)
    except ImportError:
        body = "\n".join(ln for ln in text.splitlines() if not ln.lstrip().startswith("#"))
        try:
            msg = json.loads(body)
        except json.JSONDecodeError as exc:
            raise PlanningSceneError(f"{path}: line {exc.lineno}: not JSON-compatible YAML "
                                     f"({exc.msg}); install PyYAML to read any YAML") from None
    except Exception as exc:  # yaml.YAMLError
        raise PlanningSceneError(f"{path}: malformed YAML ({exc})") from None
    if not isinstance(msg, dict):
        raise PlanningSceneError(f"{path}: expected a PlanningScene mapping")
    return parse_planning_scene(msg, str(path))
