"""Stage 5b's clusters: the residual layer's points grouped in 3-D into obstacle
observations (Open3D's DBSCAN on a voxel grid, pieces of one object joined again), each
extended by the min-cut where it is an indirect sign, and a target's fringe (its mask's
spill, stereo's smear past its edge) told apart from an obstacle beside it."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from scipy.spatial import cKDTree

from orbitsight.camera import invert_transform, transform_points
from orbitsight.catalog import get_template
from orbitsight.map.obstacle_types import ObstacleConfig, ObstacleObservation
from orbitsight.refine import refine_mask
from orbitsight.structures import DepthFrame, Detection, ObjectEstimate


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
def cached_model(class_name: str, params: tuple):
    """The class's lod-2 model at these parameters (cached: map objects change slowly)."""
    return get_template(class_name).instantiate(dict(params), lod=2)


def dilate(mask: np.ndarray, r: int) -> np.ndarray:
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


def upsample(grid_mask: np.ndarray, s: int) -> np.ndarray:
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


def extend_cut(mask: np.ndarray, depth: DepthFrame, blocked: np.ndarray,
               cfg: ObstacleConfig) -> np.ndarray:
    """The min-cut's extension of a cluster's pixels, minus targets and background."""
    det = Detection(0, "obstacle", 1.0, mask, np.zeros((0, 3)))
    ref = refine_mask(det, depth, None, cfg.mincut)
    return (ref.mask | mask) & ~blocked if ref.mask.any() else mask


