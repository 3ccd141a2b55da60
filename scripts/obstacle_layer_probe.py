"""Would denser stereo, kept only where several frames agree, cover more of a recording's
obstacles without adding wrong points?  (docs/map.md, *The obstacle layer*.)

For each stereo configuration, over every STEP-th frame of a generated recording: the
valid depth points in the workspace (0.3-3.5 m; every second row) go to the world frame
and into 1 cm voxels; a voxel is kept when points of at least K distinct frames fell in
it.  Printed per K and configuration:

- the kept voxels outside the targets' masks (dilated 6 px), and the share of them more
  than 3 cm from every ground-truth surface (the recording's gt/depth of the same frames,
  in the world frame): what could become a phantom obstacle;
- per static true obstacle, the share of its surface (3000 samples) within 2 cm of the
  kept voxels.

Configurations other than the default take only lit pixels (grey >= 20).  Ground-truth
masks are used only to score, never to select points.

    .venv/bin/python scripts/obstacle_layer_probe.py out/eval-map/map40h [--step 1]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from orbitsight.camera import transform_points
from orbitsight.eval.shape import sample_surface
from orbitsight.io.recording import Recording
from orbitsight.stereo.config import StereoConfig
from orbitsight.stereo.depth import compute_depth, depth_to_points
from orbitsight.stereo.evaluate import GT_DEPTH_SCALE

CONFIGS = {"default": StereoConfig(), "no edge band": StereoConfig(edge_margin_px=0)}
SUPPORTS = (1, 2, 3, 5, 8)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--step", type=int, default=1, help="every STEP-th frame")
    a = ap.parse_args()
    root, rec = a.recording, Recording(a.recording)
    gt = json.loads((root / "gt" / "scene.json").read_text())
    surfaces = {o["id"]: sample_surface(trimesh.load(root / "gt" / o["mesh"], force="mesh",
                                                     process=False), 3000, 0)
                for o in gt["obstacles"]}
    acc = {name: {"pts": [], "frame": [], "outside": []} for name in CONFIGS}
    poses: dict[int, list[np.ndarray]] = {}
    gt_clouds = []
    frames = rec.frames[::a.step]
    for f in frames:
        g = json.loads((root / "gt" / "frames" / f"{f:06d}.json").read_text())
        for o in g["obstacles"]:
            poses.setdefault(o["id"], []).append(np.asarray(o["T_world_obj"]))
        T_wc = rec.T_world_cam(f)
        z_gt = cv2.imread(str(root / "gt" / "depth" / f"{f:06d}.png"),
                          cv2.IMREAD_UNCHANGED) * GT_DEPTH_SCALE
        gt_pts = depth_to_points(np.where(z_gt > 0, z_gt, np.nan).astype(np.float32), rec.rig)
        gt_pts = gt_pts[::3, ::3].reshape(-1, 3)
        gt_clouds.append(transform_points(T_wc, gt_pts[np.isfinite(gt_pts).all(axis=1)]))
        inst = cv2.imread(str(root / "gt" / "instances" / f"{f:06d}.png"), cv2.IMREAD_UNCHANGED)
        targets = cv2.dilate(((inst >= 1) & (inst <= 99)).astype(np.uint8),
                             np.ones((13, 13), np.uint8)) > 0
        left, right = rec.left(f), rec.right(f)
        lit = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY) >= 20
        for name, cfg in CONFIGS.items():
            d = compute_depth(left, right, rec.rig, cfg)
            ok = np.isfinite(d.depth) & (d.depth > 0.3) & (d.depth < 3.5)
            if name != "default":
                ok &= lit
            ok[::2, :] = False
            v, u = np.nonzero(ok)
            acc[name]["pts"].append(transform_points(T_wc, d.points_cam[v, u].astype(float)))
            acc[name]["frame"].append(np.full(len(v), f))
            acc[name]["outside"].append(~targets[v, u])
    gt_tree = cKDTree(np.vstack(gt_clouds))
    static = [i for i, ps in poses.items() if np.allclose(ps[0], ps[-1], atol=1e-6)]
    print(f"{root.name}: {len(frames)} frames; static obstacles {static}")
    print("| K | config | voxels outside targets | > 3 cm from every surface | "
          + " | ".join(f"obstacle {i} covered" for i in static) + " |")
    print("| ---: | --- | ---: | ---: |" + " ---: |" * len(static))
    for k in SUPPORTS:
        for name in CONFIGS:
            pts, fr, out = (np.concatenate(acc[name][x]) for x in ("pts", "frame", "outside"))
            _, inv = np.unique(np.floor(pts / 0.01).astype(np.int64), axis=0, return_inverse=True)
            inv = inv.ravel()
            n = inv.max() + 1
            pairs = np.unique(np.column_stack([inv, fr]), axis=0)
            support = np.bincount(pairs[:, 0], minlength=n)
            count = np.bincount(inv, minlength=n)
            centre = np.zeros((n, 3))
            np.add.at(centre, inv, pts)
            centre /= count[:, None]
            outside = np.bincount(inv, weights=out.astype(float), minlength=n) / count > 0.5
            kept = support >= k
            far = gt_tree.query(centre[kept & outside])[0] > 0.03
            tree = cKDTree(centre[kept])
            cover = []
            for i in static:
                T = poses[i][0]
                d, _ = tree.query(surfaces[i] @ T[:3, :3].T + T[:3, 3])
                cover.append(f"{(d <= 0.02).mean():.0%}")
            print(f"| {k} | {name} | {int((kept & outside).sum())} | {far.mean():.1%} "
                  f"({int(far.sum())}) | " + " | ".join(cover) + " |")


if __name__ == "__main__":
    main()
