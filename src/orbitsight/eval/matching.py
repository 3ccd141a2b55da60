"""Matching predictions to ground-truth objects within one frame.

A prediction that carries a ground-truth instance id (the oracle detector records
it as ``Detection.extra["gt_instance_id"]``) is matched by that id alone; the
others are matched greedily by mask IoU >= 0.5 within the same class, the pair
of highest IoU first (ties: higher score first).  Each ground truth is used once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Least mask IoU for a match without an explicit id.
IOU_THRESHOLD = 0.5


@dataclass(frozen=True)
class Matching:
    """Pairs of (prediction, ground truth) indices into the lists given to ``match``."""

    pairs: tuple[tuple[int, int], ...]
    """(i_pred, j_gt) pairs, in the order they were made (id matches first)."""
    ious: tuple[float, ...]
    """Mask IoU of each pair (NaN where a mask is missing)."""
    matched_by: tuple[str, ...]
    """'id' or 'iou' for each pair."""
    unmatched_pred: tuple[int, ...]
    """Predictions without a ground truth (false positives), ascending."""
    unmatched_gt: tuple[int, ...]
    """Ground truths without a prediction (misses), ascending."""


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two (H, W) masks (nonzero = inside); 0 when both are empty."""
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"masks differ in shape: {a.shape} vs {b.shape}")
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b)) / union if union else 0.0


def mask_iou_matrix(masks_a: Sequence[np.ndarray], masks_b: Sequence[np.ndarray]) -> np.ndarray:
    """(A, B) float64 IoU of every mask in masks_a with every mask in masks_b."""
    out = np.zeros((len(masks_a), len(masks_b)))
    for i, a in enumerate(masks_a):
        for j, b in enumerate(masks_b):
            out[i, j] = mask_iou(a, b)
    return out


def match(
    pred_classes: Sequence[int],
    pred_masks: Sequence[np.ndarray | None],
    gt_classes: Sequence[int],
    gt_masks: Sequence[np.ndarray | None],
    pred_gt_ids: Sequence[int | None] | None = None,
    gt_ids: Sequence[int] | None = None,
    scores: Sequence[float] | None = None,
    iou_thr: float = IOU_THRESHOLD,
) -> Matching:
    """Match P predictions to G ground truths of one frame.

    pred_classes (P,), gt_classes (G,): category ids; pred_masks / gt_masks: (H, W)
    bool masks (None only for id-matched entries); pred_gt_ids (P,): the ground
    truth instance id a prediction claims, or None; gt_ids (G,): the ground
    truths' instance ids (needed when any pred_gt_ids is given); scores (P,):
    tie-break for equal IoU.
    """
    P, G = len(pred_classes), len(gt_classes)
    if len(pred_masks) != P or len(gt_masks) != G:
        raise ValueError(f"{P} prediction classes but {len(pred_masks)} masks, "
                         f"{G} ground-truth classes but {len(gt_masks)} masks")
    claims = list(pred_gt_ids) if pred_gt_ids is not None else [None] * P
    if len(claims) != P:
        raise ValueError(f"pred_gt_ids has {len(claims)} entries for {P} predictions")
    if any(c is not None for c in claims) and gt_ids is None:
        raise ValueError("predictions carry ground-truth ids but gt_ids is not given")
    score = np.zeros(P) if scores is None else np.asarray(scores, dtype=np.float64)

    def iou(i: int, j: int) -> float:
        if pred_masks[i] is None or gt_masks[j] is None:
            return float("nan")
        return mask_iou(pred_masks[i], gt_masks[j])

    pairs, ious, how = [], [], []
    used_gt: set[int] = set()
    used_pred: set[int] = set()
    if gt_ids is not None:
        index = {int(g): j for j, g in enumerate(gt_ids)}
        if len(index) != G:
            raise ValueError("gt_ids must be unique within a frame")
        for i, c in enumerate(claims):
            if c is None:
                continue
            used_pred.add(i)  # a claimed id is final: no IoU fallback
            j = index.get(int(c))
            if j is None or j in used_gt or int(pred_classes[i]) != int(gt_classes[j]):
                continue
            used_gt.add(j)
            pairs.append((i, j))
            ious.append(iou(i, j))
            how.append("id")

    cand = []
    for i in range(P):
        if i in used_pred:
            continue
        if pred_masks[i] is None:
            raise ValueError(f"prediction {i} has neither a ground-truth id nor a mask")
        for j in range(G):
            if j in used_gt or int(pred_classes[i]) != int(gt_classes[j]):
                continue
            if gt_masks[j] is None:
                raise ValueError(f"ground truth {j} has no mask to match by IoU")
            v = mask_iou(pred_masks[i], gt_masks[j])
            if v >= iou_thr:
                cand.append((-v, -score[i], i, j))
    for neg_v, _, i, j in sorted(cand):
        if i in used_pred or j in used_gt:
            continue
        used_pred.add(i)
        used_gt.add(j)
        pairs.append((i, j))
        ious.append(-neg_v)
        how.append("iou")

    matched_pred = {i for i, _ in pairs}
    return Matching(
        pairs=tuple(pairs),
        ious=tuple(ious),
        matched_by=tuple(how),
        unmatched_pred=tuple(i for i in range(P) if i not in matched_pred),
        unmatched_gt=tuple(j for j in range(G) if j not in used_gt),
    )


def _get(obj, key: str, default=None):
    if isinstance(obj, dict):
        return obj.get(key, default)
    return getattr(obj, key, default)


def match_frame(detections: Sequence, gt_targets: Sequence[dict],
                iou_thr: float = IOU_THRESHOLD) -> Matching:
    """``match`` on pipeline objects: Detection-like predictions, frame-record targets.

    detections: objects or dicts with category_id, mask (H, W), score and
    optionally extra["gt_instance_id"]; gt_targets: ``gt/frames/*.json`` targets
    (id, category_id, segmentation as COCO RLE) or dicts with a 'mask'.
    """
    from orbitsight.io.coco import decode_mask

    claims = [(_get(d, "extra") or {}).get("gt_instance_id") for d in detections]
    gt_masks = []
    for t in gt_targets:
        m = t.get("mask")
        if m is None and t.get("segmentation") is not None:
            m = decode_mask(t["segmentation"])
        gt_masks.append(m)
    return match(
        [int(_get(d, "category_id")) for d in detections],
        [_get(d, "mask") for d in detections],
        [int(t["category_id"]) for t in gt_targets],
        gt_masks,
        pred_gt_ids=claims,
        gt_ids=[int(t["id"]) for t in gt_targets] if all("id" in t for t in gt_targets) else None,
        scores=[float(_get(d, "score", 0.0)) for d in detections],
        iou_thr=iou_thr,
    )
