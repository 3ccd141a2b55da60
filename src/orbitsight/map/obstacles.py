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

from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np
from scipy.spatial import cKDTree

from orbitsight.camera import invert_transform, project, transform_points
from orbitsight.catalog import get_template
from orbitsight.fit.plate import fit_plane
from orbitsight.fit.pose import second_extent
from orbitsight.map.background import Background, Plane, find_planes, plane_band
from orbitsight.map.types import MapObject
from orbitsight.refine import MinCutConfig, refine_mask
from orbitsight.structures import DepthFrame, Detection, ObjectEstimate


@dataclass(frozen=True)
class ObstacleConfig:
    """The residual layer and its clustering."""

    z_range_m: tuple[float, float] = (0.3, 3.5)
    """Workspace: depth range (left camera z, metres) in which obstacles are sought."""
    loose_depth: bool = True
    """With stereo, the residual layer is taken from the depth without the edge band
    (``DepthFrame.loose``, ``StereoConfig.obstacle_layer``): denser on small plates, and
    noisier, so the obstacle map keeps only what several frames saw
    (``ObstacleMapConfig.min_support``)."""
    stride_px: int = 2
    """Pixel stride at which the residual layer is sampled."""
    target_dilate_px: int = 4
    """Target masks are dilated by this much (stereo's mixed pixels at their edges) ..."""
    ring_front_m: float = 0.1
    """... except where a pixel of that ring around a detection placed in this frame (and
    not within the ring of one the fit skipped) lies this much nearer the camera than
    every target pixel with depth within ``target_dilate_px`` of it (0: off).  A mixed
    pixel lies between a target and what is behind it, never in front; what is in front
    is an occluder, or the placed target's own part, which its model explains.  The ring
    ate an occluder's edges along every side where it crossed a target in the image:
    f3796901d's tool, 0.7 m in front of a dish, kept 69 % of its surface in the map and
    lost its 5-pixel-wide shaft whole.  Around a skipped detection the ring stays whole:
    freed there, f3696802d's never-placed tank gave a map obstacle on its far side again
    (docs/map.md, *Obstacles*)."""
    ring_front_sources: tuple[str, ...] = ("sensor",)
    """The depth sources (``DepthFrame.source``) for which ``ring_front_m`` applies.  With
    stereo a pixel nearer than the target beside it is as often stereo's own error (hull
    seen 3-4 cm in front of itself next to a target's edge): on 13 stereo map runs the
    rule added 4 map obstacles on no true obstacle and found one obstacle more and one
    fewer."""
    model_margin_m: float = 0.03
    """Points within this distance of a known target model's surface are explained."""
    plane_distance_m: float = 0.015
    """Background plane inlier distance at zero range, metres ..."""
    plane_distance_z2: float = 0.004
    """... plus this times z^2 (stereo depth noise grows with the square of the range)."""
    plane_min_area_m2: float = 0.8
    """A RANSAC plane is background if its inliers cover this area (voxel count
    times voxel area): larger than any obstacle of the catalog's kinds ..."""
    plane_wide_m: float = 1.0
    """... or if they cover ``plane_wide_area_m2`` and spread this wide along both of the
    plane's principal directions (5th to 95th percentile): wider than any obstacle (a
    blanket is at most 0.8 m a side).  Hull seen between targets: f1394402's, 2.0 x 1.5 m
    wide with 0.63-0.78 m^2 of inliers in every frame, was never background before and
    became five map obstacles."""
    plane_wide_area_m2: float = 0.3
    """See ``plane_wide_m`` and ``plane_long_m``."""
    plane_long_m: float = 1.2
    """... or if they cover ``plane_wide_area_m2`` and spread this long along their
    principal direction: longer than any flat obstacle (a 0.8 m blanket spreads at most
    0.77 m along its diagonal; a 1.2 m cable covers 0.05 m^2).  Hull seen in a strip:
    f1494502's, 1.75 x 0.85 m with 0.12-0.67 m^2 of inliers per frame and 0.63 m^2 over
    all its frames, was never background and left three map obstacles of hull.  The
    length is that of one part of the inliers, joined across gaps up to ``plane_gap_m``:
    map92002d's 0.8 m blanket and a few coplanar points of a panel and a rail (5 % of
    the inliers) spread 1.5 m, and as background the blanket's plane took 99 -> 34 % of
    its surface out of the map; its largest part spreads 0.73 m.  f1494502's strip is
    two parts 9-12 cm apart (a target stands on the hull between them)."""
    plane_gap_m: float = 0.12
    """See ``plane_long_m``."""
    max_planes: int = 3
    """Planes sought per frame."""
    ransac_iterations: int = 200
    """RANSAC iterations per plane."""
    plane_merge_deg: float = 5.0
    """A new plane within this angle ..."""
    plane_merge_m: float = 0.03
    """... and this offset of a known one is the same background plane."""
    plane_behind: bool = True
    """Depth beyond a background plane, where the plane was seen (within
    ``plane_behind_margin_m`` of its inliers over the frames), is background: a hull panel
    is opaque, and stereo's errors on it land behind it too (f1494501's and f1494503's
    hull, map obstacles of points 3-8 cm behind the hull's face)."""
    plane_behind_margin_m: float = 0.06
    """See ``plane_behind``."""
    plane_behind_max_share: float = 0.25
    """... but only beyond a plane that the camera does not see through: where it was
    seen, the depth points beyond it (by more than its band) over the frames so far
    are at most this share of those on it (``Background.opaque``).  A hull panel's own
    stereo error puts 2-5 % beyond it (f1494502, f1594603, map92002); f1594603's plane
    at z 0.2 m, points of things in front of the hull at that height, had 169 % (the
    hull and two pieces of debris seen beyond it, which it had dropped from the map).
    A plane seen through more than this explains nothing on it either
    (``Background.sees_through``): that plane had taken the debris, within its band,
    for lying on it."""
    voxel_m: float = 0.015
    """Voxel size of the downsampled residual cloud."""
    cluster_eps_m: float = 0.045
    """DBSCAN neighbourhood radius."""
    cluster_min_points: int = 6
    """DBSCAN core-point neighbours."""
    min_cluster_voxels: int = 20
    """Smaller clusters are noise, unless they are a piece of one cut off by a target:"""
    min_piece_voxels: int = 5
    """a smaller cluster of at least this many voxels, and not a target's own fringe,
    joins an obstacle cluster of the frame when a target in front of both touches both
    in the image, their median depths differ by at most ``piece_depth_m`` and their
    gap is at most ``piece_gap_m`` (one object cut in two by a thin nearer target)."""
    piece_depth_m: float = 0.2
    """See ``min_piece_voxels``.  Set on the one case that needed it, map92003d's
    moving tool behind a handrail, whose two pieces' median depths differ by 14 cm
    (0.1 joined nothing there); no held-out check (docs/map.md)."""
    piece_gap_m: float = 0.15
    """The largest gap between a piece and the obstacle cluster it joins, in the image
    at the piece's depth: the target between them is a thin one, a
    handrail or a cable with the bands about it, not a large body that happens to
    touch both.  Measured: map92003d's tool pieces 7.6 and 9.8 cm apart; the wrong
    join it stops (map92002d, a panel piece beside a box) 47 cm."""
    low_score: float = 0.9
    """Detections scored below this are partial-overlap candidates."""
    touch_px: int = 6
    """A cluster this close (pixels) to a low-score detection's mask overlaps it."""
    occlusion_margin_m: float = 0.05
    """A known target is hidden where the observed depth is this much in front of it."""
    fringe_behind_m: float = 0.15
    """A target's fringe may lie this far behind the target's depth where they touch
    (the far side of a round target, past what its mask covers)."""
    halo_px: float = 16.0
    """A fringe is smaller than the target's mask, unless 95 % of its pixels lie within
    this distance (pixels) of the mask: the band that stereo's spill and an eroded mask
    leave around a thin part is larger than the part's own mask.  The case: f893903's
    handrail at 1.67 m, skipped, whose band of 600-820 pixels (95 % within 12 px of its
    350-590-pixel refined mask) became a map obstacle (docs/map.md, *A thin rail's
    halo*)."""
    own_cut_parts: bool = True
    """Pixels of a confident detection's mask that its min-cut left out (with
    ``residual_obstacles``' ``detector_masks``) are the target's own unless they lie
    behind it (beyond 95 % of the refined mask's depths plus ``own_behind_m``,
    where a loose mask spills onto what is behind): a thin part that the cut lost
    for want of depth (an antenna's feed and mount with stereo) is no obstacle.
    ``MapBuilder`` passes the detector's mask only for detections the fit did not
    place: a placed model explains its own parts, and what its cut left out in
    front of it is an occluder (map92003d's moving tool, where a placed target's
    loose mask covered it, had been swallowed: 89 -> 63 % of its surface covered)."""
    own_behind_m: float = 0.05
    """See ``own_cut_parts``."""
    own_behind_extent_max_m: float = 0.3
    """... or, for a detection of an ``own_round_classes`` class, as far behind as the
    refined mask's half-width across the line of sight where that is larger, up to this
    (0: off): a round target's surface recedes from its front by up to its radius, so
    the far side of a large tank that the cut dropped lies beyond the front's depths
    plus ``own_behind_m`` (f3696802d: a tank of R 0.24 m seen with no keypoint, its
    dropped rim 17 cm behind, became a map obstacle).  0.3 m is the catalog's largest
    tank radius."""
    own_round_classes: tuple[str, ...] = ("fuel_tank",)
    """See ``own_behind_extent_max_m``: the classes whose body is round (a plate or a
    bar is not, and a spill behind it stays a spill)."""
    own_near_px: int = 12
    """A cut part beyond the whole refined mask's depths is still the target's own when
    it lies within ``own_behind_m`` of 95 % of the depths of the refined mask within
    this many pixels of it (0: off): on a large target receding from the camera the
    far end lies beyond the mask's 95th percentile.  Found on fr93201d (RGB-D): a
    solar panel filling the frame, seen with no keypoint, behind an obstacle that cut
    a strip at its far end off the refined mask; the strip became a map obstacle."""
    fringe_gap_m: float = 0.03
    """... and must touch the target in 3-D too: its nearest point within this of the
    target's points near it, plus the footprint at its depth of the band that keeps it
    off the target in the image (``target_dilate_px`` + ``stride_px``).  On the ten
    ``make eval-map`` runs the true fringes came within 2.2 cm plus that band; a tool
    passing 5-10 cm from a handrail, touching it only in the image, was dropped as
    the handrail's fringe until this test."""
    fringe_model_m: float = 0.1
    """... and, when the frame placed a model from the detection, must lie near that
    model: the median distance of its points from the model's surface at most this (a
    fringe is the target's own surface or stereo's spill off it, which a model that is
    somewhat off still passes close to).  Measured with ``scripts/fringe_drops.py`` over
    every second frame of eight stereo runs (f1194203, f1294301, f1294302, f1394403,
    f1494503, f1694703, fr93203, map92003d): of the 87 clusters dropped as a placed
    target's fringe, the 73 on a true obstacle (half their points or more within 2 cm
    of it: tools and brackets lying against a panel, a box or a tank) lay 0.125-0.79 m
    from the model; of the 14 others, 10 lay 0.007-0.055 m from it and 4 (points of
    neither a target nor an obstacle) 0.11-0.84 m.  A degraded mask that bleeds onto an
    obstacle lying against a target gives the 3-D contact test the obstacle's own depth."""
    fringe_plane_m: float = 0.1
    """... and, for a detection of a ``fringe_plane_classes`` class that the fit did not
    place, must lie near the plane through the detection's own points: the median
    distance of its points from that plane (``fit.plate.fit_plane``, 3 cm inliers) at
    most this, the ``fringe_model_m`` of a plate without a model.  f2695703 (stereo):
    a cable 0.44-0.79 m in front of a solar panel that no frame placed (no keypoint
    seen), touching it in the image and, through the panel's mask where it bled onto
    the cable, in 3-D too, was dropped as the panel's fringe in every frame; the true
    fringes of skipped panels in f1394401 lay 0.7-0.8 cm from the plane
    (``scripts/fringe_drops.py``, thirty-fourth session)."""
    fringe_plane_classes: tuple[str, ...] = ("solar_panel",)
    """Classes whose own points lie on one plane (a plate) for ``fringe_plane_m``."""
    fringe_line_m: float = 0.2
    """... and, for a detection of a ``fringe_line_classes`` class that the fit did not
    place, near the line through the detection's own points (a rail: its bar, the
    standoffs at most 0.10 m below it): the median distance of its points from that line
    at most this, ``fringe_model_m`` plus the catalog's highest standoff.  f1294301
    (stereo): a bracket 0.46-0.57 m off the line of a handrail that the fit did not
    place was dropped as the rail's fringe in most frames; the rail's true fringes lay
    2.2 cm from it (``scripts/fringe_drops.py``, thirty-fourth session)."""
    fringe_line_classes: tuple[str, ...] = ("handrail",)
    """Classes whose own points lie along one line (a bar) for ``fringe_line_m``."""
    fringe_grown_m: float = 0.02
    """... or lie on the model grown in one size: the median distance of its points from
    the placed model with one parameter at its catalog maximum at most this.  A size fitted
    short (a grapple fixture's shaft whose top the refined mask cut off, placed at S 0.15
    against 0.29) leaves the rest of the target beyond the model's end, 0.10-0.14 m from
    it (f1794803, eighteenth held-out set: its fixture became a map obstacle); the grown
    model passes through it.  Over every second frame of f1594601, f1494503, f1794803,
    f1394403, map92003d, f1294301 and f1494502 (``scripts/fringe_drops.py``,
    twenty-sixth session) such fringes lay 0.007-0.009 m from the grown model, the 158
    clusters on true obstacles that the rule before ``fringe_model_m`` dropped 0.053 m or
    more (a grown size can still reach an obstacle in line with a target's end)."""
    hidden_fraction: float = 0.6
    """... at this fraction of its projected surface samples that have depth."""
    hidden_samples: int = 300
    """Surface samples projected per known target for the full-overlap test."""
    mincut: MinCutConfig = field(default_factory=lambda: MinCutConfig(erode_px=2,
                                                                       outside_weight=0.0))
    """Min-cut that extends an indirect sign's contour, seeded by the cluster's pixels; no
    outside-mask prior (PCL's behaviour): the cluster is known to be short of the object."""


