"""Stage 4 checks of a fitted pose against what the camera sees.

The signed distance scores a pose by how close the points are to the model's surface;
it cannot tell which side of that surface faces the camera, nor whether the model
stands where the camera sees something else behind it.  Two checks do:

- ``backfacing_share``: a depth sensor sees only surfaces that face it, so points the
  pose explains with faces turned away from the camera are explained wrongly;
- ``view_shares``: the model's camera-facing surface must not lie in front of the
  depth the camera measures along its rays, or the camera would not see past it; and
  with no keypoint to anchor a fit, not too much of it may be hidden.

Both are used by the cloud-only fit (``fit.object``, ``FitConfig.cloud_max_backfacing``,
``cloud_max_see_through`` and ``cloud_max_hidden``; docs/fitting.md section 7).
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
import trimesh

from orbitsight.camera import project
from orbitsight.catalog import get_template
from orbitsight.fit.fastsdf import parametric_sdf
from orbitsight.fit.joint import JointConfig, subsample


def backfacing_share(class_name: str, R: np.ndarray, t: np.ndarray, params: dict[str, float],
                     points_cam: np.ndarray, cfg: JointConfig | None = None,
                     near_m: float = 0.02, min_cos: float = 0.2) -> float:
    """Share of the (N, 3) camera-frame points within ``near_m`` of the template's surface
    at pose (R, t) whose nearest surface faces away from the camera: the surface's
    outward normal (the signed distance's gradient) points away from the camera along
    the ray to the point, by a cosine over ``min_cos``.  An antenna dish turned 180
    degrees about its rim puts its seen face on the back of its flat base.  At most
    ``cfg.max_points`` points; NaN when none is near the surface."""
    cfg = JointConfig() if cfg is None else cfg
    pts = subsample(np.asarray(points_cam, np.float64), cfg.max_points, cfg.seed)
    if not len(pts):
        return float("nan")
    tpl = get_template(class_name)
    x = np.array([params[n] for n in tpl.param_names], np.float64)
    sdf, grad, _, _ = parametric_sdf(tpl.name, cfg.lod).stack(x).sdf_grad_attributes((pts - t) @ R)
    near = np.abs(sdf) < near_m
    if not near.any():
        return float("nan")
    n = grad[near] @ R.T
    u = pts[near]
    cos = np.sum(n * u, axis=1) / np.maximum(
        np.linalg.norm(n, axis=1) * np.linalg.norm(u, axis=1), 1e-12)
    return float(np.mean(cos > min_cos))


@lru_cache(maxsize=32)
def _surface_samples(class_name: str, key: tuple[float, ...], lod: int,
                     n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) points drawn by area over the template's surface at parameters ``key``
    (template order) and lod, and their (n, 3) outward normals, object frame."""
    tpl = get_template(class_name)
    mesh = tpl.instantiate(dict(zip(tpl.param_names, key, strict=True)), lod=lod).mesh()
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=0)
    return np.asarray(pts, np.float64), np.asarray(mesh.face_normals[face], np.float64)


class ViewShares(NamedTuple):
    """How the depth the camera measures agrees with a model's camera-facing surface, as
    shares of its samples that fall on a pixel with depth (NaN when none does)."""

    past: float
    """The camera sees past the model there: the depth lies beyond it by the margin."""
    confirmed: float
    """The depth lies on the model's surface, within the margin."""
    hidden: float
    """Something nearer hides the model there (another part of the model included)."""
    gap: float
    """The mean distance along the view, capped at ``gap_cap_m``, between the depth and
    the model's surface over the same samples, metres: a render-and-compare score."""


def view_shares(class_name: str, params: dict[str, float], T_cam_obj: np.ndarray,
                depth: np.ndarray, K: np.ndarray, dist: np.ndarray, lod: int = 1,
                samples: int = 2000, margin_m: float = 0.03,
                margin_z2: float = 0.01, gap_cap_m: float = 0.03) -> ViewShares:
    """Compare the model's camera-facing surface with the frame's depth: its surface
    samples that face the camera are projected into the image, and those on a pixel
    with depth are in front of that depth by more than ``margin_m`` + ``margin_z2``·z²
    (the camera sees past them; z the model's depth, metres: stereo noise grows with
    z²), within it (confirmed), or behind it (hidden), and how far from it they are
    on the mean (``ViewShares.gap``).  ``depth``: (H, W) z of the
    frame, NaN or 0 where invalid; K, dist: the left camera.  Pixels without depth are
    no evidence either way."""
    tpl = get_template(class_name)
    key = tuple(round(float(params[n]), 4) for n in tpl.param_names)
    p_obj, n_obj = _surface_samples(tpl.name, key, lod, samples)
    R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
    p = p_obj @ R.T + t
    facing = (np.sum((n_obj @ R.T) * p, axis=1) < 0) & (p[:, 2] > 0.05)
    p = p[facing]
    nan = ViewShares(float("nan"), float("nan"), float("nan"), float("nan"))
    if not len(p):
        return nan
    uv = np.rint(project(K, dist, p)).astype(np.int64)
    h, w = depth.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    p, uv = p[inside], uv[inside]
    z_seen = depth[uv[:, 1], uv[:, 0]]
    with np.errstate(invalid="ignore"):
        has = np.isfinite(z_seen) & (z_seen > 0)
    if not has.any():
        return nan
    z = p[has, 2]
    d = z_seen[has] - z
    m = margin_m + margin_z2 * z**2
    return ViewShares(float(np.mean(d > m)), float(np.mean(np.abs(d) <= m)),
                      float(np.mean(d < -m)), float(np.mean(np.minimum(np.abs(d), gap_cap_m))))
