"""Per-object timing and accuracy table of stages 3-4 (not a test; run it by hand):

    .venv/bin/python tests/fit/bench_fit.py [seeds=0,1] [repeats=5]

Scenes as in test_fit_classes (GT depth, 2 px keypoint noise, bleeding mask).
Times are medians over ``repeats`` runs of the same object, milliseconds.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import scenes as S  # noqa: E402

from orbitsight.fit import Skip, fit_object  # noqa: E402
from orbitsight.refine import lift_keypoints, refine_mask  # noqa: E402


def _median_ms(fn, args, repeats):
    out, ts = None, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(*args)
        ts.append(time.perf_counter() - t0)
    return out, 1e3 * float(np.median(ts))


def main(seeds=(0, 1), repeats=5):
    print(f"{'class':16s} seed  lift  mincut   fit  | rot deg  t %   worst param %   IoU")
    for cls in S.CLASSES:
        for seed in seeds:
            fr, _, _ = S.scene(cls, seed)
            det = S.detection(fr, np.random.default_rng(100 + seed), mask_mode="bleed")
            depth = S.depth_frame(fr.depth_left)
            lifted, t_lift = _median_ms(lift_keypoints, (det, depth), repeats)
            refined, t_cut = _median_ms(refine_mask, (det, depth, lifted), repeats)
            est, t_fit = _median_ms(fit_object, (det, lifted, refined, np.eye(4)), repeats)
            true = fr.instances_left == fr.targets[0].id
            iou = f"{S.iou(det.mask, true):.3f}->{S.iou(refined.mask, true):.3f}"
            head = f"{cls:16s} {seed:4d} {t_lift:5.1f} {t_cut:7.1f} {t_fit:6.1f} |"
            if isinstance(est, Skip):
                print(head, "skip:", est.reason)
                continue
            tr = fr.targets[0]
            rot = S.rotation_error_deg(cls, est.T_cam_obj[:3, :3], tr.T_cam_obj[:3, :3])
            t_rel = 100 * np.linalg.norm(est.T_cam_obj[:3, 3] - tr.T_cam_obj[:3, 3]) / \
                np.linalg.norm(tr.T_cam_obj[:3, 3])
            pe = {k: 100 * abs(est.params[k] - v) / v for k, v in tr.params.items()}
            k = max(pe, key=pe.get)
            print(head, f"{rot:6.2f} {t_rel:5.2f}   {k}={pe[k]:5.1f}        {iou}")


if __name__ == "__main__":
    kw = dict(a.split("=") for a in sys.argv[1:])
    main(tuple(int(s) for s in kw.get("seeds", "0,1").split(",")), int(kw.get("repeats", 5)))
