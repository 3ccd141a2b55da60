"""Stage 3c: the refined mask restored inside the fitted model's silhouette.

The min-cut decides by depth alone, so it drops a detector's pixels whose depth is
missing or wrong even where they are the object's own: stereo's smear past a curved
silhouette, a specular face, a fixture's base plate at the depth of the hull it
stands on.  Once stage 4 has placed the replacing model, its silhouette tells those
apart from a mask's spill by position: a detector pixel the cut dropped is put back
when it lies inside the silhouette and has no depth or a depth within ``near_m`` of
the model's surface.  A spill onto a surface behind, or onto an occluder in front,
has depth away from the surface and stays cut.  And what the cut added beyond the
detector's mask (it grows by 3-D connectivity, onto a surface at the object's depth as
readily as onto an eroded mask's lost rim) is kept only where the model covers it
(docs/fitting.md section 2, *The mask restored inside the fitted model*).

Every catalog primitive is convex, and so is its perspective image, so a model's
silhouette is the union of its parts' images, each the convex hull of a few projected
points (``outline_points``): a box's corners, a cylinder's rims, a cone's apex and rim,
a sphere's circle of tangent rays.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from orbitsight.camera import invert_transform, project, transform_points
from orbitsight.catalog import get_template
from orbitsight.catalog.model import Model
from orbitsight.fit.fastsdf import parametric_sdf
from orbitsight.structures import DepthFrame, ObjectEstimate


@dataclass(frozen=True)
class RestoreConfig:
    """Which of the detector's pixels the fitted model gives back to the mask."""

    near_m: float = 0.03
    """A pixel with depth is put back when its point lies this close to the model's
    surface (metres); 0.02 and 0.05 were measured too (docs/fitting.md section 2)."""
    lod: int = 2
    """Level of detail of the model whose silhouette and surface are used."""
    min_depth_m: float = 0.05
    """No silhouette (nothing restored) when a vertex of the model is nearer the camera
    than this: its image is then unbounded."""
    trim: bool = True
    """Also drop what the cut added outside the detector's mask where the model does
    not cover it (the cut grown onto a surface at the object's depth)."""


_CIRCLE = np.linspace(0.0, 2.0 * np.pi, 64, endpoint=False)
_SUPER = 4


def _circle(center: np.ndarray, axis: np.ndarray, r: float) -> np.ndarray:
    """(64, 3) points of the circle of radius r about ``axis`` through ``center``."""
    a = axis / np.linalg.norm(axis)
    u = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    return center + r * (np.cos(_CIRCLE)[:, None] * u + np.sin(_CIRCLE)[:, None] * v)


def outline_points(prim, eye_obj: np.ndarray) -> np.ndarray | None:
    """(M, 3) points, object frame, whose projected convex hull is the image of the
    convex primitive ``prim`` seen from ``eye_obj`` (the camera centre, object frame):
    a box's corners, a cylinder's rims, a cone's apex and rim, a sphere's rim of
    tangent rays.  None when the eye is inside a sphere."""
    if prim.kind == "box":
        corners = np.array([[i, j, k] for i in (-0.5, 0.5) for j in (-0.5, 0.5)
                            for k in (-0.5, 0.5)])
        return prim.center + corners * prim.size
    if prim.kind == "cylinder":
        half = 0.5 * prim.h * prim.axis
        return np.vstack([_circle(prim.center - half, prim.axis, prim.r),
                          _circle(prim.center + half, prim.axis, prim.r)])
    if prim.kind == "cone":
        return np.vstack([prim.apex[None], _circle(prim.apex + prim.h * prim.axis, prim.axis,
                                                   prim.r)])
    if prim.kind == "sphere":
        to_eye = eye_obj - prim.center
        d = float(np.linalg.norm(to_eye))
        if d <= prim.r:
            return None
        # the tangent rays from the eye touch the sphere on a circle nearer the eye
        return _circle(prim.center + to_eye * (prim.r**2 / d**2), to_eye,
                       prim.r * np.sqrt(1.0 - (prim.r / d) ** 2))
    raise ValueError(f"no outline for a primitive of kind {prim.kind!r}")


