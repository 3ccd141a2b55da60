"""Stage 5: the map built frame by frame from the stages' outputs.

Order within a frame: the frame's object estimates are fused first (so its own
targets explain their depth), then the residual layer gives obstacle clusters;
the frame's depth carves the obstacle map (points it sees through are gone) and
the clusters join it; then the depth goes into the voxel map, where the pixels of
the placed targets only carve free space (their models stand for them) and every
other pixel with depth, a detection stage 4 skipped included, marks its voxel
occupied: a target that could not be placed is still something a planner must not
hit.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from orbitsight.camera import invert_transform, transform_points
from orbitsight.map.background import Background, Plane
from orbitsight.map.fusion import FusionConfig, ObjectFusion
from orbitsight.map.obstacle_map import ObstacleMap, ObstacleMapConfig
from orbitsight.map.obstacles import (
    ObstacleConfig,
    ObstacleObservation,
    ResidualFrame,
    residual_obstacles,
    touches_in_3d,
)
from orbitsight.map.types import SceneMap
from orbitsight.map.voxel import VoxelConfig, VoxelMap
from orbitsight.structures import DepthFrame, ObjectEstimate


@dataclass(frozen=True)
class MapConfig:
    """Stage 5: fusion, obstacles and the voxel map."""

    fusion: FusionConfig = field(default_factory=FusionConfig)
    """Association and filtering of the targets."""
    obstacles: ObstacleConfig = field(default_factory=ObstacleConfig)
    """The residual layer and its clustering."""
    obstacle_map: ObstacleMapConfig = field(default_factory=ObstacleMapConfig)
    """Fusion of obstacles across frames."""
    voxel: VoxelConfig = field(default_factory=VoxelConfig)
    """The occupancy voxel map."""
    find_obstacles: bool = True
    """Look for obstacles in the residual layer."""
    voxel_map: bool = True
    """Keep the occupancy voxel map (free space)."""


class MapBuilder:
    """The world map of one recording, updated one frame at a time."""

    def __init__(self, K: np.ndarray, dist: np.ndarray, cfg: MapConfig = MapConfig()):
        self.K, self.dist, self.cfg = np.asarray(K), np.asarray(dist), cfg
        ids = itertools.count(1)  # one id sequence: objects and obstacles never share one
        self.fusion = ObjectFusion(cfg.fusion, ids)
        self.obstacle_map = ObstacleMap(cfg.obstacle_map, ids)
        self.voxels = VoxelMap(cfg.voxel) if cfg.voxel_map else None
        self.background = Background(cfg.obstacles)
        """Background planes so far, with where each was seen (``map/background.py``)."""
        self.frames = 0
        self.last: ResidualFrame | None = None
        """The latest frame's residual layer (for inspection)."""

    def update(self, frame: int, T_world_cam: np.ndarray, depth: DepthFrame,
               target_masks: list[np.ndarray], target_scores: list[float],
               estimates: list[ObjectEstimate],
               detector_masks: list[np.ndarray] | None = None,
               classes: list[str] | None = None,
               shells: list[ObjectEstimate] = ()) -> dict[str, float]:
        """Add one frame; returns its cost in ms: 'fusion' (association, filtering and
        every track's fused estimate), 'obstacles', 'voxel'.

        target_masks / target_scores: every detection's refined (H, W) bool mask
        and score; estimates: the frame's fitted objects (world poses set);
        detector_masks: the detections' masks before the min-cut, when known
        (``ObstacleConfig.own_cut_parts``, for the detections without an estimate);
        classes: the detections' classes, when known (``ObstacleConfig.fringe_plane_m``,
        ``fringe_line_m``); shells: placements of skipped detections with a turn of the
        frame undecided (``Skip.shell``), which join the fusion only: the frame's
        residual layer treats their detections as skipped."""
        timing = {"fusion": 0.0, "obstacles": 0.0, "voxel": 0.0}
        t0 = time.perf_counter()
        seen = set(self.fusion.update(frame, [*estimates, *shells]))
        # every track's fused estimate (the filter's work, so fusion's time)
        known = self.fusion.current() if self.cfg.find_obstacles else []
        t1 = time.perf_counter()
        timing["fusion"] = (t1 - t0) * 1e3
        if self.cfg.find_obstacles:
            if detector_masks is not None and len(detector_masks) == len(target_masks):
                # a fitted target's model explains its own parts: a part its min-cut
                # left out counts as its own only where no model was placed (other
                # lengths: residual_obstacles says what is wrong)
                fitted = {e.detection for e in estimates}
                detector_masks = [m if i in fitted else dm for i, (m, dm) in
                                  enumerate(zip(target_masks, detector_masks, strict=True))]
            layer = depth
            if self.cfg.obstacles.loose_depth and depth.loose is not None:
                layer = depth.loose
            res = residual_obstacles(
                layer, target_masks, target_scores, T_world_cam, self.K, self.dist, known,
                [m for m in known if m.id not in seen and
                 m.observations >= self.cfg.fusion.min_observations],
                self.background, self.cfg.obstacles, detector_masks, estimates, classes)
            ob_cfg = self.cfg.obstacles
            self.background.observe(res.plane_points, res.plane_seen)
            if self.background.planes:
                # points the map kept before the background explained them (a plane
                # found later, or seen since where they lie behind it) are the
                # background's
                cam = T_world_cam[:3, 3]
                self.obstacle_map.drop(lambda p: self.background.explains(
                    p, cam, ob_cfg.plane_distance_m, ob_cfg.plane_behind))
            self.obstacle_map.follow(frame, self._followable(res.obstacles, layer, T_world_cam,
                                                             target_masks, estimates))
            if self.cfg.obstacle_map.carve:
                self.obstacle_map.carve(T_world_cam, self.K, self.dist, depth.depth)
            confirmed = self.cfg.obstacle_map.min_support if depth.source == "sensor" else 1
            self.obstacle_map.update(frame, res.obstacles, confirmed)
            self.last = res
        t2 = time.perf_counter()
        timing["obstacles"] = (t2 - t1) * 1e3
        if self.voxels is not None:
            # a placed target is in the map as its replacing model, so its pixels only
            # carve; one stage 4 skipped is in the map only as what its depth hits
            no_hit = np.zeros(depth.depth.shape, bool)
            for i in {e.detection for e in estimates}:
                if 0 <= i < len(target_masks):
                    no_hit |= target_masks[i]
            self.voxels.integrate(depth.points_cam, T_world_cam, no_hit)
        timing["voxel"] = (time.perf_counter() - t2) * 1e3
        self.frames += 1
        return timing

    @property
    def planes(self) -> list[Plane]:
        """The background planes so far, world."""
        return self.background.planes

    def _followable(self, observations: list[ObstacleObservation], layer: DepthFrame,
                    T_world_cam: np.ndarray, target_masks: list[np.ndarray],
                    estimates: list[ObjectEstimate]) -> list[ObstacleObservation]:
        """The observations that touch no detection the fit did not place, in 3-D as a
        target's fringe does (``touches_in_3d``), with that detection's depth within
        ``ObstacleMapConfig.follow_skipped_px`` of them in the image."""
        placed = {e.detection for e in estimates}
        skipped = [m for i, m in enumerate(target_masks) if i not in placed and m.any()]
        r = self.cfg.obstacle_map.follow_skipped_px
        if not skipped or r <= 0:
            return observations
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        finite = np.isfinite(layer.depth)
        T_cam_world = invert_transform(T_world_cam)
        out = []
        for ob in observations:
            near = cv2.dilate(ob.mask.astype(np.uint8), kernel).astype(bool) & finite
            pc = transform_points(T_cam_world, ob.points_world)
            z = float(np.median(pc[:, 2]))
            if not any(touches_in_3d(tgt, pc, z, self.K[0, 0], self.cfg.obstacles)
                       for tgt in (layer.points_cam[near & m] for m in skipped) if len(tgt)):
                out.append(ob)
        return out

    def scene(self) -> SceneMap:
        """The output map: objects seen often enough, obstacles, the voxel map."""
        objects = self.fusion.objects()
        return SceneMap(frames_processed=self.frames, objects=objects,
                        obstacles=self.obstacle_map.obstacles(objects),
                        free_space=self.voxels)
