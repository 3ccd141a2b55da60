"""``make bench`` table for stage 1: milliseconds per depth stage at 640x480."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from orbitsight.stereo.config import PRESETS, StereoConfig

STAGES = (
    ("rectify", "rectify"),
    ("match_left", "match L"),
    ("match_right", "match R"),
    ("checks", "LR check + speckle"),
    ("backmap", "back-mapping"),
)


def time_depth(
    left: np.ndarray, right: np.ndarray, rig, cfg: StereoConfig, repeats: int = 5
) -> dict[str, float]:
    """Median milliseconds per stage (and 'total') of compute_depth over ``repeats`` runs."""
    import time

    from orbitsight.stereo.depth import compute_depth

    compute_depth(left, right, rig, cfg)  # warm: rectification cache, OpenCV buffers
    runs = []
    for _ in range(repeats):
        tm: dict[str, float] = {}
        t0 = time.perf_counter()
        compute_depth(left, right, rig, cfg, timings=tm)
        tm["total"] = (time.perf_counter() - t0) * 1e3
        runs.append(tm)
    return {k: float(np.median([r.get(k, 0.0) for r in runs])) for k in runs[0]}


def bench_depth(frames: int = 5, configs: dict[str, StereoConfig] | None = None) -> str:
    """Markdown table: median ms per stage of compute_depth on a generated 640x480
    recording (distorted rig, so rectification and back-mapping do real work)."""
    from orbitsight.io.recording import Recording
    from orbitsight.synth.generate import GenerateOptions, generate

    configs = configs or {
        "default (flip LR)": PRESETS["default"],
        "default + the map's obstacle layer (`orbitsight run`)":
            PRESETS["default"].replace(obstacle_layer=True),
        "fast (internal LR)": PRESETS["fast"],
        "bm (block matching, internal LR)": PRESETS["bm"],
        "bm + the map's obstacle layer": PRESETS["bm"].replace(obstacle_layer=True),
        "half resolution (downscale 2)": PRESETS["default"].replace(downscale=2),
    }
    tmp = Path(tempfile.mkdtemp(prefix="orbitsight-bench-depth-"))
    try:
        root = generate(tmp / "rec", GenerateOptions(
            frames=frames, seed=4321, image_size=(640, 480), distortion=True, progress=False))[0]
        rec = Recording(root)
        pairs = [(rec.left(f), rec.right(f)) for f in rec.frames]
        lines = ["| config | " + " | ".join(label for _, label in STAGES) + " | total |",
                 "| --- |" + " ---: |" * (len(STAGES) + 1)]
        for name, cfg in configs.items():
            per = [time_depth(lft, rgt, rec.rig, cfg, repeats=3) for lft, rgt in pairs]
            med = {k: float(np.median([p[k] for p in per])) for k in per[0]}
            cells = " | ".join(f"{med.get(k, 0.0):.1f}" for k, _ in STAGES)
            lines.append(f"| {name} | {cells} | {med['total']:.1f} |")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return "\n".join(lines)
