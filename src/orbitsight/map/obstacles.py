"""Stage 5b: obstacle objects from the residual layer of one frame (paper, section 2.5).

The residual layer is the valid depth inside the workspace minus what the
segmented targets explain (their refined masks, dilated a little for stereo's
mixed pixels, and every point within a margin of a known target model's surface)
minus what the background explains.  The background of an orbital scene is hull
panels and open space: space gives no depth, and the panels are explained by
large planes found with Open3D's RANSAC ``segment_plane`` (kept only when their
inliers cover a large area, so a blanket or a bracket plate is not taken for
hull), remembered across frames in the world frame with where each was seen
(``orbitsight.map.background``: depth behind a panel, where the panel was seen, is
background too).

The rest is clustered in 3-D with DBSCAN (Open3D ``cluster_dbscan``) on a
voxel-downsampled cloud.  Clustering in 3-D rather than by connected components
on the image grid keeps a thin cable whole across stereo holes and splits
objects at depth steps without a tuned discontinuity threshold.

Indirect signs: a detection with a lowered score that a residual cluster touches
(partial overlap), and a known target not detected in this frame whose projected
surface lies behind the observed depth (full overlap).  For either, the
cluster's contour is extended by the min-cut (``orbitsight.refine.refine_mask``
seeded with the cluster's pixels) and the sign is recorded.
"""

from __future__ import annotations

import cv2
import numpy as np

from orbitsight.camera import invert_transform, project, transform_points
from orbitsight.fit.plate import fit_plane
from orbitsight.fit.pose import second_extent
from orbitsight.map.background import Background, Plane, find_planes, plane_band
from orbitsight.map.clusters import (
    BarAt,
    PlateAt,
    cached_model,
    cluster_residual,
    dilate,
    fit_line,
    touches_in_3d,
)
from orbitsight.map.obstacle_types import ObstacleConfig, ObstacleObservation, ResidualFrame
from orbitsight.map.types import MapObject
from orbitsight.structures import DepthFrame, ObjectEstimate

__all__ = ["ObstacleConfig", "ObstacleObservation", "Plane", "ResidualFrame", "explained_by_models",
           "hidden_targets", "residual_obstacles", "touches_in_3d"]


def explained_by_models(points_world: np.ndarray, models: list[MapObject],
                        margin_m: float) -> np.ndarray:
    """(N,) bool: (N, 3) world points within ``margin_m`` of a model's lod-2 surface."""
    out = np.zeros(len(points_world), bool)
    for m in models:
        model = cached_model(m.class_name, tuple(sorted(m.params.items())))
        lo, hi = model.bounds
        # a cheap sphere test in the world first: most points are far from any model
        c = m.T_world_obj[:3, :3] @ ((lo + hi) / 2) + m.T_world_obj[:3, 3]
        r = 0.5 * float(np.linalg.norm(hi - lo)) + margin_m
        idx = np.flatnonzero(np.sum((points_world - c) ** 2, axis=1) < r * r)
        if not len(idx):
            continue
        p_obj = transform_points(invert_transform(m.T_world_obj), points_world[idx])
        near = np.all((p_obj > lo - margin_m) & (p_obj < hi + margin_m), axis=1)
        if near.any():
            out[idx[near][model.sdf(p_obj[near]) < margin_m]] = True
    return out


