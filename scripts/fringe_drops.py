"""What the residual layer drops as a target's fringe, and how far it lies from the model
placed from that detection (docs/map.md, *Target fringes*; ``ObstacleConfig.fringe_model_m``).

Over every STEP-th frame of a generated recording, the default pipeline (degraded oracle
detections, the recording's own depth or stereo) runs with the map; every obstacle
cluster that ``orbitsight.map.obstacles`` drops as a confident detection's fringe is
printed with what it truly is (the share of its points within 2 cm of a true obstacle's
surface and of a true target's, at the frame's ground-truth poses) and, when the frame
placed a model from that detection, the median distance of its points from the model's
surface (lod 2), how many keypoints that fit used and which parameters it left
unmeasured.  Ground truth is used only to score.  The per-frame fringe test is
private, so the script wraps it; it changes nothing the pipeline decides.

    .venv/bin/python scripts/fringe_drops.py out/f13/eval-map/f1394403 [--step 2] \
        [--fringe-model-m inf]

The twenty-fifth session found with it that tools and brackets lying against a placed
target were dropped as its fringe in most of their frames.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

import orbitsight.map.clusters as clusters
from orbitsight.camera import invert_transform, transform_points
from orbitsight.detect.oracle import DEGRADED, OracleDetector
from orbitsight.eval.shape import model_surface, sample_surface
from orbitsight.io.recording import Recording
from orbitsight.map.builder import MapBuilder
from orbitsight.pipeline import PipelineConfig, process_frame, update_map


def _share_within(tree: cKDTree | None, points: np.ndarray, within_m: float) -> float:
    return float((tree.query(points)[0] <= within_m).mean()) if tree is not None else 0.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--step", type=int, default=1, help="process every STEP-th frame")
    ap.add_argument("--within-m", type=float, default=0.02)
    ap.add_argument("--fringe-model-m", type=float, default=None,
                    help="ObstacleConfig.fringe_model_m for the run (inf: a fringe may lie "
                         "anywhere from the placed model, the rule before the twenty-fifth "
                         "session, as measured there)")
    args = ap.parse_args()
    rec = Recording(args.recording)
    cfg = PipelineConfig()
    if args.fringe_model_m is not None:
        ob = replace(cfg.map.obstacles, fringe_model_m=args.fringe_model_m)
        cfg = replace(cfg, map=replace(cfg.map, obstacles=ob))
    detector = OracleDetector(rec.root, DEGRADED)
    builder = MapBuilder(rec.rig.K_left, rec.rig.dist_left, cfg.map)
    scene = json.loads((rec.root / "gt" / "scene.json").read_text())
    samples = {o["id"]: sample_surface(trimesh.load(rec.root / "gt" / o["mesh"], force="mesh",
                                                    process=False), 1500, 0)
               for o in scene.get("obstacles", [])}
    drops: list[tuple[int, np.ndarray]] = []
    fringe_of = clusters.fringe_of

    def recording_fringe_of(mask, *rest):
        k = fringe_of(mask, *rest)
        if k is not None:
            drops.append((k, mask.copy()))
        return k

    clusters.fringe_of = recording_fringe_of
    stride = cfg.map.obstacles.stride_px
    print("| frame | detection | class | points | on an obstacle | on a target | placed model "
          "(median distance, m) | keypoints used | unmeasured |")
    print("| ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | --- |")
    try:
        for f in rec.frames[::args.step]:
            drops.clear()
            res = process_frame(rec, f, detector, cfg)
            T = rec.T_world_cam(f)
            update_map(builder, rec, res)
            if not drops:
                continue
            gt = json.loads((rec.root / "gt" / "frames" / f"{f:06d}.json").read_text())
            obs = [samples[o["id"]] @ np.asarray(o["T_world_obj"])[:3, :3].T
                   + np.asarray(o["T_world_obj"])[:3, 3] for o in gt["obstacles"]]
            tgt = [model_surface(t["class"], t["params"], np.asarray(t["T_world_obj"]), 2, 3000, 0)
                   for t in gt["targets"]]
            obs_tree = cKDTree(np.vstack(obs)) if obs else None
            tgt_tree = cKDTree(np.vstack(tgt)) if tgt else None
            layer = res.depth.loose if res.depth.loose is not None else res.depth
            grid = np.zeros(layer.depth.shape, bool)
            grid[::stride, ::stride] = True
            placed = {e.detection: e for e in res.objects}
            for k, mask in drops:
                P_cam = layer.points_cam[mask & grid & np.isfinite(layer.depth)].astype(np.float64)
                if not len(P_cam):
                    continue
                P = transform_points(T, P_cam)
                e = placed.get(k)
                dist, used, unmeasured = "–", "–", "–"
                if e is not None:
                    used = e.extra.get("keypoints_used", "–")
                    unmeasured = ", ".join(e.extra.get("unmeasured", ())) or "–"
                    model = clusters.cached_model(e.class_name, tuple(sorted(e.params.items())))
                    sdf = model.sdf(transform_points(invert_transform(e.T_cam_obj), P_cam))
                    dist = f"{np.median(np.abs(sdf)):.3f}"
                cls = (e.class_name if e is not None
                       else f"category {res.detections[k]['category_id']}")
                print(f"| {f} | {k} | {cls} | {len(P)} | "
                      f"{100 * _share_within(obs_tree, P, args.within_m):.0f} % | "
                      f"{100 * _share_within(tgt_tree, P, args.within_m):.0f} % | {dist} | "
                      f"{used} | {unmeasured} |",
                      flush=True)
    finally:
        clusters.fringe_of = fringe_of


if __name__ == "__main__":
    main()