@dataclass(frozen=True)
class ObstacleObservation:
    """One obstacle cluster seen in one frame."""

    points_world: np.ndarray
    """(N, 3) float64 world points (residual pixels at the config's stride)."""
    mask: np.ndarray
    """(H, W) bool pixels of the cluster, left image."""
    sign: str
    """'residual', 'partial' (overlaps a low-score detection) or 'hidden' (hides a known target)."""
    hides: tuple[int, ...] = ()
    """Map ids of the known targets it hides (sign 'hidden')."""


@dataclass(frozen=True)
class ResidualFrame:
    """The residual layer of one frame and what was found in it."""

    residual: np.ndarray
    """(H, W) bool residual pixels (at the stride; others False)."""
    background: np.ndarray
    """(H, W) bool pixels explained by background planes."""
    planes: list[Plane]
    """Background planes of this frame (known and new), world; those the camera sees
    through explained nothing (``Background.sees_through``)."""
    obstacles: list[ObstacleObservation]
    hidden: list[int]
    """Map ids of known targets hidden in this frame."""
    plane_points: list[tuple[Plane, np.ndarray]] = field(default_factory=list)
    """Each of ``planes`` with its inliers in this frame, (N, 3) world (``Background``)."""
    plane_seen: list[tuple[int, int]] = field(default_factory=list)
    """Per plane of ``planes``, this frame's depth points on it and beyond it where it
    was seen (``Background.count``, for ``Background.observe``; a new plane: where its
    inliers of this frame lie)."""


