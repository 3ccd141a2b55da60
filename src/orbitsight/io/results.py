"""What ``orbitsight run`` writes: detections.json (COCO results) and frames.jsonl.

Both follow formats.md.  Files are assembled under temporary names and renamed
into place when the run ends, so an interrupted run never leaves a half file
in place of a complete one.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from orbitsight.io.coco import encode_mask, mask_bbox
from orbitsight.io.recording import atomic_path
from orbitsight.structures import Detection, ObjectEstimate


def detection_result(det: Detection, image_id: int, final_mask: np.ndarray) -> dict:
    """One COCO results entry; ``final_mask`` is the mask after 3-D refinement."""
    bbox = mask_bbox(final_mask) or [0.0, 0.0, 0.0, 0.0]
    kp = np.asarray(det.keypoints, dtype=np.float64).reshape(-1, 3)
    entry = {
        "image_id": int(image_id),
        "category_id": int(det.category_id),
        "score": round(float(det.score), 6),
        "bbox": [round(v, 2) for v in bbox],
        "segmentation": encode_mask(final_mask),
        "keypoints": [round(float(v), 3) for v in kp.ravel()],
    }
    if "gt_instance_id" in det.extra:
        entry["gt_instance_id"] = det.extra["gt_instance_id"]
    return entry


def _mat(T: np.ndarray) -> list:
    return np.round(np.asarray(T, dtype=np.float64), 9).tolist()


def object_record(est: ObjectEstimate) -> dict:
    """One entry of a frames.jsonl ``objects`` list."""
    rec = {
        "class": est.class_name,
        "score": round(float(est.score), 6),
        "detection": int(est.detection),
        "params": {k: round(float(v), 6) for k, v in est.params.items()},
        "T_cam_obj": _mat(est.T_cam_obj),
        "T_world_obj": _mat(est.T_world_obj),
    }
    if np.isfinite(est.residual_m):
        rec["residual_m"] = round(float(est.residual_m), 6)
    if est.extra.get("outline") or est.extra.get("open_sides"):  # seen in part (fit.sides)
        rec["open_sides"] = list(est.extra.get("open_sides", ()))
    if est.extra.get("unmeasured"):  # parameters the fit did not measure: guesses
        rec["unmeasured"] = list(est.extra["unmeasured"])
    if est.extra.get("guessed_sides"):  # the faces a guessed size did not see (fit.evidence)
        rec["guessed_sides"] = list(est.extra["guessed_sides"])
    if est.extra.get("undecided"):  # a shell: the turn named is a guess (fit.plate)
        rec["undecided"] = est.extra["undecided"]
    return rec


class ResultsWriter:
    """Collects a run's outputs and writes them atomically at ``close``."""

    def __init__(self, out_dir: Path):
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.detections: list[dict] = []
        self.frames: list[dict] = []

    def add_frame(self, frame: int, time: float, detections: list[dict], objects: list[dict],
                  skipped: list[dict], timing_ms: dict[str, float],
                  per_detection_ms: list[dict] | None = None) -> None:
        self.detections.extend(detections)
        record = {
            "frame": int(frame),
            "time": round(float(time), 6),
            "objects": objects,
            "skipped": skipped,
            "timing_ms": {k: round(float(v), 2) for k, v in timing_ms.items()},
        }
        if per_detection_ms is not None:
            record["detection_timing_ms"] = per_detection_ms  # an addition to formats.md
        self.frames.append(record)

    def close(self) -> None:
        with atomic_path(self.out / "detections.json") as tmp:
            tmp.write_text(json.dumps(self.detections))
        with atomic_path(self.out / "frames.jsonl") as tmp:
            tmp.write_text("".join(json.dumps(f) + "\n" for f in self.frames))


def read_frames_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def placed_with_truth(recording: Path, results: Path, class_name: str | None = None):
    """Yield (frame record, object record, true target) for every placed object of an
    oracle run (``results``: ``detections.json`` with the oracle's ``gt_instance_id``,
    ``frames.jsonl``) whose detection names a target of the generated ``recording``'s
    ground truth (``gt/frames``); only ``class_name``'s objects when given.  For the
    analysis scripts: ground truth is only ever read to score."""
    recording, results = Path(recording), Path(results)
    by_image: dict[int, list[dict]] = {}
    for d in json.loads((results / "detections.json").read_text()):
        by_image.setdefault(d["image_id"], []).append(d)
    for frame in read_frames_jsonl(results / "frames.jsonl"):
        f = frame["frame"]
        gt = json.loads((recording / "gt" / "frames" / f"{f:06d}.json").read_text())
        truth = {t["id"]: t for t in gt["targets"]}
        dets = by_image.get(f, [])
        for o in frame.get("objects", []):
            if (class_name is not None and o["class"] != class_name) \
                    or o["detection"] >= len(dets):
                continue
            t = truth.get(dets[o["detection"]].get("gt_instance_id"))
            if t is not None:
                yield frame, o, t
