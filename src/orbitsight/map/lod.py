"""Level of detail at run time: a map object's replacing model rebuilt at lod 0, 1 or 2.

Every export and query rebuilds the models from ``class_name``, ``params`` and
``T_world_obj`` alone (formats.md), so the map itself never stores geometry.
Models are cached by (class, params, lod); rebuilding the same object twice costs
one dictionary look-up.

Functional keypoints are carried into the world frame here, with an ``approach``
direction for the functions a tool touches (``APPROACH_FUNCTIONS``): the outward
unit normal of the full-detail (lod 2) model at the keypoint, from the analytic
gradient of its signed distance.  A gripper stands off at ``xyz + d * approach``
and moves along ``-approach``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from orbitsight.catalog import Model, get_template
from orbitsight.catalog.contract import LODS
from orbitsight.catalog.primitives import PrimitiveStack
from orbitsight.errors import OrbitsightError, TemplateError
from orbitsight.map.types import UNDECIDED_TURNS, MapObject, MapObstacle

APPROACH_FUNCTIONS: tuple[str, ...] = ("grasp", "connector", "button", "valve")
"""Keypoint functions that get an approach direction (a tool comes in along it)."""

APPROACH_LOD = 2
"""The approach normal is taken on the full-detail model, independent of the export lod."""

UNDECIDED_KEYPOINT_M = 0.01
"""A keypoint that an object's undecided turn moves farther than this is undecided."""

MARGIN_SAMPLES = 4000
"""Surface samples of the full model used to measure how far it sticks out of lod n."""

MARGIN_PAD = 1e-3
"""Added to a measured lod margin: covers the tessellation of the sampled meshes
(inscribed cylinders and spheres, at most 0.3 mm at catalog sizes) and the gaps
between samples, metres."""

CLASS_COLOURS: dict[int, tuple[int, int, int, int]] = {
    1: (255, 140, 0, 255),    # oru_box: orange
    2: (40, 90, 220, 255),    # solar_panel: blue
    3: (40, 170, 80, 255),    # fuel_tank: green
    4: (200, 50, 200, 255),   # grapple_fixture: magenta
    5: (0, 190, 200, 255),    # antenna_dish: cyan
    6: (240, 220, 30, 255),   # handrail: yellow
}
"""category_id -> RGBA (0-255) of the replacing models in scene.glb and the planning scene."""

OBSTACLE_COLOUR: tuple[int, int, int, int] = (220, 40, 40, 180)
"""RGBA of obstacle hulls: translucent red."""

UNKNOWN_COLOUR: tuple[int, int, int, int] = (160, 160, 160, 255)
"""RGBA for a category id outside the palette."""

def class_colour(category_id: int) -> tuple[int, int, int, int]:
    """RGBA 0-255 of a class in every export."""
    return CLASS_COLOURS.get(int(category_id), UNKNOWN_COLOUR)


_MODEL_CACHE: dict[tuple, Model] = {}
_MARGIN_CACHE: dict[tuple, float] = {}
_MODEL_CACHE_MAX = 512


class MapGeometryError(OrbitsightError, ValueError):
    """A map object or obstacle cannot be turned into geometry (bad pose, class, lod)."""


def check_lod(lod) -> int:
    """``lod`` as an int in (0, 1, 2); MapGeometryError otherwise."""
    if isinstance(lod, bool) or not isinstance(lod, int | np.integer) or int(lod) not in LODS:
        raise MapGeometryError(f"lod must be 0, 1 or 2, got {lod!r}")
    return int(lod)