def explained_by_models(points_world: np.ndarray, models: list[MapObject],
                        margin_m: float) -> np.ndarray:
    """(N,) bool: (N, 3) world points within ``margin_m`` of a model's lod-2 surface."""
    out = np.zeros(len(points_world), bool)
    for m in models:
        model = _model(m.class_name, tuple(sorted(m.params.items())))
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


def touches_in_3d(target_points: np.ndarray, points: np.ndarray, z: float, fx: float,
                  cfg: ObstacleConfig) -> bool:
    """Whether any of (N, 3) ``points`` lies within ``fringe_gap_m`` of (M, 3)
    ``target_points`` (same frame), plus the footprint at depth ``z`` of the band that keeps
    clusters off a target in the image (``target_dilate_px`` + ``stride_px``): the 3-D
    contact of a target's fringe."""
    band_m = (cfg.target_dilate_px + cfg.stride_px) * z / fx
    gap, _ = cKDTree(target_points).query(points, k=1,
                                          distance_upper_bound=cfg.fringe_gap_m + band_m)
    return bool(np.isfinite(gap).any())


@lru_cache(maxsize=64)
def _model(class_name: str, params: tuple):
    """The class's lod-2 model at these parameters (cached: map objects change slowly)."""
    return get_template(class_name).instantiate(dict(params), lod=2)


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


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    if r <= 0:
        return mask
    if r > 3:  # a distance transform costs the same for any radius; dilate does not
        # only on the mask's box grown by r: no pixel farther is within r, and the
        # chamfer distance of a pixel in the box to the mask stays inside the box
        bx, by, bw, bh = cv2.boundingRect(np.ascontiguousarray(mask).view(np.uint8))
        out = np.zeros(mask.shape, bool)
        if bw == 0:
            return out
        h, w = mask.shape
        y0, y1 = max(0, by - r - 1), min(h, by + bh + r + 1)
        x0, x1 = max(0, bx - r - 1), min(w, bx + bw + r + 1)
        far = cv2.distanceTransform((~mask[y0:y1, x0:x1]).astype(np.uint8), cv2.DIST_L2,
                                    cv2.DIST_MASK_5)
        out[y0:y1, x0:x1] = far <= r
        return out
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate(mask.astype(np.uint8), k).astype(bool)


