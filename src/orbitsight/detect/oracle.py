"""The oracle detector: a recording's ground-truth masks and keypoints, optionally
degraded the way a network's output would be.

It feeds the geometry stages through the same interface as the network
(``detector(frame, left_image) -> list[Detection]``), so stages 3–4 can be built
and measured before the network exists.  Degradations are drawn from a
generator seeded by (seed, frame), so a run is reproducible.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from orbitsight.errors import RecordingError
from orbitsight.io.coco import decode_mask, mask_bbox
from orbitsight.io.recording import frame_name
from orbitsight.structures import Detection

MASK_MODES = ("clean", "erode", "dilate", "shift", "bleed", "mixed")


@dataclass(frozen=True)
class OracleConfig:
    """How the oracle degrades the ground truth."""

    keypoint_noise_px: float = 0.0
    """Std of Gaussian noise added to each keypoint's x and y, pixels."""
    drop_keypoints: float = 0.0
    """Probability that a visible keypoint is dropped (reported with p = 0)."""
    mask_mode: str = "clean"
    """'clean', 'erode', 'dilate', 'shift', 'bleed' (one-sided spill onto the
    neighbourhood) or 'mixed' (one of the four per object)."""
    mask_px: int = 3
    """Size of the mask degradation in pixels (kernel radius or shift)."""
    min_area_px: int = 64
    """Objects with fewer visible pixels are not reported (a network misses them too)."""
    seed: int = 0
    """Seed of the degradations (combined with the frame number)."""

    def __post_init__(self):
        if self.mask_mode not in MASK_MODES:
            raise ValueError(f"mask_mode must be one of {MASK_MODES}, got {self.mask_mode!r}")
        if self.keypoint_noise_px < 0 or not 0 <= self.drop_keypoints <= 1 or self.mask_px < 0:
            raise ValueError("oracle degradations must be non-negative (drop in [0, 1])")


#: The issue's evaluation setting: keypoint noise 2 px, degraded masks, a few drops.
DEGRADED = OracleConfig(keypoint_noise_px=2.0, drop_keypoints=0.05, mask_mode="mixed", mask_px=3)


def _disk(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def degrade_mask(mask: np.ndarray, mode: str, px: int, rng: np.random.Generator) -> np.ndarray:
    """(H, W) bool mask degraded by ``mode`` (see OracleConfig.mask_mode)."""
    if mode == "mixed":
        mode = str(rng.choice(["erode", "dilate", "shift", "bleed"]))
    if mode == "clean" or px == 0:
        return mask.copy()
    m8 = mask.astype(np.uint8)
    if mode == "erode":
        out = cv2.erode(m8, _disk(px)).astype(bool)
        return out if out.any() else mask.copy()  # a thin object must not vanish
    if mode == "dilate":
        return cv2.dilate(m8, _disk(px)).astype(bool)
    if mode == "shift":
        ang = rng.uniform(0, 2 * np.pi)
        dx, dy = px * np.cos(ang), px * np.sin(ang)
        M = np.float32([[1, 0, dx], [0, 1, dy]])
        h, w = mask.shape
        return cv2.warpAffine(m8, M, (w, h), flags=cv2.INTER_NEAREST).astype(bool)
    # bleed: a spill of 2*px onto one side of the object, as a network leaks into
    # a neighbour of similar colour.
    grown = cv2.dilate(m8, _disk(2 * px)).astype(bool)
    ys, xs = np.nonzero(mask)
    cy, cx = ys.mean(), xs.mean()
    ang = rng.uniform(0, 2 * np.pi)
    yy, xx = np.mgrid[: mask.shape[0], : mask.shape[1]]
    side = (xx - cx) * np.cos(ang) + (yy - cy) * np.sin(ang) > 0
    return mask | (grown & side)


class OracleDetector:
    """Ground truth of a generated recording served as detections."""

    def __init__(self, recording: str | Path, cfg: OracleConfig = OracleConfig()):
        self.root = Path(recording)
        self.cfg = cfg
        if not (self.root / "gt" / "frames").is_dir():
            raise RecordingError(
                f"{self.root / 'gt'}: no ground truth here; the oracle detector needs a "
                "recording made by `orbitsight generate`"
            )

    def with_config(self, **changes) -> OracleDetector:
        return OracleDetector(self.root, replace(self.cfg, **changes))

    def ground_truth(self, frame: int) -> dict:
        path = self.root / "gt" / "frames" / frame_name(frame).replace(".png", ".json")
        if not path.is_file():
            raise RecordingError(f"{path}: no ground truth for frame {frame}")
        return json.loads(path.read_text())

    def __call__(self, frame: int, image: np.ndarray | None = None) -> list[Detection]:
        cfg = self.cfg
        rng = np.random.default_rng([cfg.seed, frame])
        out = []
        for t in self.ground_truth(frame)["targets"]:
            if t["area"] < cfg.min_area_px:
                continue
            mask = degrade_mask(decode_mask(t["segmentation"]), cfg.mask_mode, cfg.mask_px, rng)
            kp = np.asarray(t["keypoints"], dtype=np.float64).reshape(-1, 3)
            visible = kp[:, 2] == 2
            xy = kp[:, :2] + rng.normal(0.0, cfg.keypoint_noise_px, size=(len(kp), 2)) \
                if cfg.keypoint_noise_px > 0 else kp[:, :2].copy()
            keep = visible & (rng.random(len(kp)) >= cfg.drop_keypoints)
            p = keep.astype(np.float64)
            xy[~keep] = 0.0
            out.append(
                Detection(
                    category_id=int(t["category_id"]),
                    class_name=t["class"],
                    score=1.0,
                    mask=mask,
                    keypoints=np.concatenate([xy, p[:, None]], axis=1),
                    bbox=mask_bbox(mask),
                    extra={"gt_instance_id": int(t["id"])},
                )
            )
        return out
