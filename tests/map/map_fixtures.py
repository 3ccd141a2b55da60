"""Small hand-made maps for the export and query tests (no fusion code involved)."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from orbitsight.catalog import CLASS_NAMES, get_template
from orbitsight.map.types import MapObject, MapObstacle, SceneMap


def pose(euler_xyz=(0.0, 0.0, 0.0), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(4, 4) T from xyz Euler angles (rad) and a translation (m)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", euler_xyz).as_matrix()
    T[:3, 3] = t
    return T


def map_object(oid: int, class_name: str, T: np.ndarray, params=None) -> MapObject:
    tpl = get_template(class_name)
    return MapObject(id=oid, class_name=class_name, category_id=tpl.category_id, score=0.9,
                     observations=12, params=dict(params or tpl.default_params()),
                     T_world_obj=T, pose_std=np.full(6, 0.01),
                     param_std={k: 0.002 for k in tpl.param_names}, first_frame=0,
                     last_frame=11)


def hull_obstacle(oid: int, centre, seed: int = 0, scale: float = 0.08) -> MapObstacle:
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(40, 3)) * scale + np.asarray(centre, float)
    hull = trimesh.convex.convex_hull(pts)
    c = hull.bounds.mean(axis=0)
    return MapObstacle(id=oid, points=pts, T_world_box=pose(t=c),
                       size=hull.bounds[1] - hull.bounds[0], hull_vertices=hull.vertices,
                       hull_faces=hull.faces, observations=5, first_frame=2, last_frame=9)


def box_obstacle(oid: int, T: np.ndarray, size) -> MapObstacle:
    """An obstacle with no hull (fewer than 4 faces): exports and queries use its box."""
    return MapObstacle(id=oid, points=np.zeros((0, 3)), T_world_box=T,
                       size=np.asarray(size, float), hull_vertices=np.zeros((0, 3)),
                       hull_faces=np.zeros((0, 3), np.int64))


def all_classes_map() -> SceneMap:
    """One object of every class at distinct rotated poses, a hull and a box obstacle."""
    objects = []
    for i, name in enumerate(CLASS_NAMES):
        T = pose((0.3 * i, -0.5 + 0.2 * i, 0.7 * i), (1.5 * i, 0.3 * (i % 2), 2.0))
        objects.append(map_object(i + 1, name, T))
    obstacles = [hull_obstacle(10, (0.5, 1.5, 2.0)),
                 box_obstacle(11, pose((0.2, 0.1, 0.4), (3.0, -1.5, 2.0)), (0.3, 0.1, 0.2))]
    return SceneMap(frames_processed=60, objects=objects, obstacles=obstacles)
