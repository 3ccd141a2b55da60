"""Training data from generated recordings (NumPy; no torch here).

``build_cache`` gathers the left images and ground truth of one or more
recordings into one folder (images as a uint8 memmap, annotations as JSON) so
epochs do not re-read PNGs; ``make_sample`` turns one cached frame into the
network's training targets with augmentation, seeded by (seed, epoch, index)
so that a run is reproducible and resumes exactly.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from orbitsight.errors import OrbitsightError
from orbitsight.io.coco import decode_mask
from orbitsight.io.recording import Recording, atomic_path, frame_name, recording_dirs
from orbitsight.net.anchors import match_anchors
from orbitsight.net.config import NetConfig

CACHE_VERSION = 1


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation of training samples (geometry keeps keypoint identity: no flips,
    since a mirrored ORU box is not an ORU box)."""

    zoom_prob: float = 0.6
    """Probability of a random zoom (else the plain resize used at run time)."""
    zoom_range: tuple[float, float] = (0.75, 1.6)
    """Scale factor range; below 1 the frame shrinks onto black space."""
    gain_range: tuple[float, float] = (0.6, 1.5)
    """Exposure gain."""
    gamma_range: tuple[float, float] = (0.8, 1.25)
    noise_max: float = 4.0
    """Largest std of added Gaussian noise, grey levels."""
    blur_prob: float = 0.2
    min_area_px: int = 12
    """Instances smaller than this in the network input are not trained on."""
    heat_sigma: float = 1.0
    """Std of the keypoint-map Gaussians, map pixels."""


def build_cache(recordings: list[str | Path], out: str | Path, net: NetConfig,
                progress: bool = True) -> Path:
    """Collect left images + ground truth of the recordings into ``out``."""
    out = Path(out)
    index = out / "index.json"
    recs = recording_dirs(recordings)
    if index.is_file():
        meta = json.loads(index.read_text())
        same = meta.get("recordings") == [str(r) for r in recs]
        if meta.get("version") == CACHE_VERSION and same:
            return out
    items = []
    for r in recs:
        rec = Recording(r)
        if tuple(rec.rig.image_size) != tuple(net.image_size):
            raise OrbitsightError(f"{r}/rig.json: image size {rec.rig.image_size} but the "
                                  f"network serves {net.image_size}")
        for f in rec.frames:
            gt = r / "gt" / "frames" / frame_name(f).replace(".png", ".json")
            if not gt.is_file():
                raise OrbitsightError(f"{gt}: missing; training needs generated recordings")
            items.append((rec, f, gt))
    out.mkdir(parents=True, exist_ok=True)
    W, H = net.image_size
    images = np.lib.format.open_memmap(out / "images.npy.partial", mode="w+", dtype=np.uint8,
                                       shape=(len(items), H, W, 3))
    anns = []
    for n, (rec, f, gt) in enumerate(tqdm(items, desc="cache", unit="frame",
                                          disable=not progress, file=sys.stderr)):
        img = rec.left(f)
        images[n] = img if img.ndim == 3 else np.repeat(img[..., None], 3, 2)
        g = json.loads(gt.read_text())
        anns.append([{"category_id": t["category_id"], "segmentation": t["segmentation"],
                      "keypoints": t["keypoints"]} for t in g["targets"] if t["area"] > 0])
    images.flush()
    del images
    (out / "images.npy.partial").replace(out / "images.npy")
    with atomic_path(out / "annotations.json") as tmp:
        tmp.write_text(json.dumps(anns))
    with atomic_path(index) as tmp:
        tmp.write_text(json.dumps({"version": CACHE_VERSION, "frames": len(items),
                                   "recordings": [str(r) for r in recs]}))
    return out


class CachedFrames:
    """Read access to a cache made by build_cache."""

    def __init__(self, root: str | Path):
        root = Path(root)
        self.images = np.load(root / "images.npy", mmap_mode="r")
        self.anns = json.loads((root / "annotations.json").read_text())

    def __len__(self) -> int:
        return len(self.anns)


def _affine(rng: np.random.Generator, net: NetConfig, aug: AugmentConfig | None) -> np.ndarray:
    """(2, 3) camera image -> network input map (pixel centres at integers)."""
    W, H = net.image_size
    s = 1.0
    if aug is not None and rng.random() < aug.zoom_prob:
        s = float(rng.uniform(*aug.zoom_range))
    a = net.input_scale * s
    valid_w, valid_h = W * net.input_scale, H * net.input_scale
    span_x, span_y = valid_w - W * a, valid_h - H * a   # <0: zoom in, >0: zoom out
    ox = rng.uniform(min(span_x, 0), max(span_x, 0)) if span_x else 0.0
    oy = rng.uniform(min(span_y, 0), max(span_y, 0)) if span_y else 0.0
    return np.float32([[a, 0, 0.5 * a - 0.5 + ox], [0, a, 0.5 * a - 0.5 + oy]])