def _upsample(grid_mask: np.ndarray, s: int) -> np.ndarray:
    """A mask set on the stride-s grid, each grid pixel filling its s x s block."""
    h, w = grid_mask.shape
    out = np.zeros((h, w), bool)
    gy, gx = np.nonzero(grid_mask[::s, ::s])
    if not len(gy):
        return out
    y0, x0 = gy.min(), gx.min()
    block = np.zeros((gy.max() - y0 + 1, gx.max() - x0 + 1), bool)
    block[gy - y0, gx - x0] = True
    big = block.repeat(s, axis=0).repeat(s, axis=1)
    Y0, X0 = y0 * s, x0 * s
    out[Y0:Y0 + big.shape[0], X0:X0 + big.shape[1]] = big[:h - Y0, :w - X0]
    return out


def _extend(mask: np.ndarray, depth: DepthFrame, blocked: np.ndarray,
            cfg: ObstacleConfig) -> np.ndarray:
    """The min-cut's extension of a cluster's pixels, minus targets and background."""
    det = Detection(0, "obstacle", 1.0, mask, np.zeros((0, 3)))
    ref = refine_mask(det, depth, None, cfg.mincut)
    return (ref.mask | mask) & ~blocked if ref.mask.any() else mask


def _target_band(targets: np.ndarray, fitted: np.ndarray, z: np.ndarray, valid: np.ndarray,
                 cfg: ObstacleConfig) -> np.ndarray:
    """``targets`` grown by ``cfg.target_dilate_px``, less the ring pixels around the
    masks of ``fitted`` targets (placed in this frame), away from the others, that lie
    ``cfg.ring_front_m`` nearer than every target pixel with depth near them."""
    grown = _dilate(targets, cfg.target_dilate_px)
    r = cfg.target_dilate_px
    if cfg.ring_front_m <= 0 or r <= 0 or not fitted.any():
        return grown
    ring = grown & ~targets & valid
    skipped = targets & ~fitted
    if skipped.any():
        ring &= ~_dilate(skipped, r)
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
        near = _dilate(part, r) & on[win]
        if near.any():
            local = float(np.quantile(z[win][near], 0.95)) + behind
            own[win] |= part & (z[win] <= local)
    return own


