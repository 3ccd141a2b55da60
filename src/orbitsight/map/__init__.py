"""Stage 5: the fused 3-D world map (targets, obstacles, free space) and its exports.

Public API (the exports and queries load lazily, on first use)::

    MapConfig, MapBuilder          build a SceneMap frame by frame (map/builder.py)
    FusionConfig, ObjectFusion     association and SE(3) filtering of targets
    ObstacleConfig, residual_obstacles, ObstacleMap   the residual layer's obstacles
    VoxelConfig, VoxelMap          occupancy voxels: is_free, occupied_points
    evaluate_map, format_map_report  scoring against a generated recording's truth
    MapObject, MapObstacle, SceneMap  the containers
    write_scene, distance_to_point, swept_sphere_distance  exports and queries
"""

from orbitsight.map.builder import MapBuilder, MapConfig
from orbitsight.map.fusion import FusionConfig, ObjectFusion
from orbitsight.map.obstacle_map import ObstacleMap, ObstacleMapConfig
from orbitsight.map.obstacles import ObstacleConfig, residual_obstacles
from orbitsight.map.types import MapObject, MapObstacle, SceneMap
from orbitsight.map.voxel import VoxelConfig, VoxelMap

_LAZY = {
    "evaluate_map": "orbitsight.map.evaluate",
    "format_map_report": "orbitsight.map.evaluate",
    "write_scene": "orbitsight.map.export",
    "distance_to_point": "orbitsight.map.query",
    "swept_sphere_distance": "orbitsight.map.query",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'orbitsight.map' has no attribute {name!r}")


__all__ = [
    "FusionConfig", "MapBuilder", "MapConfig", "MapObject", "MapObstacle", "ObjectFusion",
    "ObstacleConfig", "ObstacleMap", "ObstacleMapConfig", "SceneMap", "VoxelConfig", "VoxelMap",
    "residual_obstacles", *_LAZY,
]