def hidden_targets(depth: DepthFrame, T_world_cam: np.ndarray, K: np.ndarray, dist: np.ndarray,
                   candidates: list[MapObject], cfg: ObstacleConfig) -> dict[int, np.ndarray]:
    """Known targets wholly hidden by something nearer: map id -> (H, W) bool pixels
    where the observed depth lies in front of the target's projected surface."""
    from orbitsight.eval.shape import model_surface

    h, w = depth.depth.shape
    T_cam_world = invert_transform(T_world_cam)
    out = {}
    for m in candidates:
        pts = model_surface(m.class_name, m.params, T_cam_world @ m.T_world_obj, 0,
                            cfg.hidden_samples, 0)
        uv = project(K, dist, pts)
        ok = np.isfinite(uv).all(axis=1)
        u, v = np.rint(uv[ok]).astype(int).T if ok.any() else (np.zeros(0, int),) * 2
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        if inside.sum() < 10:
            continue
        u, v, z = u[inside], v[inside], pts[ok][inside, 2]
        d = depth.depth[v, u]
        has = np.isfinite(d)
        front = has & (d < z - cfg.occlusion_margin_m)
        if has.sum() < 10 or front.sum() < cfg.hidden_fraction * has.sum():
            continue
        sil = np.zeros((h, w), np.uint8)
        hull = cv2.convexHull(np.stack([u, v], 1).astype(np.int32))
        cv2.fillConvexPoly(sil, hull, 1)
        with np.errstate(invalid="ignore"):
            out[m.id] = sil.astype(bool) & (depth.depth < z.max() - cfg.occlusion_margin_m)
    return out


def _target_band(targets: np.ndarray, fitted: np.ndarray, z: np.ndarray, valid: np.ndarray,
                 cfg: ObstacleConfig) -> np.ndarray:
    """``targets`` grown by ``cfg.target_dilate_px``, less the ring pixels around the
    masks of ``fitted`` targets (placed in this frame), away from the others, that lie
    ``cfg.ring_front_m`` nearer than every target pixel with depth near them."""
    grown = dilate(targets, cfg.target_dilate_px)
    r = cfg.target_dilate_px
    if cfg.ring_front_m <= 0 or r <= 0 or not fitted.any():
        return grown
    ring = grown & ~targets & valid
    skipped = targets & ~fitted
    if skipped.any():
        ring &= ~dilate(skipped, r)
    if not ring.any():
        return grown
    # the nearest target depth within r of each pixel: an erosion of the target depths
    # (infinite off the targets) with the dilation's disc, on the ring's box grown by r
    bx, by, bw, bh = cv2.boundingRect(ring.view(np.uint8))
    h, w = z.shape
    y0, y1, x0, x1 = max(0, by - r), min(h, by + bh + r), max(0, bx - r), min(w, bx + bw + r)
    win = (slice(y0, y1), slice(x0, x1))
    zw = z[win]
    zt = np.where(targets[win] & valid[win], zw, np.inf).astype(np.float32)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    nearest = cv2.erode(zt, disc, borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)
    with np.errstate(invalid="ignore"):
        front = ring[win] & np.isfinite(nearest) & (zw < nearest - cfg.ring_front_m)
    out = grown.copy()
    out[win] &= ~front
    return out


def _own_cut_part(detector_mask, mask, z, valid, cfg: ObstacleConfig,
                  points_cam: np.ndarray | None = None) -> np.ndarray:
    """The pixels with depth of ``detector_mask`` that the min-cut's ``mask`` left out
    and that do not lie behind the refined target (``ObstacleConfig.own_cut_parts``):
    behind the whole mask's depths, and behind those of the mask next to them;
    ``points_cam``: the (H, W, 3) organised cloud, for ``own_behind_extent_max_m``."""
    cut = detector_mask & ~mask & valid
    on = mask & valid
    if not cut.any() or not on.any():
        return np.zeros_like(cut)
    behind = cfg.own_behind_m
    if points_cam is not None and cfg.own_behind_extent_max_m > 0 and on.sum() >= 3:
        # half-width across the line of sight: sqrt(3) standard deviations (a uniform
        # spread) along the narrower lateral axis
        xy = points_cam[on][::4, :2].astype(np.float64)
        behind = max(behind, min(np.sqrt(3.0) * second_extent(xy),
                                 cfg.own_behind_extent_max_m))
    far = float(np.quantile(z[on], 0.95)) + behind
    own = cut & (z <= far)
    beyond = cut & ~own
    if not beyond.any() or cfg.own_near_px <= 0:
        return own
    # a part past the whole mask's depths is still the target's own where the mask
    # next to it is as deep (a large target receding from the camera)
    r = cfg.own_near_px
    n, comp, stats, _ = cv2.connectedComponentsWithStats(beyond.astype(np.uint8),
                                                         connectivity=8)
    h, w = z.shape
    for k in range(1, n):
        x, y, bw, bh = stats[k, :4]
        win = (slice(max(y - r, 0), min(y + bh + r, h)), slice(max(x - r, 0), min(x + bw + r, w)))
        part = comp[win] == k
        near = dilate(part, r) & on[win]
        if near.any():
            local = float(np.quantile(z[win][near], 0.95)) + behind
            own[win] |= part & (z[win] <= local)
    return own


