"""Where the map loses an obstacle's surface: the stage that drops it.

For every true obstacle of a generated recording (its mesh at the last frame's pose,
2000 surface samples), the share of its surface within 2 cm of:

- ``depth``: any valid depth point in the workspace of the depth the residual layer is
  taken from (with stereo, the obstacle layer: ``DepthFrame.loose``), over every
  processed frame (every second pixel), world frame: what the camera measured at all;
- ``residual``: the residual layer's points (depth no target or background explains);
- ``observations``: the points of the frames' obstacle clusters;
- ``map``: the final map's obstacle points (what ``orbitsight eval`` scores).

The pipeline is the default one (degraded oracle detections, the recording's own depth
or stereo), run in process; nothing is written.  A moving obstacle is scored at its last
pose, as the map evaluation does.

    .venv/bin/python scripts/obstacle_coverage.py out/eval-map/map92002 [--step 1]

The sixteenth session found with it that stereo's missed obstacles are lost in stage 1
(docs/map.md, *Where stereo loses an obstacle*).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from orbitsight.camera import transform_points
from orbitsight.detect.oracle import DEGRADED, OracleDetector
from orbitsight.eval.shape import sample_surface
from orbitsight.io.recording import Recording
from orbitsight.map.builder import MapBuilder
from orbitsight.pipeline import PipelineConfig, process_frame, update_map


def _coverage(surface: np.ndarray, points: list[np.ndarray], within_m: float) -> float:
    pts = np.vstack(points) if points else np.zeros((0, 3))
    if not len(pts):
        return 0.0
    d, _ = cKDTree(pts).query(surface)
    return float((d <= within_m).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--step", type=int, default=1, help="process every STEP-th frame")
    ap.add_argument("--within-m", type=float, default=0.02)
    args = ap.parse_args()
    rec = Recording(args.recording)
    cfg = PipelineConfig()
    detector = OracleDetector(rec.root, DEGRADED)
    builder = MapBuilder(rec.rig.K_left, rec.rig.dist_left, cfg.map)
    frames = rec.frames[::args.step]
    last = json.loads((rec.root / "gt" / "frames" / f"{frames[-1]:06d}.json").read_text())
    pose = {o["id"]: np.asarray(o["T_world_obj"]) for o in last["obstacles"]}
    scene = json.loads((rec.root / "gt" / "scene.json").read_text())
    surfaces = {}
    for o in scene.get("obstacles", []):
        if o["id"] in pose:
            mesh = trimesh.load(rec.root / "gt" / o["mesh"], force="mesh", process=False)
            T = pose[o["id"]]
            surfaces[o["id"]] = (o["kind"], sample_surface(mesh, 2000, 0) @ T[:3, :3].T + T[:3, 3])
    stages: dict[str, list[np.ndarray]] = {"depth": [], "residual": [], "observations": []}
    for f in frames:
        res = process_frame(rec, f, detector, cfg)
        T = rec.T_world_cam(f)
        update_map(builder, rec, res)
        # the depth the residual layer is taken from (with stereo, the obstacle layer)
        layer = res.depth
        if cfg.map.obstacles.loose_depth and res.depth.loose is not None:
            layer = res.depth.loose
        z, P = layer.depth, layer.points_cam
        lo, hi = cfg.map.obstacles.z_range_m
        with np.errstate(invalid="ignore"):
            seen = np.isfinite(z) & (z >= lo) & (z <= hi)
        seen[1::2, :] = False
        seen[:, 1::2] = False
        stages["depth"].append(transform_points(T, P[seen].astype(np.float64)))
        stages["residual"].append(transform_points(T, P[builder.last.residual].astype(np.float64)))
        stages["observations"] += [o.points_world for o in builder.last.obstacles]
    final = [o.points for o in builder.scene().obstacles]
    print(f"{rec.root.name}: {len(frames)} frames, {rec.rig.image_size[0]}x"
          f"{rec.rig.image_size[1]}, surface within {100 * args.within_m:.0f} cm of")
    print("| obstacle | kind | depth | residual | observations | map |")
    print("| --- | --- | ---: | ---: | ---: | ---: |")
    for oid, (kind, surf) in surfaces.items():
        row = [_coverage(surf, stages[k], args.within_m) for k in stages]
        row.append(_coverage(surf, final, args.within_m))
        print(f"| {oid} | {kind} | " + " | ".join(f"{100 * v:.0f} %" for v in row) + " |")


if __name__ == "__main__":
    main()