def residual_obstacles(depth: DepthFrame, target_masks: list[np.ndarray],
                       target_scores: list[float], T_world_cam: np.ndarray, K: np.ndarray,
                       dist: np.ndarray, models: list[MapObject],
                       hidden_candidates: list[MapObject] = (),
                       known_planes: Background | list[Plane] = (),
                       cfg: ObstacleConfig = ObstacleConfig(),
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
            placed[k] = _Plate(*fit_plane(own, 0.03)[:2], cfg.fringe_plane_m)
        else:
            placed[k] = _Bar(*_fit_line(own), cfg.fringe_line_m)
    obstacles = _clusters(depth, vs[keep], us[keep], P_world[keep], targets | background,
                          blocked_full, target_masks, target_scores, hidden, T_world_cam, K, cfg,
                          placed)
    return ResidualFrame(residual, background, planes, obstacles, sorted(hidden),
                         plane_points, plane_seen)


def _fringe_of(mask: np.ndarray, z_cluster: float, n_cluster: int, target_masks, confident,
              depth: DepthFrame, fx: float, cfg: ObstacleConfig,
              placed: dict[int, ObjectEstimate | _Plate | _Bar]) -> int | None:
    """Index of the confident detection this cluster is a fringe of, if any.

    A fringe touches the detection's mask in the image (directly, or through
    pixels in front of the target: a piece of the target seen past an occluder),
    is smaller than the mask or a band hugging it (``halo_px``), its depth lies
    within the target's depth span where they touch, and it touches the target's
    points in 3-D: stereo's spill past a silhouette, or a mask that fell short.  An
    occluder in front, something behind, or something beside the target in the image
    only is not a fringe; nor is a cluster that lies far from the model placed from the
    detection in this frame and from that model grown in any one size (``placed``:
    detection index -> estimate; ``ObstacleConfig.fringe_model_m``, ``fringe_grown_m``),
    or, for a plate or a bar the fit did not place (``placed``: index -> its ``_Plate`` or
    ``_Bar``), far from the plane or line of its own points (``fringe_plane_m``,
    ``fringe_line_m``)."""
    zimg = depth.depth
    pad = 4 * cfg.touch_px + 2
    rows_cl, cols_cl = mask.any(axis=1), mask.any(axis=0)
    for k, m_full in enumerate(target_masks):
        if not confident[k]:
            continue
        larger = n_cluster >= m_full.sum()
        # everything below runs on the window around the cluster and the target (it
        # holds the whole cluster with a margin of ``pad``, so dilations of the
        # cluster by less than that are the same as on the whole image)
        rows = np.flatnonzero(rows_cl | m_full.any(axis=1))
        cols = np.flatnonzero(cols_cl | m_full.any(axis=0))
        win = (slice(max(rows[0] - pad, 0), rows[-1] + pad + 1),
               slice(max(cols[0] - pad, 0), cols[-1] + pad + 1))
        m, z, cl = m_full[win], zimg[win], mask[win]
        if larger:
            if not m.any():
                continue
            off = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 3)[cl]
            if not (len(off) and np.percentile(off, 95) <= cfg.halo_px):
                continue  # larger than the mask, and not a band hugging it
        near = _dilate(cl, cfg.touch_px)
        around = None  # the cluster dilated by 4 touch_px, when needed
        finite = np.isfinite(z)
        if (m & finite).any() and not (near & m).any():
            with np.errstate(invalid="ignore"):
                front = finite & (z < np.percentile(z[m & finite], 10)
                                  - cfg.occlusion_margin_m)
            if not (near & front).any():
                continue  # nothing in front of the target next to the cluster
            n, comp = cv2.connectedComponents(front.astype(np.uint8), connectivity=8)
            touching = np.unique(comp[_dilate(m, cfg.touch_px) & front])
            if not touching.size or not (near & np.isin(comp, touching) & front).any():
                continue
        elif not (near & m).any():
            continue
        # the target's depth where they touch; stereo often has none right at a
        # silhouette, so look a little farther in, then anywhere on the target
        r = near & m & finite
        if not r.any():
            around = _dilate(cl, 4 * cfg.touch_px)
            r = around & m & finite
        if not r.any():
            r = m & finite
        P = depth.points_cam[win]
        own = P[cl & finite]
        if r.any():
            z_lo, z_hi = np.percentile(z[r], [10, 90])
            if not z_lo - cfg.occlusion_margin_m <= z_cluster <= z_hi + cfg.fringe_behind_m:
                continue
            # the 3-D contact, with the target's points near the cluster in the image
            if around is None:
                around = _dilate(cl, 4 * cfg.touch_px)
            tgt = around & m & finite
            if tgt.any() and len(own) and not touches_in_3d(P[tgt], own, z_cluster, fx, cfg):
                continue
        # a fringe by the image and 3-D tests; the model placed from the detection, if
        # any, is tested last (its signed distances cost the most)
        if k in placed and len(own):
            at = placed[k]
            if isinstance(at, ObjectEstimate):
                if not _near_model(at, own, cfg.fringe_model_m, cfg.fringe_grown_m):
                    continue  # the target's placed model stands far from it: something else
            elif np.median(at.distance(own)) > at.limit_m:
                continue  # far from the skipped plate's plane or bar's line: something else
        return k
    return None