def fringe_of(mask: np.ndarray, z_cluster: float, n_cluster: int, target_masks, confident,
              depth: DepthFrame, fx: float, cfg: ObstacleConfig,
              placed: dict[int, ObjectEstimate | PlateAt | BarAt]) -> int | None:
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
    or, for a plate or a bar the fit did not place (``placed``: index -> its ``PlateAt`` or
    ``BarAt``), far from the plane or line of its own points (``fringe_plane_m``,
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
        near = dilate(cl, cfg.touch_px)
        around = None  # the cluster dilated by 4 touch_px, when needed
        finite = np.isfinite(z)
        if (m & finite).any() and not (near & m).any():
            with np.errstate(invalid="ignore"):
                front = finite & (z < np.percentile(z[m & finite], 10)
                                  - cfg.occlusion_margin_m)
            if not (near & front).any():
                continue  # nothing in front of the target next to the cluster
            n, comp = cv2.connectedComponents(front.astype(np.uint8), connectivity=8)
            touching = np.unique(comp[dilate(m, cfg.touch_px) & front])
            if not touching.size or not (near & np.isin(comp, touching) & front).any():
                continue
        elif not (near & m).any():
            continue
        # the target's depth where they touch; stereo often has none right at a
        # silhouette, so look a little farther in, then anywhere on the target
        r = near & m & finite
        if not r.any():
            around = dilate(cl, 4 * cfg.touch_px)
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
                around = dilate(cl, 4 * cfg.touch_px)
            tgt = around & m & finite
            if tgt.any() and len(own) and not touches_in_3d(P[tgt], own, z_cluster, fx, cfg):
                continue
        # a fringe by the image and 3-D tests; the model placed from the detection, if
        # any, is tested last (its signed distances cost the most)
        if k in placed and len(own):
            at = placed[k]
            if isinstance(at, ObjectEstimate):
                if not near_model(at, own, cfg.fringe_model_m, cfg.fringe_grown_m):
                    continue  # the target's placed model stands far from it: something else
            elif np.median(at.distance(own)) > at.limit_m:
                continue  # far from the skipped plate's plane or bar's line: something else
        return k
    return None


@dataclass(frozen=True)
class PlateAt:
    """Where a plate the fit did not place lies: the plane of its own points (camera);
    its fringes lie within ``limit_m`` of it."""

    origin: np.ndarray
    normal: np.ndarray
    limit_m: float = float("inf")

    def distance(self, points: np.ndarray) -> np.ndarray:
        return np.abs((points - self.origin) @ self.normal)


@dataclass(frozen=True)
class BarAt:
    """Where a bar the fit did not place lies: the line of its own points (camera);
    its fringes lie within ``limit_m`` of it."""

    origin: np.ndarray
    axis: np.ndarray
    limit_m: float = float("inf")

    def distance(self, points: np.ndarray) -> np.ndarray:
        q = points - self.origin
        return np.linalg.norm(q - np.outer(q @ self.axis, self.axis), axis=1)


def fit_line(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit direction) of the (N, 3) points' principal axis, fitted again, three
    times, on the points within 3 median distances (at least 2 cm) of the last: the bulk
    of a bar's points, not what its mask bled onto."""
    keep = np.ones(len(points), bool)
    for _ in range(3):
        c = points[keep].mean(axis=0)
        a = np.linalg.svd(points[keep] - c, full_matrices=False)[2][0]
        d = BarAt(c, a).distance(points)
        nxt = d <= max(3.0 * float(np.median(d[keep])), 0.02)
        if nxt.sum() < 3:
            break
        keep = nxt
    return c, a


def near_model(estimate: ObjectEstimate, points_cam: np.ndarray, dist_m: float,
               grown_m: float = 0.0) -> bool:
    """Whether the median distance of (N, 3) camera points from the surface of the model
    ``estimate`` placed (lod 2) is at most ``dist_m``, or from that model with one of its
    parameters at the catalog maximum at most ``grown_m`` (a size fitted short)."""
    p_obj = transform_points(invert_transform(estimate.T_cam_obj), points_cam.astype(np.float64))

    def median_distance(params: dict[str, float]) -> float:
        model = cached_model(estimate.class_name, tuple(sorted(params.items())))
        return float(np.median(np.abs(model.sdf(p_obj))))

    if median_distance(estimate.params) <= dist_m:
        return True
    ranges = get_template(estimate.class_name).param_ranges
    return any(median_distance({**estimate.params, name: ranges[name][1]}) <= grown_m
               for name in estimate.params if estimate.params[name] < ranges[name][1])


def cluster_residual(depth, vs, us, P_world, blocked, blocked_full, target_masks, target_scores,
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
    low = [dilate(m, cfg.touch_px) for m, s in zip(target_masks, target_scores, strict=True)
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
        mask = upsample(mask, cfg.stride_px) & depth.valid & ~blocked
        z_cl = float(np.median(depth.depth[vs[sel], us[sel]]))
        if size < cfg.min_cluster_voxels:
            pieces.append((P_world[sel], mask, z_cl, int(sel.sum()) * cfg.stride_px ** 2))
            continue
        hides = tuple(i for i, hm in hidden.items() if (hm & mask).any())
        partial = any((lm & mask).any() for lm in low)
        if not hides and not partial and fringe_of(
                mask, z_cl, int(sel.sum()) * cfg.stride_px ** 2, target_masks, confident,
                depth, float(K[0, 0]), cfg, placed) is not None:
            continue
        sign = "hidden" if hides else "partial" if partial else "residual"
        pts = P_world[sel]
        if sign != "residual":
            ext = extend_cut(mask, depth, blocked_full(), cfg)
            grid = np.zeros((h, w), bool)
            grid[::cfg.stride_px, ::cfg.stride_px] = True
            ev, eu = np.nonzero(ext & grid & depth.valid)
            if len(ev):
                pts = transform_points(T_world_cam, depth.points_cam[ev, eu].astype(np.float64))
            mask = ext
        out.append(ObstacleObservation(pts, mask, sign, hides))
    if not pieces or not out:
        return out
    return join_pieces(out, pieces, depth, target_masks, confident, float(K[0, 0]), cfg,
                       placed)


def join_pieces(obs: list[ObstacleObservation], pieces, depth: DepthFrame, target_masks,
                confident, fx: float, cfg: ObstacleConfig,
                placed: dict[int, ObjectEstimate | PlateAt | BarAt]) -> list[ObstacleObservation]:
    """Each small cluster (``pieces``: points, mask, median depth, pixels) joins the
    obstacle cluster it shares a nearer target with: the target touches both in the
    image (within the dilation band that keeps clusters off it) and lies in front of
    both, their depths agree within ``piece_depth_m``, the gap between them in the image
    is at most ``piece_gap_m`` at the piece's depth, and the piece is no target's fringe
    (tested last, as it costs the most).  Pieces that join nothing are dropped."""
    reach = cfg.touch_px + cfg.target_dilate_px
    z_obs = [float(np.nanmedian(depth.depth[o.mask])) for o in obs]
    near_obs = [dilate(o.mask, reach) for o in obs]
    far = [cv2.distanceTransform((~o.mask).astype(np.uint8), cv2.DIST_L2, 3) for o in obs]
    finite = np.isfinite(depth.depth)

    def front_z(region):  # the target's median depth there; inf where it has none
        region = region & finite
        return float(np.median(depth.depth[region])) if region.any() else np.inf

    out = list(obs)
    for pts, mask, z_p, n_px in pieces:
        near_p = dilate(mask, reach)
        gap_px = cfg.piece_gap_m * fx / z_p
        for m in target_masks:
            if front_z(near_p & m) > z_p - cfg.occlusion_margin_m:
                continue  # this target does not touch the piece, or is not in front of it
            hit = [i for i in range(len(obs))
                   if abs(z_obs[i] - z_p) <= cfg.piece_depth_m
                   and far[i][mask].min() <= gap_px
                   and front_z(near_obs[i] & m) <= z_obs[i] - cfg.occlusion_margin_m]
            if hit:
                if fringe_of(mask, z_p, n_px, target_masks, confident, depth, fx,
                             cfg, placed) is not None:
                    break  # a piece of a target itself
                i = hit[0]
                o = out[i]
                out[i] = ObstacleObservation(np.vstack([o.points_world, pts]), o.mask | mask,
                                             o.sign, o.hides)
                break
    return out
