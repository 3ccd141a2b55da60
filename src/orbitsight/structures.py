"""The small frozen containers that pass between the pipeline's stages.

Shapes, dtypes and frames are in each field's docstring.  Conventions: OpenCV
camera axes, metres, pixels with centres at integer coordinates, ``T_a_b``
maps frame b to frame a.  Images are in the left camera's *original* pixel
grid (distorted, as recorded), never the rectified one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Detection:
    """One object found in the left image by the network or the oracle."""

    category_id: int
    """Catalog class number (1-based)."""
    class_name: str
    """Catalog class name."""
    score: float
    """Confidence in [0, 1]."""
    mask: np.ndarray
    """(H, W) bool instance mask, left image."""
    keypoints: np.ndarray
    """(k, 3) float64 (x, y, p): left-image pixels and presence probability, catalog
    order; p = 0 where the detector predicts no keypoint."""
    bbox: tuple[float, float, float, float] | None = None
    """(x, y, w, h) COCO box in pixels; None means "from the mask"."""
    extra: dict = field(default_factory=dict, compare=False)
    """Detector-specific facts (the oracle records the ground-truth instance id)."""


@dataclass(frozen=True)
class DepthFrame:
    """Depth of one frame in the left camera, on the left image's pixel grid."""

    depth: np.ndarray
    """(H, W) float32 z in metres, left camera frame; NaN where invalid."""
    points_cam: np.ndarray
    """(H, W, 3) float32 organised point cloud, left camera frame; NaN where invalid."""
    source: str = "stereo"
    """'stereo' (computed from the pair) or 'sensor' (the recording's depth/)."""
    loose: DepthFrame | None = None
    """Stereo only, when asked for (``StereoConfig.obstacle_layer``): the same pair's
    depth with fewer checks (no edge band), denser and noisier, for the map's obstacle
    layer; None otherwise."""

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool: pixels with a depth."""
        return np.isfinite(self.depth)


@dataclass(frozen=True)
class LiftedKeypoints:
    """Keypoints of one detection lifted onto the depth map."""

    points_cam: np.ndarray
    """(k, 3) float64 left camera frame; NaN rows where the keypoint is missing."""
    valid: np.ndarray
    """(k,) bool: the keypoint was predicted and has depth support."""
    weight: np.ndarray
    """(k,) float64 in [0, 1]: confidence for fitting (p times depth support)."""
    rays: np.ndarray | None = None
    """(k, 3) float64 rays scaled to z = 1 of the predicted keypoints inside the image,
    with or without depth (NaN rows otherwise); None when not computed.  A keypoint
    seen in 2-D but without depth still fixes its ray (``fit.object``)."""
    presence: np.ndarray | None = None
    """(k,) float64 the detector's p of the keypoints that have a ray (0 elsewhere)."""


@dataclass(frozen=True)
class RefinedObject:
    """A detection after the 3-D min-cut refinement."""

    mask: np.ndarray
    """(H, W) bool refined mask, left image."""
    points_cam: np.ndarray
    """(N, 3) float64 the object's points, left camera frame."""


@dataclass(frozen=True)
class ObjectEstimate:
    """A replacing model placed in the scene: class, parameters and pose."""

    class_name: str
    category_id: int
    score: float
    params: dict[str, float]
    """Template parameters, inside the catalog ranges."""
    T_cam_obj: np.ndarray
    """(4, 4) float64 template frame to left camera frame."""
    T_world_obj: np.ndarray
    """(4, 4) float64 template frame to world frame."""
    detection: int
    """Index of the detection this came from, in the frame's detections."""
    residual_m: float = float("nan")
    """RMS signed distance of the refined points to the fitted model, metres."""
    extra: dict = field(default_factory=dict, compare=False)
