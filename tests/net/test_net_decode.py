"""Decoding (NumPy): box coding, Fast NMS, mask assembly and sub-pixel keypoints."""

import numpy as np
import pytest

from orbitsight.net.anchors import (
    anchors_cxcywh,
    box_iou,
    cxcywh_to_xyxy,
    decode_boxes,
    encode_boxes,
    match_anchors,
)
from orbitsight.net.config import DecodeConfig, NetConfig
from orbitsight.net.decode import decode, decode_keypoints, fast_nms

NET = NetConfig()


def test_box_encoding_round_trips():
    anchors = anchors_cxcywh(NET)[::97]
    rng = np.random.default_rng(0)
    x0 = rng.uniform(0, 200, (len(anchors), 2))
    boxes = np.concatenate([x0, x0 + rng.uniform(4, 120, (len(anchors), 2))], 1).astype(np.float32)
    back = decode_boxes(encode_boxes(boxes, anchors), anchors)
    np.testing.assert_allclose(back, boxes, atol=1e-3)


def test_every_ground_truth_gets_an_anchor():
    boxes = np.float32([[10, 10, 14, 40], [100, 100, 300, 240], [50, 60, 52, 62]])
    match = match_anchors(boxes, NET)
    assert set(np.unique(match[match >= 0])) == {0, 1, 2}
    assert len(match) == len(anchors_cxcywh(NET))


def test_fast_nms_drops_overlaps_keeps_separate_boxes():
    boxes = np.float32([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60], [0, 0, 10, 9]])
    scores = np.float32([0.9, 0.8, 0.7, 0.95])
    keep = fast_nms(boxes, scores, 0.5, 10)
    assert list(keep) == [3, 2]   # 0 and 1 overlap the best box 3 by > 0.5
    assert box_iou(boxes[:1], boxes[1:2])[0, 0] > 0.5


def test_fast_nms_suppresses_only_within_a_class():
    boxes = np.float32([[0, 0, 10, 10], [1, 1, 11, 11], [0, 0, 10, 10], [50, 50, 60, 60]])
    scores = np.float32([0.9, 0.8, 0.7, 0.6])
    classes = np.array([2, 2, 0, 2])
    keep = fast_nms(boxes, scores, 0.5, 10, classes)
    assert list(keep) == [2, 0, 3]  # class 0 first; box 1 loses to box 0 of its class
    # at most top_k boxes per class take part
    assert list(fast_nms(boxes, scores, 0.5, 1, classes)) == [2, 0]


def test_keypoint_peak_stays_inside_the_gate():
    maps = np.zeros((2, 20, 30), np.float32)
    maps[0, 5, 5] = 9.0  # the global maximum, outside the gate
    maps[0, 12, 20] = 3.0
    maps[1, 15, 25] = 2.0
    gate = np.zeros((20, 30), bool)
    gate[10:18, 18:28] = True
    kps = decode_keypoints(maps, gate, img_per_map=2.0)
    np.testing.assert_allclose(kps[:, :2], [[(20 + 0.5) * 2 - 0.5, (12 + 0.5) * 2 - 0.5],
                                            [(25 + 0.5) * 2 - 0.5, (15 + 0.5) * 2 - 0.5]])
    np.testing.assert_allclose(kps[:, 2], 1 / (1 + np.exp(-np.array([3.0, 2.0]))))


def test_keypoint_peak_is_found_to_a_tenth_of_a_map_pixel():
    Hp, Wp = 40, 50
    yy, xx = np.mgrid[0:Hp, 0:Wp]
    truth = [(20.3, 11.7), (33.8, 25.2)]
    maps = np.stack([8 - ((xx - x) ** 2 + (yy - y) ** 2) for x, y in truth]).astype(np.float32)
    gate = np.ones((Hp, Wp), bool)
    kps = decode_keypoints(maps, gate, img_per_map=4.0)
    for (x, y), (u, v, p) in zip(truth, kps, strict=True):
        assert abs((u + 0.5) / 4 - 0.5 - x) < 0.1 and abs((v + 0.5) / 4 - 0.5 - y) < 0.1
        assert p > 0.99
    assert not decode_keypoints(maps, np.zeros_like(gate), 4.0).any()


