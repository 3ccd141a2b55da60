"""Anchors and the box encoding, in NumPy, shared by the loss and the decoder.

Anchor order: level (P3..P6), then row, then column, then aspect ratio — the
order in which the prediction head's outputs are flattened.
Boxes are (x0, y0, x1, y1) in network-input pixels.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from orbitsight.net.config import NetConfig

#: SSD/YOLACT variances of the (centre, size) encoding.
VARIANCES = (0.1, 0.2)


@lru_cache(maxsize=8)
def _anchors(cfg: NetConfig) -> np.ndarray:
    w, h = cfg.input_size
    out = []
    for stride, scale in zip(cfg.strides, cfg.anchor_scales, strict=True):
        gw, gh = -(-w // stride), -(-h // stride)
        ys, xs = np.mgrid[0:gh, 0:gw]
        cx = (xs.ravel() + 0.5) * stride
        cy = (ys.ravel() + 0.5) * stride
        per = []
        for r in cfg.anchor_ratios:
            aw, ah = scale * np.sqrt(r), scale / np.sqrt(r)
            per.append(np.stack([cx, cy, np.full_like(cx, aw), np.full_like(cy, ah)], 1))
        out.append(np.stack(per, 1).reshape(-1, 4))
    a = np.concatenate(out).astype(np.float32)
    a.setflags(write=False)
    return a


def anchors_cxcywh(cfg: NetConfig) -> np.ndarray:
    """(A, 4) float32 anchors (cx, cy, w, h), network-input pixels."""
    return _anchors(cfg)


def level_sizes(cfg: NetConfig) -> list[tuple[int, int]]:
    """(rows, cols) of each level's grid."""
    w, h = cfg.input_size
    return [(-(-h // s), -(-w // s)) for s in cfg.strides]


def encode_boxes(boxes: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """(N, 4) x0y0x1y1 boxes matched to (N, 4) cxcywh anchors -> (N, 4) regression targets."""
    cx = (boxes[:, 0] + boxes[:, 2]) / 2
    cy = (boxes[:, 1] + boxes[:, 3]) / 2
    bw = np.maximum(boxes[:, 2] - boxes[:, 0], 1e-3)
    bh = np.maximum(boxes[:, 3] - boxes[:, 1], 1e-3)
    v0, v1 = VARIANCES
    return np.stack([(cx - anchors[:, 0]) / (v0 * anchors[:, 2]),
                     (cy - anchors[:, 1]) / (v0 * anchors[:, 3]),
                     np.log(bw / anchors[:, 2]) / v1,
                     np.log(bh / anchors[:, 3]) / v1], 1).astype(np.float32)


def decode_boxes(deltas: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """(N, 4) regression outputs and (N, 4) cxcywh anchors -> (N, 4) x0y0x1y1 boxes."""
    v0, v1 = VARIANCES
    d = deltas.astype(np.float32)
    cx = anchors[:, 0] + d[:, 0] * v0 * anchors[:, 2]
    cy = anchors[:, 1] + d[:, 1] * v0 * anchors[:, 3]
    w = anchors[:, 2] * np.exp(np.clip(d[:, 2] * v1, -6, 6))
    h = anchors[:, 3] * np.exp(np.clip(d[:, 3] * v1, -6, 6))
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)


def cxcywh_to_xyxy(a: np.ndarray) -> np.ndarray:
    return np.concatenate([a[:, :2] - a[:, 2:] / 2, a[:, :2] + a[:, 2:] / 2], 1)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 4) and (M, 4) x0y0x1y1 boxes -> (N, M) IoU."""
    # Per coordinate column: (N, M) arrays only, no (N, M, 2) temporaries to reduce.
    w = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    h = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.maximum(w, 0) * np.maximum(h, 0)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


def match_anchors(gt_boxes: np.ndarray, cfg: NetConfig, pos_iou: float = 0.45,
                  neg_iou: float = 0.35) -> np.ndarray:
    """YOLACT's matching: (A,) int64, the matched ground-truth index per anchor,
    -1 background, -2 ignored (IoU between the thresholds).  Every ground truth
    keeps its best anchor even below ``pos_iou``."""
    anchors = anchors_cxcywh(cfg)
    out = np.full(len(anchors), -1, np.int64)
    if len(gt_boxes) == 0:
        return out
    iou = box_iou(cxcywh_to_xyxy(anchors), gt_boxes.astype(np.float32))
    best_gt = iou.argmax(1)
    best_iou = iou.max(1)
    out[best_iou >= pos_iou] = best_gt[best_iou >= pos_iou]
    out[(best_iou >= neg_iou) & (best_iou < pos_iou)] = -2
    for g in range(len(gt_boxes)):
        out[int(iou[:, g].argmax())] = g
    return out