@dataclass(frozen=True)
class _Plate:
    """Where a plate the fit did not place lies: the plane of its own points (camera);
    its fringes lie within ``limit_m`` of it."""

    origin: np.ndarray
    normal: np.ndarray
    limit_m: float = float("inf")

    def distance(self, points: np.ndarray) -> np.ndarray:
        return np.abs((points - self.origin) @ self.normal)


@dataclass(frozen=True)
class _Bar:
    """Where a bar the fit did not place lies: the line of its own points (camera);
    its fringes lie within ``limit_m`` of it."""

    origin: np.ndarray
    axis: np.ndarray
    limit_m: float = float("inf")

    def distance(self, points: np.ndarray) -> np.ndarray:
        q = points - self.origin
        return np.linalg.norm(q - np.outer(q @ self.axis, self.axis), axis=1)


def _fit_line(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit direction) of the (N, 3) points' principal axis, fitted again, three
    times, on the points within 3 median distances (at least 2 cm) of the last: the bulk
    of a bar's points, not what its mask bled onto."""
    keep = np.ones(len(points), bool)
    for _ in range(3):
        c = points[keep].mean(axis=0)
        a = np.linalg.svd(points[keep] - c, full_matrices=False)[2][0]
        d = _Bar(c, a).distance(points)
        nxt = d <= max(3.0 * float(np.median(d[keep])), 0.02)
        if nxt.sum() < 3:
            break
        keep = nxt
    return c, a


