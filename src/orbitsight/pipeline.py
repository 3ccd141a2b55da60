"""One frame through the stages, and a recording through the frames.

This is the only module that knows the order of the method's stages:
depth (1) -> detection (2) -> keypoint lifting and min-cut refinement (3) ->
pose and size of the replacing model (4); ``run_recording`` then fuses the
frames into the world map (5, ``orbitsight.map``) and writes it.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from orbitsight.errors import OrbitsightError
from orbitsight.fit import FitConfig, Skip, fit_object
from orbitsight.fit.support import SUPPORT_PARAM, ring_support
from orbitsight.io.recording import Recording, atomic_dir, frame_name
from orbitsight.io.results import ResultsWriter, detection_result, object_record
from orbitsight.map.builder import MapBuilder, MapConfig
from orbitsight.refine import LiftConfig, MinCutConfig, lift_keypoints, refine_mask
from orbitsight.refine.silhouette import RestoreConfig, restore_in_model
from orbitsight.stereo import StereoConfig, depth_for_frame
from orbitsight.structures import DepthFrame, Detection, ObjectEstimate

#: At most this many of each object's refined points are kept in points/ (for the
#: baselines of `orbitsight eval`).
POINTS_KEPT = 2000

Detector = Callable[[int, np.ndarray], list[Detection]]


@dataclass(frozen=True)
class PipelineConfig:
    """Configuration of every stage."""

    stereo: StereoConfig = field(default_factory=StereoConfig)
    """Stage 1: rectification and semi-global matching."""
    lift: LiftConfig = field(default_factory=LiftConfig)
    """Stage 3: keypoints onto the depth map."""
    mincut: MinCutConfig = field(default_factory=MinCutConfig)
    """Stage 3: 3-D min-cut refinement of the masks."""
    restore: RestoreConfig | None = field(default_factory=RestoreConfig)
    """Stage 3, after the fit: the detector's pixels the cut dropped put back inside the
    fitted model's silhouette, and what it grew beyond the detector's mask kept only
    inside it (``refine.silhouette``); None to keep the cut's mask."""
    fit: FitConfig = field(default_factory=FitConfig)
    """Stage 4: pose and parameters of the replacing models."""
    map: MapConfig | None = field(default_factory=MapConfig)
    """Stage 5: fusion, obstacles and voxel map; None for no map (no scene files)."""
    min_fit_score: float = 0.3
    """Detections scored below this are reported in detections.json (with the
    network's own mask) but not refined or fitted: the decoder keeps weak
    detections so that AP sees the whole precision-recall curve."""


@dataclass(frozen=True)
class FrameResult:
    frame: int
    detections: list[dict]
    """COCO results entries, final (refined) masks."""
    objects: list[ObjectEstimate]
    skipped: list[dict]
    """{"detection": i, "reason": str} for detections without a 3-D estimate, with
    "shell" (an ``objects`` entry) where the fit placed the target's shape but not its
    frame (``Skip.shell``)."""
    timing_ms: dict[str, float]
    points: dict[int, np.ndarray]
    """Detection index -> (N, 3) float32 refined points, left camera frame."""
    per_detection_ms: list[dict]
    """{"detection": i, "refine": ms, "fit": ms} for every detection."""
    depth: DepthFrame | None = None
    """The frame's depth (stage 1), for the map."""
    masks: list[np.ndarray] = field(default_factory=list)
    """(H, W) bool final mask of every detection, in detection order."""
    scores: list[float] = field(default_factory=list)
    """Score of every detection, in detection order."""
    detector_masks: list[np.ndarray] = field(default_factory=list)
    """(H, W) bool mask of every detection as the detector gave it (before the min-cut)."""
    classes: list[str] = field(default_factory=list)
    """Class of every detection, in detection order."""
    cut_masks: list[np.ndarray] = field(default_factory=list)
    """(H, W) bool mask of every detection after the min-cut, before the restore inside
    the fitted model (the detector's where the cut kept nothing or did not run)."""
    shells: list[ObjectEstimate] = field(default_factory=list)
    """The skipped detections' shells (``Skip.shell``): placements with a turn of the
    frame undecided, which only the map fuses."""


