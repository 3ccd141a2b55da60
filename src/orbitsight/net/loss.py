"""The training loss, as pure functions of the network outputs and the targets.

Terms (YOLACT's, with focal classification, plus the keypoints-mask term):
  classification: sigmoid focal loss over all non-ignored anchors / positives;
  box: smooth L1 on the encoded box of positive anchors / positives;
  mask: per positive, BCE of (prototypes x coefficients) against the ground-truth
    mask inside the ground-truth box, normalised by the box area (YOLACT);
  keypoints: CenterNet's penalty-reduced focal loss on the keypoint maps /
    number of keypoints;
  semantic: per-class BCE on P3, an auxiliary term as in YOLACT.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F

from orbitsight.net.anchors import anchors_cxcywh, encode_boxes
from orbitsight.net.config import NetConfig


@dataclass(frozen=True)
class LossWeights:
    """Weight of each loss term."""

    cls: float = 1.0
    box: float = 1.5
    mask: float = 4.0
    keypoints: float = 1.0
    semantic: float = 1.0
    max_mask_positives: int = 64
    """Positives per image that train the mask term (sampled, as YOLACT does)."""


def focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.25,
               gamma: float = 2.0) -> torch.Tensor:
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    pt = p * target + (1 - p) * (1 - target)
    w = alpha * target + (1 - alpha) * (1 - target)
    return (w * (1 - pt) ** gamma * ce).sum()


def heatmap_focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet's loss: positives where target == 1, negatives weighted by (1 - t)^4."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target >= 1.0
    pos_loss = -(torch.log(p) * (1 - p) ** 2)[pos].sum()
    neg_loss = -(torch.log(1 - p) * p ** 2 * (1 - target) ** 4)[~pos].sum()
    return (pos_loss + neg_loss) / pos.sum().clamp(min=1)


def yolact_kp_loss(outputs: tuple, batch: dict, net: NetConfig,
                   w: LossWeights | None = None, generator: torch.Generator | None = None
                   ) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss and its terms for one batch.

    outputs: the network's (scores, boxes, coefs, protos, keypoint_maps, semantic);
    batch: collated make_sample dicts (match (B, A), heat, semantic as tensors;
    boxes, labels, masks as lists of per-image tensors)."""
    w = w or LossWeights()
    scores, deltas, coefs, protos, kp_maps, semantic = outputs
    B, A, C = scores.shape
    anchors = anchors_cxcywh(net)
    match = batch["match"]
    device = scores.device
    cls_t = torch.zeros_like(scores)
    keep = match != -2
    pos = match >= 0
    n_pos = pos.sum().clamp(min=1).float()
    box_terms, mask_terms = [], []
    Hp, Wp = protos.shape[-2:]
    for b in range(B):
        pb = torch.nonzero(pos[b]).squeeze(1)
        if len(pb) == 0:
            continue
        g = match[b, pb]
        labels = batch["labels"][b].to(device)
        cls_t[b, pb, labels[g]] = 1.0
        gt_boxes = batch["boxes"][b]
        tgt = encode_boxes(gt_boxes.numpy()[g.cpu().numpy()], anchors[pb.cpu().numpy()])
        box_terms.append(F.smooth_l1_loss(deltas[b, pb], torch.from_numpy(tgt).to(device),
                                          reduction="sum", beta=0.11))
        if len(pb) > w.max_mask_positives:
            sel = torch.randperm(len(pb), generator=generator)[: w.max_mask_positives]
            pb, g = pb[sel.to(device)], g[sel.to(device)]
        pred = (coefs[b, pb] @ protos[b].reshape(protos.shape[1], -1)).reshape(-1, Hp, Wp)
        gt_m = batch["masks"][b].to(device)[g]
        bx = (gt_boxes.to(device)[g] / net.proto_stride)
        xs = (torch.arange(Wp, device=device).float() + 0.5)[None, None, :]
        ys = (torch.arange(Hp, device=device).float() + 0.5)[None, :, None]
        x0, y0, x1, y1 = (bx[:, i, None, None] for i in range(4))
        inside = ((xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)).float()
        bce = F.binary_cross_entropy_with_logits(pred, gt_m, reduction="none") * inside
        area = inside.sum((1, 2)).clamp(min=1)
        mask_terms.append((bce.sum((1, 2)) / area).mean())
    l_cls = focal_loss(scores[keep], cls_t[keep]) / n_pos
    l_box = torch.stack(box_terms).sum() / n_pos if box_terms else scores.sum() * 0
    l_mask = torch.stack(mask_terms).mean() if mask_terms else scores.sum() * 0
    l_kp = heatmap_focal_loss(kp_maps, batch["heat"].to(device))
    l_sem = F.binary_cross_entropy_with_logits(semantic, batch["semantic"].to(device))
    total = (w.cls * l_cls + w.box * l_box + w.mask * l_mask + w.keypoints * l_kp
             + w.semantic * l_sem)
    terms = {k: float(v.detach()) for k, v in (("cls", l_cls), ("box", l_box), ("mask", l_mask),
                                               ("kp", l_kp), ("sem", l_sem))}
    return total, terms


def collate(samples: list[dict]) -> dict:
    """make_sample dicts -> a batch (stacked where shapes agree, lists otherwise)."""
    out = {}
    for key in ("image", "heat", "semantic", "match"):
        out[key] = torch.from_numpy(np.stack([s[key] for s in samples]))
    for key in ("boxes", "labels", "masks"):
        out[key] = [torch.from_numpy(s[key]) for s in samples]
    return out
