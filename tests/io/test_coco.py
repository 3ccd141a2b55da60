"""COCO masks and the per-category AP wrapper around pycocotools."""

import numpy as np
import pytest

from orbitsight.eval.coco_ap import coco_ap, gt_as_results
from orbitsight.io.coco import coco_categories, coco_keypoints, decode_mask, encode_mask, mask_bbox


def test_rle_round_trip_and_bbox():
    m = np.zeros((30, 40), bool)
    m[5:12, 7:20] = True
    rle = encode_mask(m)
    assert rle["size"] == [30, 40] and isinstance(rle["counts"], str)
    np.testing.assert_array_equal(decode_mask(rle), m)
    assert mask_bbox(m) == [7.0, 5.0, 13.0, 7.0]
    assert mask_bbox(np.zeros((3, 3), bool)) is None


def test_hidden_keypoints_do_not_count():
    flat, n = coco_keypoints(np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]), np.array([2, 1, 0]))
    assert flat == [1.0, 2.0, 2, 3.0, 4.0, 0, 5.0, 6.0, 0] and n == 1


def test_categories_follow_the_catalog():
    cats = coco_categories()
    assert [c["id"] for c in cats] == [1, 2, 3, 4, 5, 6]
    assert cats[0]["name"] == "oru_box" and len(cats[0]["keypoints"]) == 11
    assert [len(c["keypoints"]) for c in cats] == [11, 6, 5, 6, 3, 5]


def _gt(rng):
    cats = coco_categories()
    images, anns = [], []
    for img in range(3):
        images.append({"id": img, "width": 64, "height": 48})
        for cat in (cats[0], cats[5]):
            m = np.zeros((48, 64), bool)
            x, y = rng.integers(0, 30), rng.integers(0, 20)
            m[y:y + 20, x:x + 25] = True
            k = len(cat["keypoints"])
            kp = np.stack([rng.uniform(x, x + 25, k), rng.uniform(y, y + 20, k)], 1)
            flat, n = coco_keypoints(kp, np.full(k, 2))
            anns.append({"id": len(anns) + 1, "image_id": img, "category_id": cat["id"],
                         "segmentation": encode_mask(m), "area": int(m.sum()),
                         "bbox": mask_bbox(m), "iscrowd": 0, "keypoints": flat,
                         "num_keypoints": n})
    return {"images": images, "annotations": anns, "categories": cats}


@pytest.mark.parametrize("iou_type", ["segm", "keypoints"])
def test_ground_truth_scores_one_against_itself(iou_type):
    gt = _gt(np.random.default_rng(0))
    res = coco_ap(gt, gt_as_results(gt), iou_type)
    assert res["AP"] == pytest.approx(1.0)
    assert set(res["per_class"]) == {"oru_box", "handrail"}


def test_degraded_results_score_lower():
    gt = _gt(np.random.default_rng(1))
    res = gt_as_results(gt)
    for r in res:
        m = decode_mask(r["segmentation"])
        r["segmentation"] = encode_mask(np.roll(m, 6, axis=1))
        kp = np.asarray(r["keypoints"], float).reshape(-1, 3)
        kp[:, 0] += 4.0
        r["keypoints"] = kp.ravel().tolist()
    assert coco_ap(gt, res, "segm")["AP"] < 0.8
    assert coco_ap(gt, res, "keypoints")["AP"] < 0.9
    with pytest.raises(ValueError, match="iou_type"):
        coco_ap(gt, res, "boxes")
