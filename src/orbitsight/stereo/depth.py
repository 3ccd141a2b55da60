"""Depth and organised point clouds in the LEFT camera's original pixel grid.

Stereo: rectify -> match -> for every original left pixel, sample the rectified
disparity at its rectified coordinate (validity-aware bilinear), triangulate
in the rectified frame and rotate back with R1^T.  A recording with ``depth/``
(an RGB-D sensor) is used as is.
"""

from __future__ import annotations

import time
from functools import lru_cache

import numpy as np

from orbitsight.camera import pixel_rays
from orbitsight.errors import CalibrationError, RecordingError
from orbitsight.io.recording import Recording, frame_name
from orbitsight.io.rig import Rig
from orbitsight.stereo.config import StereoConfig
from orbitsight.stereo.matcher import match, sample_disparity
from orbitsight.stereo.rectify import Rectification, rectification
from orbitsight.structures import DepthFrame

#: Bilinear samples need at least this share of weight on valid disparities.
MIN_VALID_WEIGHT = 0.5
#: A bilinear sample farther than this (px) from its nearest neighbour straddles an edge.
MAX_SAMPLE_SPREAD_PX = 1.0


def _check_image(image: np.ndarray, rig: Rig, name: str) -> None:
    if not isinstance(image, np.ndarray):
        raise RecordingError(f"{name} image is missing (got {type(image).__name__})")
    if image.dtype != np.uint8:
        if np.issubdtype(image.dtype, np.floating) and np.isnan(image).any():
            n = int(np.isnan(image.reshape(image.shape[0], image.shape[1], -1)).any(-1).sum())
            raise RecordingError(
                f"{name} image has {n} NaN pixels; images must be 8-bit RGB or grey"
            )
        raise RecordingError(f"{name} image must be 8-bit RGB or grey, got {image.dtype}")
    h, w = image.shape[:2]
    if (w, h) != tuple(rig.image_size):
        raise RecordingError(
            f"{name} image is {w}x{h} but the rig is {rig.image_size[0]}x{rig.image_size[1]}"
        )


def disparity_to_points(
    disp_rect: np.ndarray, rect: Rectification
) -> tuple[np.ndarray, np.ndarray]:
    """Back-map a rectified disparity to the original left grid.

    disp_rect: (H, W) float32 rectified-left disparity, NaN invalid.
    Returns depth (H, W) float32 z and points (H, W, 3) float32, left camera
    frame, original pixel grid, NaN where invalid.
    """
    if rect.identity:
        d = disp_rect
    else:
        xy = rect.rect_xy_of_left
        mx, my = np.ascontiguousarray(xy[..., 0]), np.ascontiguousarray(xy[..., 1])
        d = sample_disparity(disp_rect, mx, my, MIN_VALID_WEIGHT, MAX_SAMPLE_SPREAD_PX)
    with np.errstate(invalid="ignore", divide="ignore"):
        z_rect = np.float32(rect.f_px * rect.baseline_m) / d
    z_rect[~(d > 0)] = np.nan
    points = rect.rays_left * z_rect[..., None]
    return np.ascontiguousarray(points[..., 2]), points


def compute_depth(
    left: np.ndarray,
    right: np.ndarray,
    rig: Rig,
    cfg: StereoConfig | None = None,
    timings: dict | None = None,
) -> DepthFrame:
    """Stereo depth of one pair in the left camera's original pixel grid.

    left, right: (H, W) or (H, W, 3) uint8 original (distorted) images, rig size.
    timings: if given, filled with milliseconds per stage ('rectify',
    'match_left', 'match_right', 'checks', 'backmap').
    """
    cfg = cfg or StereoConfig()
    _check_image(left, rig, "left")
    _check_image(right, rig, "right")
    t0 = time.perf_counter()
    rect = rectification(rig)
    lr, rr = rect.rectify(left, right)
    t1 = time.perf_counter()
    res = match(lr, rr, cfg, cfg.disparity_range(rect.f_px, rect.baseline_m))
    t2 = time.perf_counter()
    depth, points = disparity_to_points(res.disparity, rect)
    loose = None
    if res.loose is not None:
        loose = DepthFrame(*disparity_to_points(res.loose, rect), "stereo")
    t3 = time.perf_counter()
    if timings is not None:
        timings.update(rectify=(t1 - t0) * 1e3, backmap=(t3 - t2) * 1e3, **res.timings_ms)
    return DepthFrame(depth, points, "stereo", loose)


@lru_cache(maxsize=4)
def _ray_scale(K: bytes, dist: bytes, w: int, h: int) -> np.ndarray:
    """(H, W, 3) float32 rays scaled to z = 1, cached per camera (bytes are hashable)."""
    Km = np.frombuffer(K, dtype=np.float64).reshape(3, 3)
    dm = np.frombuffer(dist, dtype=np.float64)
    rays = pixel_rays(Km, dm, (w, h))
    return (rays / rays[..., 2:3]).astype(np.float32)


def depth_to_points(depth: np.ndarray, rig: Rig) -> np.ndarray:
    """(H, W, 3) float32 left-camera points from (H, W) z depth in the original grid."""
    K = np.ascontiguousarray(rig.K_left, dtype=np.float64).tobytes()
    d = np.ascontiguousarray(rig.dist_left, dtype=np.float64).tobytes()
    w, h = rig.image_size
    scale = _ray_scale(K, d, w, h)
    return scale * depth[..., None]


def depth_for_frame(
    recording: Recording, frame: int, cfg: StereoConfig | None = None
) -> DepthFrame:
    """The frame's depth: the recording's ``depth/`` ('sensor') if present, else stereo."""
    name = frame_name(frame)
    if recording.has_depth and (recording.root / "depth" / name).is_file():
        depth = recording.depth_m(frame)
        return DepthFrame(depth, depth_to_points(depth, recording.rig), "sensor")
    right_path = recording.root / "right" / name
    if not right_path.is_file():
        raise RecordingError(
            f"{right_path}: no such file, and no depth/{name} either: frame {frame} has no depth"
        )
    left, right = recording.left(frame), recording.right(frame)
    try:
        return compute_depth(left, right, recording.rig, cfg)
    except CalibrationError as e:  # the rig passed load_rig but cannot be rectified
        raise CalibrationError(f"{recording.root / 'rig.json'}: {e}") from None