def _near_model(estimate: ObjectEstimate, points_cam: np.ndarray, dist_m: float,
                grown_m: float = 0.0) -> bool:
    """Whether the median distance of (N, 3) camera points from the surface of the model
    ``estimate`` placed (lod 2) is at most ``dist_m``, or from that model with one of its
    parameters at the catalog maximum at most ``grown_m`` (a size fitted short)."""
    p_obj = transform_points(invert_transform(estimate.T_cam_obj), points_cam.astype(np.float64))

    def median_distance(params: dict[str, float]) -> float:
        model = _model(estimate.class_name, tuple(sorted(params.items())))
        return float(np.median(np.abs(model.sdf(p_obj))))

    if median_distance(estimate.params) <= dist_m:
        return True
    ranges = get_template(estimate.class_name).param_ranges
    return any(median_distance({**estimate.params, name: ranges[name][1]}) <= grown_m
               for name in estimate.params if estimate.params[name] < ranges[name][1])


def _clusters(depth, vs, us, P_world, blocked, blocked_full, target_masks, target_scores,
              hidden, T_world_cam, K, cfg, placed) -> list[ObstacleObservation]:
    import open3d as o3d

    h, w = depth.depth.shape
    if len(P_world) < cfg.min_cluster_voxels:
        return []
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P_world))
    down = pcd.voxel_down_sample(cfg.voxel_m)
    labels = np.asarray(down.cluster_dbscan(cfg.cluster_eps_m, cfg.cluster_min_points))
    V = np.asarray(down.points)
    d, nn = cKDTree(V).query(P_world, k=1)
    pix_label = np.where(d <= cfg.voxel_m, labels[nn], -1)
    low = [_dilate(m, cfg.touch_px) for m, s in zip(target_masks, target_scores, strict=True)
           if s < cfg.low_score]
    confident = [s >= cfg.low_score for s in target_scores]
    out = []
    pieces = []  # (points, mask, depth, pixels) of clusters too small on their own
    for lab in range(int(labels.max()) + 1 if len(labels) else 0):
        size = int((labels == lab).sum())
        if size < min(cfg.min_piece_voxels, cfg.min_cluster_voxels):
            continue
        sel = pix_label == lab
        mask = np.zeros((h, w), bool)
        mask[vs[sel], us[sel]] = True
        mask = _upsample(mask, cfg.stride_px) & depth.valid & ~blocked
        z_cl = float(np.median(depth.depth[vs[sel], us[sel]]))
        if size < cfg.min_cluster_voxels:
            pieces.append((P_world[sel], mask, z_cl, int(sel.sum()) * cfg.stride_px ** 2))
            continue
        hides = tuple(i for i, hm in hidden.items() if (hm & mask).any())
        partial = any((lm & mask).any() for lm in low)
        if not hides and not partial and _fringe_of(
                mask, z_cl, int(sel.sum()) * cfg.stride_px ** 2, target_masks, confident,
                depth, float(K[0, 0]), cfg, placed) is not None:
            continue
        sign = "hidden" if hides else "partial" if partial else "residual"
        pts = P_world[sel]
        if sign != "residual":
            ext = _extend(mask, depth, blocked_full(), cfg)
            grid = np.zeros((h, w), bool)
            grid[::cfg.stride_px, ::cfg.stride_px] = True
            ev, eu = np.nonzero(ext & grid & depth.valid)
            if len(ev):
                pts = transform_points(T_world_cam, depth.points_cam[ev, eu].astype(np.float64))
            mask = ext
        out.append(ObstacleObservation(pts, mask, sign, hides))
    if not pieces or not out:
        return out
    return _join_pieces(out, pieces, depth, target_masks, confident, float(K[0, 0]), cfg,
                        placed)