def check_pose(T, what: str) -> np.ndarray:
    """(4, 4) float64 rigid transform; MapGeometryError naming ``what`` otherwise."""
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise MapGeometryError(f"{what}: must be a finite 4x4 matrix, got shape {M.shape}")
    if not np.allclose(M[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
        raise MapGeometryError(f"{what}: last row must be [0, 0, 0, 1], got {M[3].tolist()}")
    R = M[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise MapGeometryError(f"{what}: rotation is not a proper orthonormal matrix")
    return M


def object_label(obj: MapObject) -> str:
    """Node and collision-object name of a map object, e.g. ``oru_box_3``."""
    return f"{obj.class_name}_{int(obj.id)}"


def obstacle_label(obs: MapObstacle) -> str:
    """Node and collision-object name of an obstacle, e.g. ``obstacle_7``."""
    return f"obstacle_{int(obs.id)}"


def object_model(obj: MapObject, lod: int = 2) -> Model:
    """The replacing model of ``obj`` at ``lod``, object frame (cached; do not modify)."""
    lod = check_lod(lod)
    try:
        tpl = get_template(obj.class_name)
        params = tpl.check_params(obj.params)
    except (TemplateError, KeyError, ValueError) as exc:
        raise MapGeometryError(f"map object {obj.id} ({obj.class_name!r}): {exc}") from None
    key = (tpl.name, tuple(params[n] for n in tpl.param_names), lod)
    model = _MODEL_CACHE.get(key)
    if model is None:
        if len(_MODEL_CACHE) >= _MODEL_CACHE_MAX:
            _MODEL_CACHE.clear()
        model = _MODEL_CACHE[key] = tpl.instantiate(params, lod)
    return model


def shown_lod(obj: MapObject, lod: int) -> int:
    """The lod at which the exports give ``obj`` when ``lod`` is asked for: its lod-0 shape
    where a turn of its frame is undecided (``MapObject.undecided``: a panel's hinge
    placed on a guessed side would be half the time on the wrong one), else ``lod``."""
    lod = check_lod(lod)
    return 0 if obj.undecided else lod


def object_pose(obj: MapObject) -> np.ndarray:
    """(4, 4) float64 T_world_obj of ``obj``, checked."""
    return check_pose(obj.T_world_obj, f"map object {obj.id} ({obj.class_name}) T_world_obj")


def object_mesh_world(obj: MapObject, lod: int = 2) -> trimesh.Trimesh:
    """A new watertight mesh of ``obj``'s model at ``lod``, placed by T_world_obj."""
    mesh = object_model(obj, lod).mesh().copy()
    mesh.apply_transform(object_pose(obj))
    return mesh


def obstacle_mesh_world(obs: MapObstacle) -> trimesh.Trimesh:
    """The obstacle's convex hull (world); its oriented box where the hull is missing."""
    V = np.asarray(obs.hull_vertices, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(obs.hull_faces, dtype=np.int64).reshape(-1, 3)
    if len(V) >= 4 and len(F) >= 4:
        if F.min() < 0 or F.max() >= len(V) or not np.all(np.isfinite(V)):
            raise MapGeometryError(f"obstacle {obs.id}: hull faces index outside its "
                                   f"{len(V)} vertices or vertices are not finite")
        return trimesh.Trimesh(V, F, process=False)
    T, size = obstacle_box(obs)
    return trimesh.creation.box(extents=size, transform=T)


def obstacle_box(obs: MapObstacle) -> tuple[np.ndarray, np.ndarray]:
    """(T_world_box (4, 4) proper rotation, size (3,)) of the obstacle's oriented box.

    A box pose whose rotation is a reflection (det -1, as an eigen-decomposition may
    give) has its third axis negated: the box is symmetric, the geometry is unchanged.
    """
    M = np.array(obs.T_world_box, dtype=np.float64)
    if M.shape == (4, 4) and np.all(np.isfinite(M)) and np.linalg.det(M[:3, :3]) < 0:
        M[:3, 2] *= -1.0
    M = check_pose(M, f"obstacle {obs.id} T_world_box")
    size = np.asarray(obs.size, dtype=np.float64).reshape(-1)
    if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size < 0):
        raise MapGeometryError(f"obstacle {obs.id}: size must be 3 non-negative numbers, "
                               f"got {np.asarray(obs.size).tolist()}")
    return M, size


@dataclass(frozen=True)
class WorldKeypoint:
    """One template keypoint of a map object, in the world frame."""

    name: str
    function: str
    """Catalog keypoint function (``grasp``, ``connector``, ...)."""
    xyz_world: np.ndarray
    """(3,) float64 position, world frame, metres."""
    approach_world: np.ndarray | None
    """(3,) float64 outward unit normal, world frame; None for functions without one."""
    decided: bool = True
    """False where the object's undecided turn (``MapObject.undecided``) moves the
    keypoint by more than ``UNDECIDED_KEYPOINT_M``: it may be where the turn puts it."""


def keypoint_normals_obj(obj: MapObject) -> np.ndarray:
    """(K, 3) outward unit normals of the lod-2 model at each keypoint, object frame."""
    model = object_model(obj, APPROACH_LOD)
    stack = PrimitiveStack.from_primitives(p.primitive for p in model.parts)
    _, grad = stack.sdf_grad(np.asarray(model.keypoints))
    return grad / np.linalg.norm(grad, axis=1, keepdims=True)


def world_keypoints(obj: MapObject) -> list[WorldKeypoint]:
    """Every template keypoint of ``obj`` in the world frame, catalog order."""
    T = object_pose(obj)
    model = object_model(obj, APPROACH_LOD)
    kp_obj = np.asarray(model.keypoints, np.float64)
    kp_world = kp_obj @ T[:3, :3].T + T[:3, 3]
    normals_world = keypoint_normals_obj(obj) @ T[:3, :3].T
    decided = np.ones(len(kp_obj), bool)
    for turn in UNDECIDED_TURNS.get(obj.undecided, ()):
        decided &= np.linalg.norm(kp_obj @ turn.T - kp_obj, axis=1) <= UNDECIDED_KEYPOINT_M
    out = []
    for i, (name, fn) in enumerate(zip(model.keypoint_names, model.keypoint_functions,
                                       strict=True)):
        approach = normals_world[i] if fn in APPROACH_FUNCTIONS else None
        out.append(WorldKeypoint(name, fn, kp_world[i], approach, bool(decided[i])))
    return out


def lod_margin(obj: MapObject, lod: int, seed: int = 0) -> float:
    """How far (m, >= 0) the full model (lod 2) sticks out of the model at ``lod``.

    The maximum of the lod-``lod`` signed distance over the lod-2 surface (mesh
    vertices and ``MARGIN_SAMPLES`` area samples) plus ``MARGIN_PAD``.  A signed
    distance is 1-Lipschitz, so ``distance_lod(p) - margin <= distance_lod2(p)`` for every point p
    outside: lod ``lod`` padded by the margin bounds the whole object.
    """
    lod = check_lod(lod)
    coarse, full = object_model(obj, lod), object_model(obj, 2)
    if len(coarse.parts) == len(full.parts):
        return 0.0  # nothing is added above this lod
    key = (full.template.name, tuple(full.params.values()), lod, seed)
    if key not in _MARGIN_CACHE:
        mesh = full.mesh()
        samples, _ = trimesh.sample.sample_surface(mesh, MARGIN_SAMPLES, seed=seed)
        pts = np.concatenate([mesh.vertices, samples])
        if len(_MARGIN_CACHE) >= _MODEL_CACHE_MAX:
            _MARGIN_CACHE.clear()
        _MARGIN_CACHE[key] = float(max(0.0, coarse.sdf(pts).max())) + MARGIN_PAD
    return _MARGIN_CACHE[key]
