"""Small analytic scenes for the map tests: depth images ray-cast from planes and
spheres through a pinhole camera, and fake per-frame estimates."""

from __future__ import annotations

import numpy as np

from orbitsight.catalog import get_template
from orbitsight.structures import DepthFrame, ObjectEstimate

W, H = 160, 120
K = np.array([[140.0, 0, (W - 1) / 2], [0, 140.0, (H - 1) / 2], [0, 0, 1]])
DIST = np.zeros(5)


def rays() -> np.ndarray:
    """(H, W, 3) unit rays of the test camera."""
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def plane_hits(r: np.ndarray, normal, point) -> np.ndarray:
    """(H, W) ray length to the plane through ``point`` with ``normal`` (inf if none)."""
    n, p = np.asarray(normal, float), np.asarray(point, float)
    den = r @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (p @ n) / den
    return np.where((t > 0) & np.isfinite(t), t, np.inf)


def sphere_hits(r: np.ndarray, centre, radius: float) -> np.ndarray:
    """(H, W) ray length to the sphere's near side (inf if missed)."""
    c = np.asarray(centre, float)
    b = r @ c
    disc = b * b - (c @ c - radius * radius)
    with np.errstate(invalid="ignore"):
        t = b - np.sqrt(disc)
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def depth_frame(*hits: np.ndarray) -> tuple[DepthFrame, np.ndarray]:
    """DepthFrame of the nearest of several (H, W) hit lengths, and (H, W) int the index
    of the surface each pixel sees (-1 = none)."""
    r = rays()
    stack = np.stack(hits)
    idx = np.argmin(stack, axis=0)
    t = np.min(stack, axis=0)
    idx[~np.isfinite(t)] = -1
    pts = (r * t[..., None]).astype(np.float32)
    pts[~np.isfinite(t)] = np.nan
    return DepthFrame(pts[..., 2].copy(), pts, "sensor"), idx


def estimate(cls: str, T_world_obj: np.ndarray, params: dict | None = None, score: float = 1.0,
             T_world_cam: np.ndarray | None = None, detection: int = 0) -> ObjectEstimate:
    """An ObjectEstimate placed in the world (camera at the origin by default)."""
    T_wc = np.eye(4) if T_world_cam is None else T_world_cam
    p = params or get_template(cls).default_params()
    return ObjectEstimate(cls, get_template(cls).category_id, score, dict(p),
                          np.linalg.inv(T_wc) @ T_world_obj, np.asarray(T_world_obj, float),
                          detection)


def pose(t, rotvec=(0.0, 0.0, 0.0)) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T
