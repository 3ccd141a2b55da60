"""Decoding of the network's plain tensors into detections, in NumPy.

The one post-processor that the PyTorch path and the ONNX Runtime path both
call: class scores -> Fast NMS per class -> masks (prototypes x coefficients,
cropped to the box) -> keypoints from the class's keypoint maps gated by the
instance's mask, sub-pixel by a parabola through the peak.

Network outputs for one image (batch dimension removed):
  scores (A, C) logits; boxes (A, 4) box regression; coefs (A, k) mask
  coefficients in [-1, 1]; protos (k, Hp, Wp) prototypes; keypoint_maps
  (Ktot, Hp, Wp) logits, one channel per (class, keypoint).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from orbitsight.net._kernels import instance, keypoint_peaks
from orbitsight.net.anchors import anchors_cxcywh, box_iou, decode_boxes
from orbitsight.net.config import DecodeConfig, NetConfig

OUTPUT_NAMES = ("scores", "boxes", "coefs", "protos", "keypoint_maps")


@dataclass(frozen=True)
class RawDetection:
    """One decoded detection, camera-image pixels."""

    category_id: int
    score: float
    box: np.ndarray
    """(4,) float64 x0, y0, x1, y1, camera-image pixels."""
    mask: np.ndarray
    """(H, W) bool, camera image."""
    keypoints: np.ndarray
    """(k, 3) float64 (x, y, p), camera-image pixels, catalog order."""


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def fast_nms(boxes: np.ndarray, scores: np.ndarray, iou: float, top_k: int,
             classes: np.ndarray | None = None) -> np.ndarray:
    """YOLACT's Fast NMS: indices (into the inputs) kept, best first within each class.

    A box is dropped when any higher-scored box of its class overlaps it by more than
    ``iou``, whether or not that box was itself dropped (the matrix form, no loop).
    ``classes``: (N,) class of each box, all classes in one IoU matrix (None: one
    class); at most ``top_k`` boxes per class take part.  Kept indices come class by
    class in increasing class order."""
    n = len(scores)
    cls = np.zeros(n, np.int64) if classes is None else np.asarray(classes)
    order = np.lexsort((-scores, cls))  # by class, then by score; stable on ties
    if n == 0:
        return order
    cs = cls[order]
    rank = np.arange(n) - np.searchsorted(cs, cs, side="left")
    order, cs = order[rank < top_k], cs[rank < top_k]
    keep = np.ones(len(order), bool)
    # One IoU block per class (classes are contiguous in ``order``).
    edges = np.flatnonzero(np.diff(cs)) + 1
    for a, b in zip(np.r_[0, edges], np.r_[edges, len(order)], strict=True):
        m = np.triu(box_iou(boxes[order[a:b]], boxes[order[a:b]]), k=1)
        keep[a:b] = m.max(0, initial=0.0) <= iou
    return order[keep]


def _mask_roi(logits: np.ndarray, box_img: np.ndarray, size: tuple[int, int],
              img_per_map: float) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """Bilinear upsampling of one instance's mask logits inside its box only."""
    w, h = size
    u0, v0 = max(int(np.floor(box_img[0])), 0), max(int(np.floor(box_img[1])), 0)
    u1, v1 = min(int(np.ceil(box_img[2])), w), min(int(np.ceil(box_img[3])), h)
    if u1 <= u0 or v1 <= v0:
        return np.zeros((0, 0), np.float32), (0, 0, 0, 0)
    s = 1.0 / img_per_map
    # map coordinate of camera pixel (u, v): (u + 0.5) * s - 0.5 (pixel centres)
    M = np.float32([[s, 0, (u0 + 0.5) * s - 0.5], [0, s, (v0 + 0.5) * s - 0.5]])
    roi = cv2.warpAffine(logits, M, (u1 - u0, v1 - v0),
                         flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_REPLICATE)
    return roi, (u0, v0, u1, v1)


def decode_keypoints(maps: np.ndarray, gate: np.ndarray, img_per_map: float) -> np.ndarray:
    """(k, Hp, Wp) keypoint logits of one class and an (Hp, Wp) bool gate ->
    (k, 3) (x, y, p) in camera pixels; rows of zeros when the gate is empty.

    Each map's peak inside the gate, sub-pixel by a parabola through its neighbours
    (``_kernels.keypoint_peaks``)."""
    return keypoint_peaks(np.ascontiguousarray(maps, np.float32),
                          np.ascontiguousarray(gate, bool), float(img_per_map))


def decode(outputs: dict[str, np.ndarray] | tuple, net: NetConfig,
           cfg: DecodeConfig | None = None) -> list[RawDetection]:
    """One image's network outputs (see the module docstring) -> detections, best first."""
    cfg = cfg or DecodeConfig()
    if not isinstance(outputs, dict):
        outputs = dict(zip(OUTPUT_NAMES, outputs, strict=True))
    scores = _sigmoid(np.asarray(outputs["scores"], np.float32))
    A, C = scores.shape
    anchors = anchors_cxcywh(net)
    if len(anchors) != A:
        raise ValueError(f"network gave {A} anchors, the config expects {len(anchors)}")
    cand_idx, cand_cls = np.nonzero(scores > cfg.score_threshold)
    if len(cand_idx) == 0:
        return []
    boxes_all = decode_boxes(outputs["boxes"][cand_idx], anchors[cand_idx])
    cand_score = scores[cand_idx, cand_cls]
    keep = fast_nms(boxes_all, cand_score, cfg.nms_iou, cfg.top_k, cand_cls)
    keep = keep[np.argsort(-cand_score[keep], kind="stable")][: cfg.max_detections]

    protos = np.asarray(outputs["protos"], np.float32)  # no copy when already float32
    k, Hp, Wp = protos.shape
    kp_maps = np.asarray(outputs["keypoint_maps"], np.float32)
    img_per_map = net.proto_stride / net.input_scale
    W, H = net.image_size
    thr = float(np.log(cfg.mask_threshold / (1 - cfg.mask_threshold)))
    wpx, hpx = net.input_size
    # every kept detection's mask logits in one product
    all_logits = (np.asarray(outputs["coefs"], np.float32)[cand_idx[keep]]
                  @ protos.reshape(k, -1)).reshape(-1, Hp, Wp)
    dets = []
    for i, logits in zip(keep, all_logits, strict=True):
        c = int(cand_cls[i])
        box_in = np.clip(boxes_all[i], 0, [wpx, hpx, wpx, hpx])
        box_img = box_in / net.input_scale
        roi, (u0, v0, u1, v1) = _mask_roi(logits, box_img, (W, H), img_per_map)
        if not roi.size:
            continue
        # mask, keypoint gate (the cropped map-resolution mask, dilated) and keypoints
        mask = np.zeros((H, W), bool)
        off = net.keypoint_offset(c + 1)
        found, kps = instance(roi, u0, v0, thr, logits,
                              np.floor(box_in / net.proto_stride).astype(np.int64),
                              int(cfg.keypoint_gate_px), kp_maps[off: off + net.keypoint_counts[c]],
                              float(img_per_map), mask)
        if not found:
            continue
        kps[kps[:, 2] < cfg.keypoint_threshold, 2] = 0.0
        dets.append(RawDetection(c + 1, float(cand_score[i]), box_img.astype(np.float64),
                                 mask, kps))
    return dets
