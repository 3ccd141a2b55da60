"""Scoring a detector on a generated recording: mask and keypoint AP (pycocotools,
catalog sigmas) straight from the network's masks, before any 3-D refinement.
Used for the validation score of each training epoch and by the benchmarks."""

from __future__ import annotations

import json
from pathlib import Path

from orbitsight.eval.coco_ap import coco_ap
from orbitsight.io.recording import Recording
from orbitsight.io.results import detection_result


def score_detector(detector, recording: str | Path, max_frames: int | None = None) -> dict:
    """{"segm": coco_ap(...), "keypoints": coco_ap(...), "frames": n} on the first frames."""
    rec = Recording(recording)
    frames = rec.frames[:max_frames] if max_frames else rec.frames
    gt = json.loads((rec.root / "gt" / "coco.json").read_text())
    keep = set(frames)
    gt = {**gt, "images": [i for i in gt["images"] if i["id"] in keep],
          "annotations": [a for a in gt["annotations"] if a["image_id"] in keep]}
    results = []
    for f in frames:
        for det in detector(f, rec.left(f)):
            results.append(detection_result(det, f, det.mask))
    return {"segm": coco_ap(gt, results, "segm"), "keypoints": coco_ap(gt, results, "keypoints"),
            "frames": len(frames)}
