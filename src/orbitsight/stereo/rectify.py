"""Undistortion and rectification of a stereo rig (OpenCV), cached per rig.

The rectified frame of the left camera is ``R1 @ left``; rectified pixels obey
``x_right = x_left - d`` with the same row, and ``z_rect = f * b / d``.
A rig that is already undistorted and rectified (identity rotation, baseline
along +x, equal intrinsics, no distortion) skips the remap entirely.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from orbitsight.errors import CalibrationError
from orbitsight.io.rig import Rig

#: Below this baseline (metres) the rig cannot triangulate.
MIN_BASELINE_M = 1e-4
#: The baseline must lie within this angle of the left camera's x axis.
MAX_BASELINE_TILT_DEG = 30.0
#: Cameras converging by more than this cannot be rectified usefully.
MAX_RELATIVE_ROTATION_DEG = 30.0
_CACHE_SIZE = 8


@dataclass(frozen=True)
class Rectification:
    """Everything needed to rectify a pair and map results back to the left image."""

    image_size: tuple[int, int]
    """(width, height) of both the original and the rectified images."""
    R1: np.ndarray
    """(3, 3) float64 rotation: left camera frame -> rectified left frame."""
    R2: np.ndarray
    """(3, 3) float64 rotation: right camera frame -> rectified right frame."""
    P1: np.ndarray
    """(3, 4) float64 projection of the rectified left camera."""
    P2: np.ndarray
    """(3, 4) float64 projection of the rectified right camera (P2[0, 3] = -f * b)."""
    maps_left: tuple[np.ndarray, np.ndarray] | None
    """cv2.remap maps (fixed-point) for the left view; None for the identity."""
    maps_right: tuple[np.ndarray, np.ndarray] | None
    """cv2.remap maps for the right view; None for the identity."""
    rect_xy_of_left: np.ndarray | None
    """(H, W, 2) float32: rectified (x, y) of each ORIGINAL left pixel; None = identity."""
    rays_left: np.ndarray
    """(H, W, 3) float32, left camera frame: per ORIGINAL left pixel, the point at
    rectified depth 1 (R1^T ((x_r - cx) / f, (y_r - cy) / fy, 1)); points = rays * f b / d."""
    K_left: np.ndarray
    """(3, 3) float64 original left intrinsics."""
    dist_left: np.ndarray
    """(5,) float64 original left distortion."""

    @property
    def identity(self) -> bool:
        return self.maps_left is None

    @property
    def f_px(self) -> float:
        """Focal length of the rectified cameras (pixels)."""
        return float(self.P1[0, 0])

    @property
    def baseline_m(self) -> float:
        """Baseline of the rectified pair (metres)."""
        return float(-self.P2[0, 3] / self.P2[0, 0])

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rectify (H, W[, C]) images; returns them unchanged for the identity."""
        if self.identity:
            return left, right
        return (
            cv2.remap(left, *self.maps_left, cv2.INTER_LINEAR),
            cv2.remap(right, *self.maps_right, cv2.INTER_LINEAR),
        )

    def rectify_points_left(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) original left pixels -> (N, 2) rectified left pixels."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if self.identity:
            return uv.copy()
        return _undistort(uv, self.K_left, self.dist_left, self.R1, self.P1)


def _undistort(uv, K, D, R, P) -> np.ndarray:
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    out = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, D, R=R, P=P, criteria=criteria)
    return out.reshape(-1, 2)


def is_rectified(rig: Rig, atol: float = 1e-9) -> bool:
    """True when the rig needs no undistortion or rectification."""
    T = rig.T_right_left
    return (
        not rig.is_distorted
        and np.allclose(T[:3, :3], np.eye(3), atol=atol)
        and abs(T[1, 3]) < atol
        and abs(T[2, 3]) < atol
        and T[0, 3] < 0
        and np.allclose(rig.K_left, rig.K_right, atol=atol)
        and abs(rig.K_left[0, 0] - rig.K_left[1, 1]) < atol * max(1.0, rig.K_left[0, 0])
    )


