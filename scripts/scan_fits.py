"""Find stage-4 search failures: fits that a better pose would have beaten on their own points.

For every object placed in every STEP-th frame of generated recordings (degraded
oracle detections, the pipeline's own depth), the robust point cost of the fitted
model is compared with that of the true model on the same refined points
(``fit.joint.robust_cost``, 1000 points).  A fit whose cost is over RATIO times the
true pose's, and whose position is over MM off, is a search failure: the optimiser
stopped in the wrong basin, or the keypoints outweighed the cloud.  With sensor
depth the true pose's cost is near zero, so failures stand out; with stereo the
noise of the cloud is in both costs.

    .venv/bin/python scripts/scan_fits.py --step 10 out/eval-map/map92003d

The fourteenth session found two faults this way (docs/fitting.md sections 5 and 7):
the cloud-only fit refined 4 copies of one start for the antenna dish, and with
sensor depth the keypoints pulled fits off an exact cloud.
"""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from orbitsight.catalog import get_template
from orbitsight.detect.oracle import DEGRADED, OracleDetector
from orbitsight.eval.pose_error import rotation_error_deg
from orbitsight.fit.joint import JointConfig, robust_cost, subsample
from orbitsight.io.recording import Recording
from orbitsight.pipeline import PipelineConfig, process_frame


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recordings", nargs="+", type=Path, help="generated recordings (with gt/)")
    ap.add_argument("--step", type=int, default=10, help="every STEP-th frame (default 10)")
    ap.add_argument("--ratio", type=float, default=3.0,
                    help="flag fits whose point cost exceeds the true pose's this many times")
    ap.add_argument("--mm", type=float, default=15.0, help="... and that are this far off (mm)")
    a = ap.parse_args()
    if a.step < 1:
        ap.error(f"--step must be at least 1, got {a.step}")
    cfg = PipelineConfig(map=None)
    jc = replace(JointConfig(), max_points=1000)
    flagged, seen = Counter(), Counter()
    print("| recording | frame | class | target | trans (mm) | rot (°) | cost fit | cost true | "
          "cloud-only | flag |")
    print("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | --- | --- |")
    for path in a.recordings:
        rec, det = Recording(path), OracleDetector(path, DEGRADED)
        for f in rec.frames[:: a.step]:
            res = process_frame(rec, f, det, cfg)
            dets, truth = det(f), det.ground_truth(f)
            for o in res.objects:
                gid = dets[o.detection].extra["gt_instance_id"]
                g = next(t for t in truth["targets"] if t["id"] == gid)
                pts = res.points.get(o.detection)
                if pts is None or len(pts) < 20:
                    continue
                pts = subsample(pts.astype(np.float64), jc.max_points, jc.seed)
                Tg, T = np.asarray(g["T_cam_obj"], np.float64), o.T_cam_obj
                c_fit = robust_cost(o.class_name, T[:3, :3], T[:3, 3], o.params, pts, jc)
                c_true = robust_cost(o.class_name, Tg[:3, :3], Tg[:3, 3], g["params"], pts, jc)
                mm = 1e3 * float(np.linalg.norm(T[:3, 3] - Tg[:3, 3]))
                rot = rotation_error_deg(T[:3, :3], Tg[:3, :3],
                                         get_template(o.class_name).symmetries)
                bad = c_fit > a.ratio * c_true and mm > a.mm
                seen[o.class_name] += 1
                flagged[o.class_name] += bad
                print(f"| {path.name} | {f} | {o.class_name} | {gid} | {mm:.1f} | {rot:.1f} | "
                      f"{c_fit:.2e} | {c_true:.2e} | {bool(o.extra.get('cloud_only'))} | "
                      f"{'FAIL' if bad else ''} |", flush=True)
    print("\n| class | fits | flagged |\n| --- | ---: | ---: |")
    for cls in sorted(seen):
        print(f"| {cls} | {seen[cls]} | {flagged[cls]} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