def process_frame(rec: Recording, frame: int, detector: Detector,
                  cfg: PipelineConfig = PipelineConfig()) -> FrameResult:
    """Run stages 1–4 on one frame of ``rec``."""
    timing = {"depth": 0.0, "network": 0.0, "refine": 0.0, "fit": 0.0}
    t0 = time.perf_counter()
    stereo = cfg.stereo
    if cfg.map is not None and cfg.map.find_obstacles and cfg.map.obstacles.loose_depth:
        stereo = replace(stereo, obstacle_layer=True)  # the map's obstacle layer
    depth = depth_for_frame(rec, frame, stereo)
    t1 = time.perf_counter()
    left = rec.left(frame)
    dets = detector(frame, left)
    t2 = time.perf_counter()
    timing["depth"] = (t1 - t0) * 1e3
    timing["network"] = (t2 - t1) * 1e3
    T_world_cam = rec.T_world_cam(frame)
    fit_cfg = cfg.fit.for_depth(depth.source)
    results, objects, skipped, points, per_det, masks, cut_masks = [], [], [], {}, [], [], []
    shells: list[ObjectEstimate] = []
    for i, det in enumerate(dets):
        ta = t_start = time.perf_counter()
        t_refined = t_start
        final_mask = cut_mask = det.mask
        outcome: ObjectEstimate | Skip
        if not det.mask.any():
            outcome = Skip("empty mask", i)
        elif det.score < cfg.min_fit_score:
            outcome = Skip(f"score below {cfg.min_fit_score:g}", i)
        else:
            lifted = lift_keypoints(det, depth, cfg.lift, K=rec.rig.K_left, dist=rec.rig.dist_left)
            refined = refine_mask(det, depth, lifted, cfg.mincut, image=left)
            if refined.mask.any():
                final_mask = refined.mask
            cut_mask = final_mask
            t_refined = time.perf_counter()
            timing["refine"] += (t_refined - ta) * 1e3
            ta = t_refined
            support, open_share = None, 0.0
            if cfg.fit.support is not None and det.class_name in SUPPORT_PARAM:
                support, open_share = ring_support(det.mask, depth.points_cam, left,
                                                   depth.source, cfg.fit.support)
            outcome = fit_object(det, lifted, refined, T_world_cam, fit_cfg, index=i,
                                 support=support, open_share=open_share, depth=depth,
                                 K=rec.rig.K_left, dist=rec.rig.dist_left, image=left)
            if cfg.restore is not None and not isinstance(outcome, Skip) and refined.mask.any():
                tb = time.perf_counter()
                final_mask = restore_in_model(det.mask, refined.mask, outcome, depth,
                                              rec.rig.K_left, rec.rig.dist_left, cfg.restore)
                t_restore = time.perf_counter() - tb
                timing["refine"] += t_restore * 1e3
                ta += t_restore  # the restore is stage 3's time, not the fit's
                t_refined += t_restore
            if len(refined.points_cam):
                step = max(1, len(refined.points_cam) // POINTS_KEPT)
                points[i] = refined.points_cam[::step].astype(np.float32)
        t_end = time.perf_counter()
        timing["fit"] += (t_end - ta) * 1e3
        per_det.append({"detection": i, "refine": round((t_refined - t_start) * 1e3, 2),
                        "fit": round((t_end - t_refined) * 1e3, 2)})
        results.append(detection_result(det, frame, final_mask))
        masks.append(np.asarray(final_mask, bool))
        cut_masks.append(np.asarray(cut_mask, bool))
        if isinstance(outcome, Skip):
            skipped.append({"detection": i, "reason": outcome.reason})
            if outcome.shell is not None:
                skipped[-1]["shell"] = object_record(outcome.shell)
                shells.append(outcome.shell)
        else:
            objects.append(outcome)
    return FrameResult(frame, results, objects, skipped, timing, points, per_det, depth, masks,
                       [float(d.score) for d in dets],
                       [np.asarray(d.mask, bool) for d in dets], [d.class_name for d in dets],
                       cut_masks, shells)


def update_map(builder: MapBuilder, rec: Recording, res: FrameResult) -> dict[str, float]:
    """Add one processed frame to the map; its cost in ms (``MapBuilder.update``).

    The map takes the cut's masks, not the final ones: the pixels restored inside a
    fitted model have no depth or lie within ``RestoreConfig.near_m`` of its surface,
    which the residual layer explains by the model already, and fed the final masks
    (dilated for stereo's mixed pixels) it lost an obstacle beside a target and found
    two phantoms more over 70 runs (docs/map.md, *Obstacles*)."""
    return builder.update(res.frame, rec.T_world_cam(res.frame), res.depth, res.cut_masks,
                          res.scores, res.objects, res.detector_masks, res.classes,
                          res.shells)


def run_recording(recording: str | Path, out_dir: str | Path, detector: Detector,
                  cfg: PipelineConfig = PipelineConfig(), frames: list[int] | None = None,
                  progress: bool = True, lod: int = 2) -> Path:
    """Process a recording; writes detections.json, frames.jsonl and points/ under out_dir,
    and with ``cfg.map`` the fused map (scene.json, scene.glb, the planning scene, and the
    voxel map as occupancy.npz) at ``lod``.

    Nothing is written until every frame has been processed: a run that fails (a
    corrupt image in frame 30) leaves an earlier run's outputs in ``out_dir`` as they
    were, and one into a new folder leaves no folder behind.  Without ``cfg.map`` an
    earlier run's map files are removed, so that the map left beside the new detections
    is never another run's."""
    if lod not in (0, 1, 2):
        raise OrbitsightError(f"lod must be 0, 1 or 2, got {lod}")
    rec = Recording(recording)
    out = Path(out_dir)
    if out.resolve() == rec.root.resolve():
        raise OrbitsightError(f"{out}: --out must not be the recording folder itself")
    todo = rec.frames if frames is None else [f for f in rec.frames if f in set(frames)]
    if not todo:
        raise OrbitsightError(f"{rec.root}: none of the requested frames exist")
    fresh = not out.exists()
    try:
        return _run(rec, out, detector, cfg, todo, progress, lod)
    except BaseException:
        if fresh and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # the run created it and wrote nothing into it
        raise


def _run(rec: Recording, out: Path, detector: Detector, cfg: PipelineConfig,
         todo: list[int], progress: bool, lod: int) -> Path:
    writer = ResultsWriter(out)
    builder = MapBuilder(rec.rig.K_left, rec.rig.dist_left, cfg.map) if cfg.map else None
    with atomic_dir(out / "points") as points_dir:
        for f in tqdm(todo, unit="frame", desc="run", disable=not progress, file=sys.stderr):
            res = process_frame(rec, f, detector, cfg)
            if builder is not None:
                t0 = time.perf_counter()
                update_map(builder, rec, res)
                res.timing_ms["map"] = (time.perf_counter() - t0) * 1e3
            writer.add_frame(f, rec.time(f), res.detections,
                             [object_record(o) for o in res.objects], res.skipped,
                             res.timing_ms, res.per_detection_ms)
            if res.points:
                np.savez_compressed(points_dir / frame_name(f).replace(".png", ".npz"),
                                    **{f"det_{i}": p for i, p in res.points.items()})
        from orbitsight.map.export import OCCUPANCY_FILE, OUTPUT_FILES, write_scene

        if builder is not None:  # validated before anything is written
            write_scene(builder.scene(), out, lod=lod)
        else:
            for name in (*OUTPUT_FILES, OCCUPANCY_FILE):
                (out / name).unlink(missing_ok=True)
        writer.close()
    return out