def _join_pieces(obs: list[ObstacleObservation], pieces, depth: DepthFrame, target_masks,
                 confident, fx: float, cfg: ObstacleConfig,
                 placed: dict[int, ObjectEstimate | _Plate | _Bar]) -> list[ObstacleObservation]:
    """Each small cluster (``pieces``: points, mask, median depth, pixels) joins the
    obstacle cluster it shares a nearer target with: the target touches both in the
    image (within the dilation band that keeps clusters off it) and lies in front of
    both, their depths agree within ``piece_depth_m``, the gap between them in the image
    is at most ``piece_gap_m`` at the piece's depth, and the piece is no target's fringe
    (tested last, as it costs the most).  Pieces that join nothing are dropped."""
    reach = cfg.touch_px + cfg.target_dilate_px
    z_obs = [float(np.nanmedian(depth.depth[o.mask])) for o in obs]
    near_obs = [_dilate(o.mask, reach) for o in obs]
    far = [cv2.distanceTransform((~o.mask).astype(np.uint8), cv2.DIST_L2, 3) for o in obs]
    finite = np.isfinite(depth.depth)

    def front_z(region):  # the target's median depth there; inf where it has none
        region = region & finite
        return float(np.median(depth.depth[region])) if region.any() else np.inf

    out = list(obs)
    for pts, mask, z_p, n_px in pieces:
        near_p = _dilate(mask, reach)
        gap_px = cfg.piece_gap_m * fx / z_p
        for m in target_masks:
            if front_z(near_p & m) > z_p - cfg.occlusion_margin_m:
                continue  # this target does not touch the piece, or is not in front of it
            hit = [i for i in range(len(obs))
                   if abs(z_obs[i] - z_p) <= cfg.piece_depth_m
                   and far[i][mask].min() <= gap_px
                   and front_z(near_obs[i] & m) <= z_obs[i] - cfg.occlusion_margin_m]
            if hit:
                if _fringe_of(mask, z_p, n_px, target_masks, confident, depth, fx,
                              cfg, placed) is not None:
                    break  # a piece of a target itself
                i = hit[0]
                o = out[i]
                out[i] = ObstacleObservation(np.vstack([o.points_world, pts]), o.mask | mask,
                                             o.sign, o.hides)
                break
    return out
