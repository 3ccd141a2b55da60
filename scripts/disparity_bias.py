"""Signed sub-pixel error of stage 1's stereo disparity on the targets, by class.

Bad-1px (docs/stereo.md) counts errors over a pixel; a fit of a thin part also feels a
small error that has a sign.  For every ``--step``-th frame of generated stereo
recordings this computes ``compute_depth``'s depth (with ``--set`` overrides of the
default ``StereoConfig``), turns it and the ground-truth depth into disparities
(f b / z) and prints, per class, over the target pixels at least ``--inset`` px inside
their true instance mask: the valid pixels, and the median, mean and median absolute
value of stereo minus truth (positive: the stereo surface lies nearer than the true
one).  Errors over 3 px (mismatches) are left out of the statistics.

    .venv/bin/python scripts/disparity_bias.py out/eval-map/f1294301 ... --set p1_scale=4

The thirty-eighth session measured with it that the default's target pixels lie a
little too far (handrails -0.14 px, 4-5 mm at 1.5 m), a bias that P1 sets
(docs/stereo.md, *A sub-pixel bias from P1*).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from orbitsight.errors import OrbitsightError
from orbitsight.io.recording import Recording
from orbitsight.overrides import dataclass_overrides
from orbitsight.stereo import StereoConfig, compute_depth
from orbitsight.stereo.evaluate import GT_DEPTH_SCALE, _read_gt


def disparity_errors(root: Path, cfg: StereoConfig, step: int, inset: float) -> dict:
    """{class: signed disparity errors (px)} over every ``step``-th frame of ``root``."""
    rec = Recording(root)
    fb = rec.rig.K_left[0, 0] * rec.rig.baseline
    scene = json.loads((root / "gt" / "scene.json").read_text())  # OSError: not generated
    classes = {t["id"]: t["class"] for t in scene["targets"]}
    errors = defaultdict(list)
    for f in rec.frames[::step]:
        z = compute_depth(rec.left(f), rec.right(f), rec.rig, cfg).depth
        z_gt = _read_gt(root, "depth", f).astype(np.float32) * GT_DEPTH_SCALE
        inst = _read_gt(root, "instances", f)
        for tid, cls in classes.items():
            mask = (inst == tid).astype(np.uint8)
            if not mask.any():
                continue
            inside = cv2.distanceTransform(mask, cv2.DIST_L2, 3) >= inset
            sel = inside & np.isfinite(z) & (z_gt > 0)
            e = fb / z[sel] - fb / z_gt[sel]
            errors[cls].append(e[np.abs(e) < 3.0])
    return {c: np.concatenate(v) for c, v in errors.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recordings", nargs="+", type=Path, help="generated stereo recordings")
    ap.add_argument("--step", type=int, default=10, help="every n-th frame (default 10)")
    ap.add_argument("--inset", type=float, default=6.0,
                    help="pixels at least this far inside the true mask (default 6)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="a StereoConfig override, e.g. p1_scale=4 (repeatable)")
    a = ap.parse_args(argv)
    cfg = replace(StereoConfig(), **dataclass_overrides(StereoConfig, a.set))
    pooled = defaultdict(list)
    for root in a.recordings:
        try:
            errors = disparity_errors(root, cfg, a.step, a.inset)
        except (OrbitsightError, OSError, ValueError) as e:
            print(f"disparity_bias: {e}", file=sys.stderr)
            return 1
        for cls, e in errors.items():
            pooled[cls].append(e)
    label = ", ".join(a.set) or "default"
    print(f"stereo {label}; {len(a.recordings)} recordings, every {a.step}th frame, "
          f"pixels >= {a.inset:g} px inside the true mask\n")
    print("| class | valid pixels | median (px) | mean (px) | median abs (px) |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for cls in sorted(pooled):
        e = np.concatenate(pooled[cls])
        if e.size:
            print(f"| {cls} | {e.size} | {np.median(e):+.3f} | {e.mean():+.3f} | "
                  f"{np.median(np.abs(e)):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