def residual_obstacles(depth: DepthFrame, target_masks: list[np.ndarray],
                       target_scores: list[float], T_world_cam: np.ndarray, K: np.ndarray,
                       dist: np.ndarray, models: list[MapObject],
                       hidden_candidates: list[MapObject] = (),
                       known_planes: Background | list[Plane] = (),
                       cfg: ObstacleConfig = ObstacleConfig(),  # noqa: B008 - frozen, immutable default
                       detector_masks: list[np.ndarray] | None = None,
                       estimates: list[ObjectEstimate] = (),
                       classes: list[str] | None = None) -> ResidualFrame:
    """The residual layer of one frame and its obstacle clusters.

    depth: the frame's DepthFrame (left camera); target_masks: (H, W) bool refined
    masks of this frame's detections with their scores; models: known target
    models in the world (map objects, this frame's included) whose surfaces explain
    points; hidden_candidates: those not detected in this frame (full-overlap
    test); known_planes: the background so far (``Background``, or a list of planes
    found in earlier frames);
    detector_masks: the detections' masks before the min-cut, in the same order
    (``ObstacleConfig.own_cut_parts``); estimates: the models placed from this frame's
    detections (``ObjectEstimate.detection`` indexes the masks), whose fringes lie near
    them or near them grown in one size (``ObstacleConfig.fringe_model_m``,
    ``fringe_grown_m``); classes: the detections' classes, in the same order (a plate or
    a bar the fit did not place keeps its fringes near its plane or line,
    ``fringe_plane_m``, ``fringe_line_m``).
    """
    h, w = depth.depth.shape
    if len(target_masks) != len(target_scores):
        raise ValueError(f"{len(target_masks)} masks but {len(target_scores)} scores")
    if detector_masks is not None and len(detector_masks) != len(target_masks):
        raise ValueError(f"{len(detector_masks)} detector masks but {len(target_masks)} masks")
    if classes is not None and len(classes) != len(target_masks):
        raise ValueError(f"{len(classes)} classes but {len(target_masks)} masks")
    for m in [*target_masks, *(detector_masks or [])]:
        if m.shape != (h, w):
            raise ValueError(f"target mask shape {m.shape} differs from depth shape {(h, w)}")
    z = depth.depth
    lo, hi = cfg.z_range_m
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z >= lo) & (z <= hi)
    grid = np.zeros((h, w), bool)
    grid[::cfg.stride_px, ::cfg.stride_px] = True
    if detector_masks is not None and cfg.own_cut_parts:
        round_ = [c in cfg.own_round_classes for c in (classes or [None] * len(target_masks))]
        target_masks = [m | _own_cut_part(dm, m, z, valid, cfg,
                                          depth.points_cam if r else None)
                        if s >= cfg.low_score else m
                        for m, dm, s, r in zip(target_masks, detector_masks, target_scores,
                                               round_, strict=True)]
    fitted_ids = ({e.detection for e in estimates}
                  if depth.source in cfg.ring_front_sources else set())
    targets = np.zeros((h, w), bool)
    fitted = np.zeros((h, w), bool)
    for k, m in enumerate(target_masks):
        targets |= m
        if k in fitted_ids:
            fitted |= m
    targets = _target_band(targets, fitted, z, valid, cfg)
    cand = valid & grid & ~targets
    vs, us = np.nonzero(cand)
    P_cam = depth.points_cam[vs, us].astype(np.float64)
    P_world = transform_points(T_world_cam, P_cam)
    keep = ~explained_by_models(P_world, list(models), cfg.model_margin_m)
    # background: known planes first (and what lies behind them), then large new
    # planes in what is left
    known = (known_planes if isinstance(known_planes, Background)
             else Background(cfg, list(known_planes)))
    # a plane the camera sees through in this frame or before (points of several
    # things that line up) explains nothing (``Background.sees_through``)
    camera = T_world_cam[:3, 3]
    planes = known.planes
    thr = plane_band(P_cam[:, 2], cfg)
    plane_seen = known.count(P_world, camera, thr)
    surface = [not known.sees_through(t, *c) for t, c in zip(known.tracks, plane_seen,
                                                               strict=True)]
    on_plane = [p.distance(P_world) < thr for p in planes]
    bg = np.zeros(len(P_world), bool)
    for on, s in zip(on_plane, surface, strict=True):
        bg |= on & s
    if cfg.plane_behind:
        bg |= known.behind(P_world, camera, thr, plane_seen)
    rest = keep & ~bg
    z_med = float(np.median(P_cam[rest, 2])) if rest.any() else 1.0
    new = Background(cfg)
    for p, inliers in find_planes(P_world[rest], z_med, cfg):
        if not any(q.same(p, cfg) for q in planes + new.planes):
            new.observe([(p, inliers)])
    new_seen = new.count(P_world, camera, thr)
    for t, c in zip(new.tracks, new_seen, strict=True):
        planes.append(t.plane)
        on_plane.append(t.plane.distance(P_world) < thr)
        surface.append(not new.sees_through(t, *c))
        bg |= on_plane[-1] & surface[-1]
    plane_seen += new_seen
    plane_points = [(p, P_world[on & keep]) for p, on in zip(planes, on_plane, strict=True)]
    background = np.zeros((h, w), bool)
    background[vs[bg], us[bg]] = True
    keep &= ~bg
    residual = np.zeros((h, w), bool)
    residual[vs[keep], us[keep]] = True
    hidden = hidden_targets(depth, T_world_cam, K, dist, list(hidden_candidates), cfg)
    raw_targets = np.zeros((h, w), bool)
    for m in target_masks:
        raw_targets |= m

    def blocked_full() -> np.ndarray:
        # full-resolution pixels of targets and background, for the min-cut's extension
        bv, bu = np.nonzero(valid & ~raw_targets)
        pw = transform_points(T_world_cam, depth.points_cam[bv, bu].astype(np.float64))
        tz = plane_band(depth.depth[bv, bu], cfg)
        on = np.zeros(len(pw), bool)
        for p, s in zip(planes, surface, strict=True):
            if s:
                on |= p.distance(pw) < tz
        out = raw_targets.copy()
        out[bv[on], bu[on]] = True
        return out

    placed = {e.detection: e for e in estimates if 0 <= e.detection < len(target_masks)}
    for k, c in enumerate(classes or ()):
        if k in placed or c not in cfg.fringe_plane_classes + cfg.fringe_line_classes:
            continue
        own = depth.points_cam[target_masks[k] & valid].astype(np.float64)
        if len(own) < cfg.min_cluster_voxels:
            continue
        if c in cfg.fringe_plane_classes:
            placed[k] = PlateAt(*fit_plane(own, 0.03)[:2], cfg.fringe_plane_m)
        else:
            placed[k] = BarAt(*fit_line(own), cfg.fringe_line_m)
    obstacles = cluster_residual(depth, vs[keep], us[keep], P_world[keep],
                                 targets | background, blocked_full, target_masks,
                                 target_scores, hidden, T_world_cam, K, cfg, placed)
    return ResidualFrame(residual, background, planes, obstacles, sorted(hidden),
                         plane_points, plane_seen)
