"""Stage 3a: keypoints lifted onto the depth map (paper, section 2.6).

Each detected keypoint (x, y, p) is given a 3-D position in the left camera
frame from a *robust* depth over the object's own mask pixels in a small window
around it, then back-projected along the keypoint's own ray (sub-pixel, through
the lens model).  One pixel is never trusted: keypoints sit on silhouettes,
edges and holes, where the depth of the nearest pixel is often the background
or missing.

Bias, and how fitting copes
---------------------------
Most catalog keypoints are corners on the silhouette or points on faces that
the camera cannot see (a box's far corners, a handrail's feet, a tank's far
lug).  For them the depth under the keypoint belongs to the *visible* surface
in front of the true point, so the lifted point is displaced along its ray
towards the camera (by up to the object's depth extent), never sideways: the
ray itself is exact up to the 2-D keypoint error.  A low quantile of the mask
depths (``LiftConfig.depth_quantile``) keeps silhouette corners on the object
rather than on the background behind it.  The fitting stage therefore trusts
the lifted points mostly *across* their rays (``fit.joint`` splits each keypoint
residual into a perpendicular part, weighted fully, and an along-ray part,
weighted down) and RANSAC in ``fit.pose`` drops lifted points that disagree.
Hidden keypoints are in general not predicted by the detector (p = 0); those
that are predicted get a lower p and hence a lower weight.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from orbitsight.camera import normalized_coords
from orbitsight.catalog import get_template
from orbitsight.errors import TemplateError
from orbitsight.structures import DepthFrame, Detection, LiftedKeypoints


@dataclass(frozen=True)
class LiftConfig:
    """How keypoints get their depth."""

    min_presence: float = 0.2
    """Keypoints with p below this are not predicted: missing."""
    radius_px: int = 4
    """Half size of the square window of mask pixels searched around a keypoint."""
    min_support: int = 3
    """Fewest valid mask depths in the window for a keypoint to get a depth."""
    full_support: int = 12
    """Valid mask depths in the window for full weight (weight = p * min(1, n / this))."""
    depth_quantile: float = 0.1
    """Quantile of the window's mask depths used as the keypoint's z (0.5 = median);
    below the median favours the front surface at silhouettes."""
    front_band_m: float = 0.05
    """Window depths farther than the quantile plus this band are another surface
    (background through a loose mask) and are ignored."""
    nearest: int = 4
    """z is the median of this many front pixels nearest to the keypoint in the image
    (0: the quantile itself)."""
    surface: str = "plane"
    """How z is read off the front pixels: 'plane' fits z = a u + b v + c to them
    (refitted on the pixels within ``plane_band_m`` of it) and takes its value at the
    keypoint, so a corner of a face seen at a grazing angle gets the face's depth
    there, not the depth of the pixels beside it; only for the keypoints of
    ``plane_functions``, with sensor depth (``plane_with_stereo``), and where the
    face does recede (``plane_min_beyond``) as one plane.  'nearest', and the
    fallback everywhere else: the median of the ``nearest`` front pixels."""
    plane_band_m: float = 0.01
    """Pixels within this of the plane are on it (``surface`` 'plane')."""
    plane_min_beyond: int = 3
    """The plane is used only when at least this many of its pixels lie beyond the
    front band (a face that recedes steeply; 0: always)."""
    plane_functions: tuple[str, ...] = ("corner",)
    """Catalog keypoint functions the plane is used for: a corner lies on flat faces
    (held out: a dish's feed tip and mount went from 6.7 to 7.2 mm median with it)."""
    plane_with_stereo: bool = False
    """Use the plane with stereo depth too.  Off: on a steep face stereo smears, and
    the plane moved stereo's lifted error by nothing at the median and from 27.6 to
    28.6 mm at the 90th percentile (docs/fitting.md section 1)."""
    ray_fit_radius_px: int = 3
    """Half window for the local affine fit of rays from the organised cloud
    (used only when no intrinsics are given)."""


def keypoint_rays(kp_image: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """(k, 3) float64 rays scaled to z = 1 of (k, 2) pixels, left camera frame.

    Same undistortion as ``camera.pixel_rays`` (OpenCV's iterative inverse).
    """
    xy = normalized_coords(K, dist, kp_image)
    return np.concatenate([xy, np.ones((len(xy), 1))], axis=1)


def _ray_from_cloud(points_cam: np.ndarray, x: float, y: float, r: int) -> np.ndarray | None:
    """(3,) ray at z = 1 through sub-pixel (x, y) from an affine fit of x/z, y/z
    over the organised cloud's valid pixels in a window; None if too few."""
    h, w = points_cam.shape[:2]
    u0, u1 = max(int(round(x)) - r, 0), min(int(round(x)) + r + 1, w)
    v0, v1 = max(int(round(y)) - r, 0), min(int(round(y)) + r + 1, h)
    if u1 <= u0 or v1 <= v0:
        return None
    P = points_cam[v0:v1, u0:u1].reshape(-1, 3).astype(np.float64)
    vv, uu = np.mgrid[v0:v1, u0:u1]
    ok = np.isfinite(P).all(axis=1) & (P[:, 2] > 0)
    if ok.sum() < 3:
        return None
    A = np.stack([uu.ravel()[ok], vv.ravel()[ok], np.ones(ok.sum())], axis=1)
    if np.linalg.matrix_rank(A) < 3:
        return None
    coef, *_ = np.linalg.lstsq(A, P[ok, :2] / P[ok, 2:3], rcond=None)
    return np.array([*(np.array([x, y, 1.0]) @ coef), 1.0])


def lift_keypoints(
    det: Detection,
    depth: DepthFrame,
    cfg: LiftConfig = LiftConfig(),
    *,
    K: np.ndarray | None = None,
    dist: np.ndarray | None = None,
) -> LiftedKeypoints:
    """Lift ``det.keypoints`` (k, 3) onto ``depth`` (left camera).

    z comes from the valid depths of ``det.mask`` pixels in a (2r+1)^2 window:
    those within ``front_band_m`` of their ``depth_quantile`` (the front surface),
    and of them the median of the ``nearest`` ones to the keypoint.  The point is
    z times the keypoint's ray at z = 1; the ray comes from ``K``/``dist`` when
    given (exact), else from an affine fit of the organised cloud around the
    keypoint (exact for a pinhole, to ~1e-4 with lens distortion).  Missing
    keypoints (p < ``min_presence``, NaN, outside the image, fewer than
    ``min_support`` mask depths) are NaN rows with valid False and weight 0.
    weight = p * min(1, valid mask depths in the window / ``full_support``).
    ``rays`` and ``presence`` keep the ray and p of every predicted keypoint inside
    the image, with depth or without (NaN and 0 for the rest).
    """
    if cfg.surface not in ("plane", "nearest"):
        raise ValueError(f"LiftConfig.surface must be 'plane' or 'nearest', got {cfg.surface!r}")
    kp = np.asarray(det.keypoints, np.float64).reshape(-1, 3)
    mask = np.asarray(det.mask, bool)
    h, w = depth.depth.shape
    if mask.shape != (h, w):
        raise ValueError(f"mask shape {mask.shape} differs from depth shape {(h, w)}")
    k = len(kp)
    out = np.full((k, 3), np.nan)
    valid = np.zeros(k, bool)
    weight = np.zeros(k)
    rays = keypoint_rays(kp[:, :2], K, dist) if K is not None else None
    seen = np.full((k, 3), np.nan)
    presence = np.zeros(k)
    r = cfg.radius_px
    z_img = depth.depth
    on_faces = _plane_keypoints(det.class_name, k, cfg) if (
        cfg.surface == "plane" and (depth.source == "sensor" or cfg.plane_with_stereo)) else (
        np.zeros(k, bool))
    for i, (x, y, p) in enumerate(kp):
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(p)) or p < cfg.min_presence:
            continue
        if not (-0.5 <= x < w - 0.5 and -0.5 <= y < h - 0.5):
            continue
        ray = rays[i] if rays is not None else _ray_from_cloud(
            depth.points_cam, x, y, cfg.ray_fit_radius_px)
        if ray is None or not np.all(np.isfinite(ray)):
            continue
        seen[i], presence[i] = ray, float(np.clip(p, 0.0, 1.0))
        ui, vi = int(round(x)), int(round(y))
        u0, u1, v0, v1 = max(ui - r, 0), min(ui + r + 1, w), max(vi - r, 0), min(vi + r + 1, h)
        m = mask[v0:v1, u0:u1]
        zw = z_img[v0:v1, u0:u1]
        ok = m & np.isfinite(zw) & (zw > 0)
        z = zw[ok]
        if len(z) < cfg.min_support:
            continue
        zq = float(np.quantile(z, cfg.depth_quantile))
        vv, uu = np.nonzero(ok)
        du, dv = uu + u0 - x, vv + v0 - y
        front = z <= zq + cfg.front_band_m
        zp = _plane_depth(du, dv, z, front, cfg) if on_faces[i] else None
        if zp is not None:
            zq = zp
        elif cfg.nearest > 0:
            near = np.argsort(du[front] ** 2 + dv[front] ** 2)[: cfg.nearest]
            zq = float(np.median(z[front][near]))
        out[i] = zq * ray
        valid[i] = True
        weight[i] = float(np.clip(p, 0.0, 1.0)) * min(1.0, len(z) / cfg.full_support)
    return LiftedKeypoints(points_cam=out, valid=valid, weight=weight, rays=seen,
                           presence=presence)


def _plane_keypoints(class_name: str, k: int, cfg: LiftConfig) -> np.ndarray:
    """(k,) bool: the keypoints of ``class_name`` whose function is in
    ``cfg.plane_functions`` (none for a class outside the catalog, or k not its count)."""
    try:
        functions = get_template(class_name).keypoint_functions
    except (TemplateError, KeyError, ValueError):
        return np.zeros(k, bool)
    if len(functions) != k:
        return np.zeros(k, bool)
    return np.array([f in cfg.plane_functions for f in functions], bool)


def _plane_depth(du, dv, z, front, cfg: LiftConfig) -> float | None:
    """z at the keypoint of the plane z = a du + b dv + c through the window's front
    pixels (du, dv: offsets from the keypoint), refitted on the pixels within
    ``plane_band_m`` of it; None when the pixels do not fix a plane (fewer than
    ``min_support``, or spread under 0.5 px (standard deviation) across their main
    direction), when they do not lie on one, or when the plane adds fewer than
    ``min_support`` pixels beyond the front band (a face that does not recede
    steeply: the nearest pixels are as good, and a corner's faces are not one plane)."""
    sel = front
    for _ in range(3):
        n = int(sel.sum())
        if n < max(cfg.min_support, 3):
            return None
        uv = np.stack([du[sel], dv[sel]], axis=1)
        if np.linalg.svd(uv - uv.mean(axis=0), compute_uv=False)[1] < 0.5 * np.sqrt(n):
            return None
        coef = np.linalg.lstsq(np.c_[uv, np.ones(n)], z[sel], rcond=None)[0]
        off = du * coef[0] + dv * coef[1] + coef[2] - z
        sel = np.abs(off) <= cfg.plane_band_m
    if (sel & ~front).sum() < cfg.plane_min_beyond:
        return None
    if np.sqrt(np.mean(off[sel] ** 2)) > 0.5 * cfg.plane_band_m:
        return None  # a step between two surfaces, not one plane
    return float(coef[2])
