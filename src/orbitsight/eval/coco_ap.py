"""Mask and keypoint AP through pycocotools, one category at a time.

The catalog's classes have different keypoint counts, and pycocotools' OKS needs
one sigma per keypoint, so keypoint AP is evaluated per category with that
category's sigmas (all 0.05, catalog.md) and the per-class APs are averaged.
"""

from __future__ import annotations

import contextlib
import copy
import io

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

#: catalog.md, "Keypoint similarity": sigma = 0.05 for every keypoint.
KPT_OKS_SIGMA = 0.05


def load_coco(gt: dict) -> COCO:
    """A pycocotools COCO object from an in-memory ground-truth dict, quietly."""
    coco = COCO()
    coco.dataset = copy.deepcopy(gt)
    with contextlib.redirect_stdout(io.StringIO()):
        coco.createIndex()
    return coco


def coco_ap(gt: dict, results: list[dict], iou_type: str) -> dict:
    """AP and AP50 per category and averaged over categories with ground truth.

    gt: a COCO ground-truth dict; results: a COCO results list; iou_type: "segm"
    or "keypoints".  Returns ``{"per_class": {name: {"AP", "AP50", "n_gt"}},
    "AP": mean, "AP50": mean}``; categories without ground truth are left out.
    """
    if iou_type not in ("segm", "keypoints", "bbox"):
        raise ValueError(f"iou_type must be segm, keypoints or bbox, got {iou_type!r}")
    coco_gt = load_coco(gt)
    per_class: dict[str, dict] = {}
    for cat in gt["categories"]:
        cid = cat["id"]
        anns = coco_gt.getAnnIds(catIds=[cid])
        if iou_type == "keypoints":
            n_gt = sum(coco_gt.anns[a].get("num_keypoints", 0) > 0 for a in anns)
        else:
            n_gt = len(anns)
        if n_gt == 0:
            continue
        dets = [r for r in results if r["category_id"] == cid]
        if not dets:
            per_class[cat["name"]] = {"AP": 0.0, "AP50": 0.0, "n_gt": n_gt}
            continue
        with contextlib.redirect_stdout(io.StringIO()):
            coco_dt = coco_gt.loadRes(copy.deepcopy(dets))
            ev = COCOeval(coco_gt, coco_dt, iou_type)
            ev.params.catIds = [cid]
            if iou_type == "keypoints":
                ev.params.kpt_oks_sigmas = np.full(len(cat["keypoints"]), KPT_OKS_SIGMA)
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
        ap, ap50 = float(ev.stats[0]), float(ev.stats[1])
        per_class[cat["name"]] = {"AP": max(ap, 0.0), "AP50": max(ap50, 0.0), "n_gt": n_gt}
    aps = [v["AP"] for v in per_class.values()]
    ap50s = [v["AP50"] for v in per_class.values()]
    return {
        "per_class": per_class,
        "AP": float(np.mean(aps)) if aps else float("nan"),
        "AP50": float(np.mean(ap50s)) if ap50s else float("nan"),
    }


#: Image and annotation ids of the i-th pooled scene are shifted by i * SCENE_ID_STRIDE.
SCENE_ID_STRIDE = 1_000_000


def pool_scenes(parts: list[tuple[dict, list[dict]]]) -> tuple[dict, list[dict]]:
    """Per-scene (COCO ground truth, results) pairs -> one pair with disjoint ids."""
    gt = {**parts[0][0], "images": [], "annotations": []}
    results = []
    for i, (g, res) in enumerate(parts):
        o = i * SCENE_ID_STRIDE
        gt["images"] += [{**im, "id": im["id"] + o} for im in g["images"]]
        gt["annotations"] += [{**a, "id": a["id"] + o, "image_id": a["image_id"] + o}
                              for a in g["annotations"]]
        results += [{**r, "image_id": r["image_id"] + o} for r in res]
    return gt, results


def gt_as_results(gt: dict) -> list[dict]:
    """The ground truth written as a results file with score 1 (a self-check)."""
    out = []
    for a in gt["annotations"]:
        r = {
            "image_id": a["image_id"],
            "category_id": a["category_id"],
            "score": 1.0,
            "bbox": a["bbox"],
            "segmentation": a["segmentation"],
        }
        if "keypoints" in a:
            r["keypoints"] = a["keypoints"]
        out.append(r)
    return out