def model_silhouette(model: Model, T_cam_obj: np.ndarray, K: np.ndarray, dist: np.ndarray,
                     shape: tuple[int, int], min_depth_m: float = 0.05) -> np.ndarray | None:
    """(H, W) bool pixels whose centre ``model`` covers at pose ``T_cam_obj`` (object to
    left camera) through the camera (K, dist); None when a part comes within
    ``min_depth_m`` of the camera plane or behind it."""
    eye_obj = invert_transform(T_cam_obj)[:3, 3]
    polys = []
    for part in model.parts:
        pts = outline_points(part.primitive, eye_obj)
        if pts is None:
            return None
        v_cam = transform_points(T_cam_obj, pts)
        if np.any(v_cam[:, 2] <= min_depth_m):
            return None
        polys.append(project(K, dist, v_cam))
    h, w = shape
    sil = np.zeros((h, w), bool)
    lo = np.floor(np.min([p.min(axis=0) for p in polys], axis=0)).astype(int)
    hi = np.ceil(np.max([p.max(axis=0) for p in polys], axis=0)).astype(int) + 1
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], w), min(hi[1], h)
    if x1 <= x0 or y1 <= y0:
        return sil
    # OpenCV fills every pixel a polygon's edge touches, half a pixel too many along an
    # outline (7 % of a handrail's bar): fill at _SUPER times the resolution, where the
    # excess is half a fine pixel, and keep the pixels covered by more than half plus it
    fine = np.zeros(((y1 - y0) * _SUPER, (x1 - x0) * _SUPER), np.uint8)
    for uv in polys:
        q = (uv - (x0, y0) + 0.5) * _SUPER - 0.5  # pixel centres on the finer grid
        hull = cv2.convexHull(np.round(q * 4).astype(np.int32))
        cv2.fillConvexPoly(fine, hull, 255, lineType=cv2.LINE_8, shift=2)  # 2 bits sub-pixel
    cover = cv2.resize(fine, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    sil[y0:y1, x0:x1] = cover > 255 * (0.5 + 0.5 / _SUPER)
    return sil


def restore_in_model(detector_mask: np.ndarray, refined_mask: np.ndarray,
                     estimate: ObjectEstimate, depth: DepthFrame, K: np.ndarray,
                     dist: np.ndarray, cfg: RestoreConfig = RestoreConfig()) -> np.ndarray:
    """(H, W) bool: ``refined_mask`` plus the pixels of ``detector_mask`` inside the
    silhouette of ``estimate``'s model that have no depth in ``depth`` or a depth
    within ``cfg.near_m`` of its surface, less (``cfg.trim``) the pixels of
    ``refined_mask`` outside both ``detector_mask`` and the silhouette.
    ``refined_mask`` itself when the model has no silhouette (a vertex at or behind
    the camera)."""
    refined_mask = np.asarray(refined_mask, bool)
    shapes = {np.shape(detector_mask), refined_mask.shape, depth.depth.shape}
    if len(shapes) > 1:
        raise ValueError(f"restore_in_model: detector mask {np.shape(detector_mask)}, "
                         f"refined mask {refined_mask.shape} and depth {depth.depth.shape} "
                         "must be the same (H, W)")
    tpl = get_template(estimate.class_name)
    model = tpl.instantiate(estimate.params, lod=cfg.lod)
    sil = model_silhouette(model, estimate.T_cam_obj, K, dist, refined_mask.shape,
                           cfg.min_depth_m)
    if sil is None:
        return refined_mask
    detector_mask = np.asarray(detector_mask, bool)
    out = refined_mask & (detector_mask | sil) if cfg.trim else refined_mask.copy()
    cand = detector_mask & sil & ~refined_mask
    if not cand.any():
        return out if out.any() else refined_mask
    pts_cam = depth.points_cam[cand].astype(np.float64)
    has = np.isfinite(pts_cam).all(axis=1)
    keep = ~has
    if has.any():
        pts_obj = transform_points(invert_transform(estimate.T_cam_obj), pts_cam[has])
        x = np.array([estimate.params[n] for n in tpl.param_names], dtype=np.float64)
        sdf = parametric_sdf(estimate.class_name, cfg.lod).sdf(x, pts_obj)
        keep[has] = np.abs(sdf) < cfg.near_m
    ys, xs = np.nonzero(cand)
    out[ys[keep], xs[keep]] = True
    return out if out.any() else refined_mask
