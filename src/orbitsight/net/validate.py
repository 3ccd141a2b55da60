"""Scoring a detector on generated recordings: mask and keypoint AP (pycocotools,
catalog sigmas) straight from the network's masks, before any 3-D refinement.
Used for the validation score of each training epoch and by the benchmarks."""

from __future__ import annotations

import json
from pathlib import Path

from orbitsight.eval.coco_ap import coco_ap
from orbitsight.io.recording import Recording
from orbitsight.io.results import detection_result

#: Image ids of recording r are offset by r * ID_STRIDE when several are scored together.
ID_STRIDE = 1_000_000


def score_detector(detector, recordings: str | Path | list, max_frames: int | None = None
                   ) -> dict:
    """{"segm": coco_ap(...), "keypoints": coco_ap(...), "frames": n} over the first
    ``max_frames`` frames of a recording or of a folder of scene_* recordings."""
    from orbitsight.net.data import recording_dirs

    recs = recording_dirs(recordings if isinstance(recordings, list) else [recordings])
    gt_all: dict | None = None
    results, n = [], 0
    for r, root in enumerate(recs):
        if max_frames is not None and n >= max_frames:
            break
        rec = Recording(root)
        frames = rec.frames if max_frames is None else rec.frames[: max_frames - n]
        n += len(frames)
        gt = json.loads((rec.root / "gt" / "coco.json").read_text())
        keep = set(frames)
        images = [{**i, "id": i["id"] + r * ID_STRIDE} for i in gt["images"] if i["id"] in keep]
        anns = [{**a, "image_id": a["image_id"] + r * ID_STRIDE,
                 "id": a["id"] + r * ID_STRIDE} for a in gt["annotations"]
                if a["image_id"] in keep]
        if gt_all is None:
            gt_all = {**gt, "images": [], "annotations": []}
        gt_all["images"] += images
        gt_all["annotations"] += anns
        for f in frames:
            for det in detector(f, rec.left(f)):
                results.append(detection_result(det, f + r * ID_STRIDE, det.mask))
    return {"segm": coco_ap(gt_all, results, "segm"),
            "keypoints": coco_ap(gt_all, results, "keypoints"), "frames": n}
