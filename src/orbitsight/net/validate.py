"""Scoring a detector on generated recordings: mask and keypoint AP (pycocotools,
catalog sigmas) straight from the network's masks, before any 3-D refinement.
Used for the validation score of each training epoch and by the benchmarks."""

from __future__ import annotations

import json
from pathlib import Path

from orbitsight.eval.coco_ap import coco_ap, pool_scenes
from orbitsight.io.recording import Recording, recording_dirs
from orbitsight.io.results import detection_result


def score_detector(detector, recordings: str | Path | list, max_frames: int | None = None
                   ) -> dict:
    """{"segm": coco_ap(...), "keypoints": coco_ap(...), "frames": n} over the first
    ``max_frames`` frames of a recording or of a folder of scene_* recordings."""
    recs = recording_dirs(recordings if isinstance(recordings, list) else [recordings])
    parts, n = [], 0
    for root in recs:
        if max_frames is not None and n >= max_frames:
            break
        rec = Recording(root)
        frames = rec.frames if max_frames is None else rec.frames[: max_frames - n]
        n += len(frames)
        gt = json.loads((rec.root / "gt" / "coco.json").read_text())
        keep = set(frames)
        gt = {**gt, "images": [i for i in gt["images"] if i["id"] in keep],
              "annotations": [a for a in gt["annotations"] if a["image_id"] in keep]}
        results = [detection_result(det, f, det.mask)
                   for f in frames for det in detector(f, rec.left(f))]
        parts.append((gt, results))
    gt_all, results_all = pool_scenes(parts)
    return {"segm": coco_ap(gt_all, results_all, "segm"),
            "keypoints": coco_ap(gt_all, results_all, "keypoints"), "frames": n}