def check_rig(rig: Rig) -> None:
    """Raise CalibrationError naming why the rig cannot be rectified horizontally."""
    T = rig.T_right_left
    R, t = T[:3, :3], T[:3, 3]
    # The right camera's centre in left-camera coordinates.
    c_right = -R.T @ t
    b = float(np.linalg.norm(c_right))
    if not math.isfinite(b) or b < MIN_BASELINE_M:
        raise CalibrationError(
            f"rig has a zero baseline ({b:.2e} m): T_right_left translation must be the "
            "camera separation (about -b along x)"
        )
    tilt = math.degrees(math.acos(min(1.0, abs(c_right[0]) / b)))
    if tilt > MAX_BASELINE_TILT_DEG:
        raise CalibrationError(
            f"rig baseline is {tilt:.0f} deg from horizontal (right camera centre at "
            f"{np.round(c_right, 4).tolist()} m in the left frame); only horizontal rigs are "
            f"supported (at most {MAX_BASELINE_TILT_DEG:.0f} deg)"
        )
    if c_right[0] < 0:
        raise CalibrationError(
            "rig's right camera lies to the LEFT of the left camera (T_right_left "
            f"translation x = {t[0]:+.4f} m should be negative); are left/ and right/ swapped?"
        )
    angle = math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))
    if angle > MAX_RELATIVE_ROTATION_DEG:
        raise CalibrationError(
            f"rig cameras are rotated {angle:.0f} deg relative to each other; rectification "
            f"is degenerate above {MAX_RELATIVE_ROTATION_DEG:.0f} deg"
        )


def _identity(rig: Rig) -> Rectification:
    K = rig.K_left
    P1 = np.hstack([K, np.zeros((3, 1))])
    P2 = P1.copy()
    P2[0, 3] = K[0, 0] * rig.T_right_left[0, 3]
    w, h = rig.image_size
    xy = np.stack(np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32)), -1)
    return Rectification(rig.image_size, np.eye(3), np.eye(3), P1, P2, None, None, None,
                         _rays(xy, P1, np.eye(3)), K, rig.dist_left)


def _compute(rig: Rig) -> Rectification:
    check_rig(rig)
    if is_rectified(rig):
        return _identity(rig)
    size = rig.image_size
    R, t = rig.T_right_left[:3, :3].copy(), rig.T_right_left[:3, 3].reshape(3, 1).copy()
    # alpha=0: only valid pixels in the rectified images, so no black borders to match.
    R1, R2, P1, P2, _Q, _roi1, _roi2 = cv2.stereoRectify(
        rig.K_left, rig.dist_left, rig.K_right, rig.dist_right, size, R, t,
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0,
    )
    if not (np.all(np.isfinite(P1)) and np.all(np.isfinite(P2))) or P1[0, 0] <= 0:
        raise CalibrationError("rig rectification failed: OpenCV returned a degenerate projection")
    if abs(P2[1, 3]) > 1e-6 * abs(P2[0, 3]) or P2[0, 3] >= 0:
        raise CalibrationError(
            f"rig rectification is not horizontal (P2 = {np.round(P2, 3).tolist()})"
        )
    maps_l = cv2.initUndistortRectifyMap(
        rig.K_left, rig.dist_left, R1, P1, size, cv2.CV_16SC2
    )
    maps_r = cv2.initUndistortRectifyMap(
        rig.K_right, rig.dist_right, R2, P2, size, cv2.CV_16SC2
    )
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    xy = _undistort(uv, rig.K_left, rig.dist_left, R1, P1).reshape(h, w, 2).astype(np.float32)
    return Rectification(size, R1, R2, P1, P2, maps_l, maps_r, xy, _rays(xy, P1, R1),
                         rig.K_left, rig.dist_left)


def _rays(xy: np.ndarray, P1: np.ndarray, R1: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 left-frame points at rectified depth 1 for rectified pixels ``xy``."""
    f, fy, cx, cy = P1[0, 0], P1[1, 1], P1[0, 2], P1[1, 2]
    r = np.stack([(xy[..., 0] - cx) / f, (xy[..., 1] - cy) / fy, np.ones(xy.shape[:2])], -1)
    # Row vectors: left = R1^T @ rect  <=>  rect_row @ R1.
    return np.ascontiguousarray((r.reshape(-1, 3) @ R1).reshape(r.shape), dtype=np.float32)


_cache: OrderedDict[bytes, Rectification] = OrderedDict()


def _key(rig: Rig) -> bytes:
    parts = [np.asarray(rig.image_size, dtype=np.int64)]
    parts += [np.ascontiguousarray(a, dtype=np.float64) for a in (
        rig.K_left, rig.dist_left, rig.K_right, rig.dist_right, rig.T_right_left)]
    return b"".join(p.tobytes() for p in parts)


def rectification(rig: Rig) -> Rectification:
    """The rig's rectification, computed once per distinct rig (small LRU cache)."""
    key = _key(rig)
    hit = _cache.get(key)
    if hit is not None:
        _cache.move_to_end(key)
        return hit
    r = _compute(rig)
    _cache[key] = r
    if len(_cache) > _CACHE_SIZE:
        _cache.popitem(last=False)
    return r
