"""Matching predictions to ground truth: by the oracle's id, else by mask IoU."""

from __future__ import annotations

import numpy as np
import pytest

from orbitsight.eval.matching import mask_iou, mask_iou_matrix, match, match_frame
from orbitsight.io.coco import encode_mask


def rect(y0, y1, x0, x1, shape=(40, 60)):
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


GT_MASKS = [rect(0, 10, 0, 10), rect(20, 30, 20, 40), rect(0, 10, 40, 50)]
GT_CLASSES = [1, 2, 1]


def test_mask_iou():
    a, b = rect(0, 10, 0, 10), rect(0, 10, 5, 15)
    assert mask_iou(a, b) == pytest.approx(50 / 150)
    assert mask_iou(a, a) == 1.0
    assert mask_iou(np.zeros((4, 4)), np.zeros((4, 4))) == 0.0
    assert mask_iou_matrix([a], [a, b]).tolist() == [[1.0, pytest.approx(1 / 3)]]
    with pytest.raises(ValueError, match="shape"):
        mask_iou(a, a[:5])


def test_match_by_iou_within_class():
    preds = [rect(20, 30, 22, 40),   # gt 1, IoU 0.9
             rect(0, 10, 1, 10),     # gt 0, IoU 0.9
             rect(0, 10, 40, 50),    # right mask, wrong class -> no match
             rect(0, 10, 3, 10)]     # duplicate of gt 0, IoU 0.7: loses to pred 1
    m = match([2, 1, 2, 1], preds, GT_CLASSES, GT_MASKS)
    assert sorted(m.pairs) == [(0, 1), (1, 0)]
    assert m.matched_by == ("iou", "iou")
    assert m.unmatched_pred == (2, 3) and m.unmatched_gt == (2,)
    assert all(v >= 0.5 for v in m.ious)
    low = match([1], [rect(0, 10, 6, 16)], GT_CLASSES, GT_MASKS)  # IoU 0.25
    assert low.pairs == () and low.unmatched_gt == (0, 1, 2)


def test_match_by_explicit_id():
    # id wins even where the mask overlaps nothing; a wrong claimed id is no match
    preds = [rect(35, 40, 55, 60), rect(0, 10, 0, 10), rect(0, 10, 40, 50)]
    m = match([1, 1, 1], preds, GT_CLASSES, GT_MASKS, pred_gt_ids=[7, 99, None],
              gt_ids=[5, 6, 7])
    assert m.pairs == ((0, 2),) and m.matched_by == ("id",) and m.ious == (0.0,)
    assert m.unmatched_pred == (1, 2) and m.unmatched_gt == (0, 1)  # gt 2 taken by id
    with pytest.raises(ValueError, match="gt_ids"):
        match([1], preds[:1], GT_CLASSES, GT_MASKS, pred_gt_ids=[5])


def test_match_frame_on_pipeline_objects():
    Detection = pytest.importorskip("orbitsight.structures").Detection
    targets = [{"id": 10 + j, "category_id": c, "segmentation": encode_mask(mk)}
               for j, (c, mk) in enumerate(zip(GT_CLASSES, GT_MASKS, strict=True))]
    dets = [
        Detection(1, "oru_box", 1.0, rect(0, 10, 40, 50), np.zeros((11, 3)),
                  extra={"gt_instance_id": 12}),
        Detection(2, "solar_panel", 0.8, rect(20, 30, 20, 39), np.zeros((6, 3))),
    ]
    m = match_frame(dets, targets)
    assert m.pairs == ((0, 2), (1, 1)) and m.matched_by == ("id", "iou")
    assert m.unmatched_gt == (0,)