def _outputs_with_one_object(box_in, cls=0):
    """Synthetic network outputs: one anchor fires on ``box_in`` (input pixels),
    prototype 0 is 1 on the box's inside, keypoint map 0 of the class peaks at its centre."""
    anchors = anchors_cxcywh(NET)
    A, C, k = len(anchors), NET.num_classes, NET.num_prototypes
    Wp, Hp = NET.proto_size
    scores = np.full((A, C), -10, np.float32)
    ious = box_iou(cxcywh_to_xyxy(anchors), np.float32([box_in]))[:, 0]
    a = int(ious.argmax())
    scores[a, cls] = 5.0
    boxes = np.zeros((A, 4), np.float32)
    boxes[a] = encode_boxes(np.float32([box_in]), anchors[a:a + 1])[0]
    coefs = np.zeros((A, k), np.float32)
    coefs[a, 0] = 1.0
    protos = np.full((k, Hp, Wp), 0.0, np.float32)
    protos[0] = -5
    x0, y0, x1, y1 = (np.asarray(box_in) / NET.proto_stride).astype(int)
    protos[0, y0:y1, x0:x1] = 5
    kp = np.full((NET.num_keypoint_channels, Hp, Wp), -8, np.float32)
    off = NET.keypoint_offset(cls + 1)
    kp[off, (y0 + y1) // 2, (x0 + x1) // 2] = 3.0
    return {"scores": scores, "boxes": boxes, "coefs": coefs, "protos": protos,
            "keypoint_maps": kp}


def test_decode_assembles_mask_in_box_and_keypoint():
    box_in = (40.0, 60.0, 120.0, 140.0)   # network input pixels (scale 0.5)
    dets = decode(_outputs_with_one_object(box_in), NET, DecodeConfig())
    assert len(dets) == 1
    d = dets[0]
    assert d.category_id == 1 and d.score > 0.99
    np.testing.assert_allclose(d.box, np.asarray(box_in) * 2, atol=0.5)
    ys, xs = np.nonzero(d.mask)
    assert d.mask.shape == (480, 640)
    assert abs(xs.min() - 80) <= 3 and abs(xs.max() - 239) <= 3
    assert abs(ys.min() - 120) <= 3 and abs(ys.max() - 279) <= 3
    assert d.keypoints.shape == (11, 3)
    u, v, p = d.keypoints[0]
    assert abs(u - 160) < 4 and abs(v - 200) < 4 and p > 0.9
    assert (d.keypoints[1:, 2] < 0.01).all()


def test_decode_with_nothing_above_threshold_is_empty():
    out = _outputs_with_one_object((40.0, 60.0, 120.0, 140.0))
    out["scores"][:] = -10
    assert decode(out, NET) == []


def test_decode_refuses_outputs_of_another_config():
    out = _outputs_with_one_object((40.0, 60.0, 120.0, 140.0))
    out["scores"] = out["scores"][:-3]
    with pytest.raises(ValueError, match="anchors"):
        decode(out, NET)


def test_instance_kernel_matches_the_numpy_gate_and_mask():
    # The compiled per-detection step against the NumPy statement of it: the ROI
    # thresholded into the mask, the gate = box & (logits > thr) dilated by r cells
    # (cv2.dilate), and the keypoints over that gate.
    import cv2

    from orbitsight.net._kernels import instance

    rng = np.random.default_rng(3)
    logits = rng.normal(size=(32, 40)).astype(np.float32)
    maps = rng.normal(size=(5, 32, 40)).astype(np.float32)
    roi = rng.normal(size=(20, 30)).astype(np.float32)
    box_map = np.array([6, 4, 25, 20], np.int64)  # x0, y0, x1, y1 cells, inclusive
    for r in (0, 2):
        mask = np.zeros((60, 80), bool)
        found, kps = instance(roi, 7, 9, 0.3, logits, box_map, r, maps, 4.0, mask)
        ref_mask = np.zeros((60, 80), bool)
        ref_mask[9:29, 7:37] = roi > 0.3
        np.testing.assert_array_equal(mask, ref_mask)
        gate = np.zeros((32, 40), bool)
        gate[4:21, 6:26] = True
        gate &= logits > 0.3
        if r:
            gate = cv2.dilate(gate.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
        assert found
        np.testing.assert_array_equal(kps, decode_keypoints(maps, gate, 4.0))
    empty = np.zeros((60, 80), bool)
    found, kps = instance(np.full((3, 3), -1, np.float32), 0, 0, 0.3, logits, box_map, 2, maps,
                          4.0, empty)
    assert not found and not empty.any() and not kps.any()