def _photometric(img: np.ndarray, rng: np.random.Generator, aug: AugmentConfig) -> np.ndarray:
    x = img.astype(np.float32) / 255.0
    x = x ** rng.uniform(*aug.gamma_range)
    x = x * rng.uniform(*aug.gain_range) * rng.uniform(0.95, 1.05, size=3)
    x = x * 255.0
    if rng.random() < aug.blur_prob:
        x = cv2.GaussianBlur(x, (3, 3), 0)
    x += rng.normal(0.0, rng.uniform(0, aug.noise_max), size=x.shape)
    return np.clip(x, 0, 255).astype(np.uint8)


def network_input(image: np.ndarray, net: NetConfig) -> np.ndarray:
    """(H, W, 3) uint8 camera image -> (3, h, w) float32 network input (run-time path)."""
    w, h = net.input_size
    small = cv2.resize(image, None, fx=net.input_scale, fy=net.input_scale,
                       interpolation=cv2.INTER_AREA)
    x = np.zeros((h, w, 3), np.float32)
    x[: small.shape[0], : small.shape[1]] = small
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def make_sample(frames: CachedFrames, index: int, net: NetConfig, aug: AugmentConfig | None,
                seed: int, epoch: int) -> dict:
    """Training targets of one frame.

    Returns image (3, h, w) float32; boxes (n, 4) float32 x0y0x1y1 input pixels;
    labels (n,) int64 0-based; masks (n, Hp, Wp) float32; match (A,) int64
    (matched box per anchor, -1 background, -2 ignored); heat (Ktot, Hp, Wp)
    float32 keypoint targets; semantic (C, h/8, w/8) float32.
    """
    rng = np.random.default_rng([seed, epoch, index])
    aug_ = aug or AugmentConfig()
    w, h = net.input_size
    valid_h = int(round(net.image_size[1] * net.input_scale))
    M = _affine(rng, net, aug)
    img = cv2.warpAffine(np.asarray(frames.images[index]), M, (w, h), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if aug is not None:
        img = _photometric(img, rng, aug)
    img[valid_h:] = 0
    Wp, Hp = net.proto_size
    stride8 = net.strides[0]
    heat = np.zeros((net.num_keypoint_channels, Hp, Wp), np.float32)
    semantic = np.zeros((net.num_classes, h // stride8, w // stride8), np.float32)
    boxes, labels, masks = [], [], []
    yy, xx = np.mgrid[0:Hp, 0:Wp].astype(np.float32)
    for ann in frames.anns[index]:
        m = cv2.warpAffine(decode_mask(ann["segmentation"]).astype(np.float32), M, (w, h),
                           flags=cv2.INTER_LINEAR) > 0.5
        m[valid_h:] = False
        if m.sum() < aug_.min_area_px:
            continue
        ys, xs = np.nonzero(m)
        c = ann["category_id"] - 1
        boxes.append([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])
        labels.append(c)
        mf = m.astype(np.float32)
        masks.append(cv2.resize(mf, (Wp, Hp), interpolation=cv2.INTER_AREA))
        sem = cv2.resize(mf, semantic.shape[:0:-1], interpolation=cv2.INTER_AREA) > 0.5
        semantic[c][sem] = 1.0
        off = net.keypoint_offset(c + 1)
        for j, (x, y, v) in enumerate(ann["keypoints"]):
            if v != 2:
                continue
            xi, yi = M[0, 0] * x + M[0, 2], M[1, 1] * y + M[1, 2]
            if not (0 <= xi < w and 0 <= yi < valid_h):
                continue
            xm = (xi + 0.5) / net.proto_stride - 0.5
            ym = (yi + 0.5) / net.proto_stride - 0.5
            g = np.exp(-((xx - xm) ** 2 + (yy - ym) ** 2) / (2 * aug_.heat_sigma ** 2))
            cx, cy = int(np.clip(round(xm), 0, Wp - 1)), int(np.clip(round(ym), 0, Hp - 1))
            g[cy, cx] = 1.0   # the positive cell of the focal loss
            np.maximum(heat[off + j], g, out=heat[off + j])
    boxes_a = np.asarray(boxes, np.float32).reshape(-1, 4)
    return {
        "image": np.ascontiguousarray(img.transpose(2, 0, 1)).astype(np.float32),
        "boxes": boxes_a,
        "labels": np.asarray(labels, np.int64),
        "masks": np.asarray(masks, np.float32).reshape(-1, Hp, Wp),
        "match": match_anchors(boxes_a, net),
        "heat": heat,
        "semantic": semantic,
    }
