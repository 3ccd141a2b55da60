"""Pinhole cameras with OpenCV distortion: projection and per-pixel rays.

Pure functions on arrays.  Pixel centres sit at integer coordinates, the
OpenCV convention, so a ray cast through pixel (u, v) and a point projected to
(u, v) agree exactly.
"""

from __future__ import annotations

import cv2
import numpy as np


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Apply (4, 4) ``T_a_b`` to (N, 3) points in frame b; returns (N, 3) in frame a."""
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform."""
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def project(K: np.ndarray, dist: np.ndarray, points_cam: np.ndarray) -> np.ndarray:
    """Project (N, 3) camera-frame points to (N, 2) pixels; NaN where z <= 0."""
    points_cam = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    out = np.full((len(points_cam), 2), np.nan)
    front = points_cam[:, 2] > 1e-9
    if not np.any(front):
        return out
    p = points_cam[front]
    if np.any(dist != 0):
        uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, dist)
        out[front] = uv.reshape(-1, 2)
    else:
        xy = p[:, :2] / p[:, 2:3]
        out[front] = xy @ K[:2, :2].T + K[:2, 2]
    return out


def normalized_coords(K: np.ndarray, dist: np.ndarray | None, uv: np.ndarray) -> np.ndarray:
    """(N, 2) pixels -> (N, 2) undistorted normalised coordinates (x/z, y/z).

    The inverse of ``project``: OpenCV's iterative undistortion when ``dist`` is
    non-zero, run to 1e-10 so the round trip is exact to micro-pixels.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if dist is not None and np.any(np.asarray(dist) != 0):
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, np.asarray(dist, np.float64),
                                 R=None, P=None, criteria=criteria)
        return xy.reshape(-1, 2)
    return (uv - K[:2, 2]) / np.diag(K)[:2]


def pixel_rays(K: np.ndarray, dist: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Unit ray directions (H, W, 3) float64 in the camera frame, one per pixel centre.

    With distortion, each pixel is undistorted (OpenCV's iterative inverse), so
    rendering along these rays *is* the distorted image, with no resampling.
    """
    w, h = image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    xy = normalized_coords(K, dist, np.stack([u.ravel(), v.ravel()], axis=1))
    d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d.reshape(h, w, 3)
