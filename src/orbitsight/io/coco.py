"""COCO ground truth and results: masks as RLE, categories from the catalog.

Keypoint visibility in the COCO files follows the catalog's OKS rule, "keypoints
that are not visible in the ground truth do not count": a keypoint hidden by
another surface (our visibility 1) is written with v = 0, so pycocotools skips
it; the exact 0/1/2 visibilities stay in ``gt/frames/``.
"""

from __future__ import annotations

import cv2
import numpy as np
from pycocotools import mask as mask_utils


def encode_mask(mask: np.ndarray) -> dict:
    """(H, W) bool mask -> COCO RLE ``{"size": [H, W], "counts": str}``."""
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode("ascii")
    return rle


def decode_mask(rle: dict) -> np.ndarray:
    """COCO RLE -> (H, W) bool mask."""
    counts = rle["counts"]
    if isinstance(counts, str):
        counts = counts.encode("ascii")
    rle = {"size": rle["size"], "counts": counts}
    return mask_utils.decode(rle).astype(bool)


def mask_bbox(mask: np.ndarray) -> list[float] | None:
    """COCO [x, y, w, h] of the pixels in ``mask`` (pixel-edge convention); None when empty."""
    m = np.ascontiguousarray(mask, dtype=bool).view(np.uint8)
    if m.ndim != 2:
        raise ValueError(f"mask_bbox needs a 2-D mask, got shape {mask.shape}")
    x, y, w, h = cv2.boundingRect(m)  # one SIMD pass; np.nonzero lists every pixel
    if w == 0:
        return None
    return [float(x), float(y), float(w), float(h)]


def coco_categories() -> list[dict]:
    """The catalog's classes as COCO categories, keypoint names in catalog order."""
    from orbitsight.catalog import CLASS_NAMES, get_template

    cats = []
    for name in CLASS_NAMES:
        tpl = get_template(name)
        cats.append(
            {
                "id": tpl.category_id,
                "name": tpl.name,
                "supercategory": "target",
                "keypoints": list(tpl.keypoint_names),
                "skeleton": [],
            }
        )
    return cats


def coco_keypoints(kp_image: np.ndarray, visibility: np.ndarray) -> tuple[list[float], int]:
    """(k, 2) pixels and (k,) 0/1/2 visibility -> flat COCO keypoints and num_keypoints."""
    flat: list[float] = []
    n = 0
    for (x, y), v in zip(kp_image, visibility, strict=True):
        visible = int(v) == 2
        n += visible
        flat += [round(float(x), 3), round(float(y), 3), 2 if visible else 0]
    return flat, n
