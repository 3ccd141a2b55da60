"""Stage 3b: 3-D min-cut refinement of a detection's mask (paper, section 2.6).

After PCL's ``MinCutSegmentation``: the valid points of the *dilated* mask form
a k-nearest-neighbour graph; each edge of length l costs exp(-(l / sigma)^2) to
cut (smoothing); seeds (the confident lifted keypoints and the core of the
eroded mask that is 3-D connected to them) are tied to the source
(foreground); other mask nodes get a weaker source capacity, higher where they
are 3-D connected to the keypoints; every node pays a background penalty that
grows with its distance from the nearest seed over a radius r.

Distance for the background penalty
-----------------------------------
PCL measures it in the cloud's x-y plane ("horizontal radius"), which assumes a
cloud with z up, where an object's footprint is horizontal.  In the camera frame
the analogue of the footprint is the object's extent *across* the line of
sight, so by default the distance is measured perpendicular to the mean viewing
ray of the seeds (in the plane orthogonal to it).  Full 3-D distance
(``penalty_distance='3d'``) penalises the object's own faces that recede from
the camera (laterally near the seeds, far in depth, where the stereo error also
grows with Z^2): measured on 6-px eroded masks it recovers less (IoU 0.85 vs 0.92
for a box).  Separation in depth is the smoothing term's job (a depth step is a
long, cheap edge).  The distance is to the nearest seed, not to the seeds'
centroid, because the seeds are spread over the whole object.

The graph is built on a pixel-stride subsample of the region (the stride grows
to keep about ``max_nodes`` nodes); every region pixel then takes the label of
the nearest in 3-D of the four graph nodes around it (the nearest in depth alone
mislabels the rim of a thin plate on a receding surface).  Pixels without depth
stay foreground only inside the detector's mask and inside a morphological
closing of the refined foreground.

With stereo depth the outline is then moved onto the left image's edges
(``_snap_to_edges``): SGBM's window smears a surface's depth a few pixels past
its silhouette, so the 3-D cut's outline is fattened there, and a mask shifted or
eroded by a few pixels cannot be told from that by depth.  A 2-D graph cut over
a band of ``snap_band_px`` about the outline, with the cut's labels as weak unary
terms and contrast-sensitive smoothing (as GrabCut's), puts the outline on the
strongest edge in the band.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import maxflow
import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from orbitsight.catalog import get_template
from orbitsight.errors import TemplateError
from orbitsight.structures import DepthFrame, Detection, LiftedKeypoints, RefinedObject


@dataclass(frozen=True)
class MinCutConfig:
    """Graph and costs of the min-cut refinement."""

    dilate_px: int = 12
    """The region searched is the detector's mask dilated by this many pixels."""
    erode_px: int = 10
    """The mask core that seeds the foreground is the mask eroded by this many pixels."""
    core_depth_margin_m: float = 0.05
    """Core pixels must lie within the lifted keypoints' depth span plus this margin
    plus half the class's largest size (a loose mask's background is cut off)."""
    stride_px: int = 2
    """Smallest pixel stride of the graph nodes (the region is labelled at full resolution)."""
    max_nodes: int = 700
    """The stride grows until the graph has at most about this many nodes."""
    k_neighbors: int = 8
    """Neighbours per node in the kNN graph."""
    sigma_factor: float = 1.5
    """Smoothing sigma as a multiple of the median nearest-neighbour distance."""
    sigma_m: float | None = None
    """Fixed smoothing sigma in metres; None means ``sigma_factor`` times spacing."""
    radius_m: float = 0.1
    """Background radius r: penalty = background_weight * d / r."""
    penalty_distance: str = "lateral"
    """'3d': distance to the nearest seed; 'lateral': the same across the mean
    viewing ray (PCL's x-y plane transposed to the camera frame)."""
    background_weight: float = 0.15
    """Scale of the background penalty (sink capacity).  0.15 with outside_weight
    1.0 on whole generated scenes (seeds 90021-90022, exact depth): clean masks
    -0.016 mean IoU, degraded +0.097; at 1.0 (no prior) -0.103 and +0.093, because
    long parts far from the keypoints were cut away."""
    source_weight: float = 0.2
    """Foreground capacity of non-seed nodes inside the detector's mask that are not
    3-D connected to the seeded keypoints (a loose mask on another surface)."""
    linked_weight: float = 1.0
    """Foreground capacity of non-seed mask nodes 3-D connected to the keypoints."""
    seed_weight: float = 1e3
    """Foreground capacity of seeds (effectively hard)."""
    outside_weight: float = 1.0
    """Extra background capacity of nodes outside the detector's mask (a prior that
    the 2-D mask is roughly right; 0 is PCL's behaviour).  Without it the weaker
    background penalty lets the cut grow onto the structure an object stands on."""
    holes: str = "enclosed"
    """How mask pixels without depth are labelled: 'closing' (kept inside a
    closing of the cut's foreground) or 'enclosed' (that, and holes wholly inside
    the mask take the label of the nearest pixel with depth)."""
    seed_linked_only: bool = True
    """Seed only core nodes 3-D connected to a confident keypoint (else every core
    node within the keypoints' depth span)."""
    linked_core_min: float = 0.5
    """...unless the connected nodes are less than this fraction of the core: then
    the keypoints sit on a part that a gap separates from the body (an antenna's
    feed, seen with its dish), and every core node seeds."""
    seed_min_weight: float = 0.5
    """Lifted keypoints at least this confident pick the seeded components (hidden
    keypoints, predicted with low p, may sit on the surface in front or behind)."""
    occluded_parts: bool = True
    """Also seed the core of a part that is not 3-D connected to the keypoints' part
    because something in front, outside the mask, cuts it off (a handrail across a
    tank): the part does not touch the keypoints' part on the node grid, and at least
    ``occluded_min_front`` grid cells outside the mask next to it are nearer by
    ``occluded_margin_m`` or, with stereo depth, lit but without depth (stereo loses
    a thin occluder's depth at its edges).  A bleed onto a surface behind touches the
    object in the image, and one beyond a gap of black sky has nothing in front."""
    occluded_margin_m: float = 0.05
    occluded_min_core: int = 8
    """Core nodes such a part needs."""
    occluded_min_front: int = 3
    link_sigmas: float = 3.0
    """Edges shorter than this many sigmas connect the core to the keypoints."""
    fill_px: int = 3
    """Half size of the closing that lets depth-less pixels inside the mask stay foreground."""
    sky_level: int = 8
    """With stereo depth and the left image given to ``refine_mask``, mask pixels
    without depth brighter than this (brightest channel, 0-255) keep their 2-D label:
    stereo finds no depth on a lit textureless face either, while the black sky
    stays dark.  Sensor depth has no such ambiguity (a hole is no return), so the
    rule does not apply to it.  0: off."""
    snap: str = "stereo"
    """Move the cut's outline onto the image's edges by a 2-D graph cut over the window
    (``_snap_to_edges``): 'stereo' (stereo depth only: its outline is fattened by the
    matching window), 'always' or 'off'.  Needs the left image."""
    snap_band_px: float = 7.0
    """The outline may move by up to this much (px): by half a thin part's half
    thickness at most, and only within this distance of pixels with depth (where the
    outline came from the cut); within the band the label's weight ramps from
    ``snap_floor`` at the outline to 1.  Chosen on the dev seeds 11-13 (stereo, mean IoU
    change, clean / degraded masks): no snap -0.094 / -0.029; a 4-px band, smoothing 2,
    without the thin-part and depth limits -0.073 / +0.010; a 6-px band, smoothing 4,
    with the thin-part limit -0.056 / +0.056, but it pulled the depth-less outlines
    of dark objects onto their shading; with the depth limit too, -0.052 / +0.036 at
    (6 px, 4), -0.051 / +0.049 at (7 px, 6), -0.054 / +0.055 at (9 px, 8); the final
    settings (7 px, 6, floor 0.5, half thickness) -0.050 / +0.051.  With sensor depth
    it costs (clean -0.011 -> -0.026), hence 'stereo'."""
    snap_floor: float = 0.5
    """Weight of the cut's label on its outline.  At 0.2 a 4-px bar without any image
    edge lost a pixel on each side (its shorter outline paid for the labels); at 0.5
    it stays; the dev seeds' numbers did not move (-0.051 / +0.056 vs -0.050 / +0.051)."""
    snap_smooth: float = 6.0
    """Weight of the contrast-sensitive smoothing between 4-neighbours, relative to a
    confident label."""
    sparse_density: float = 0.5
    """Where fewer than this fraction of the mask's pixels have depth (textureless
    surfaces give stereo little to match), the mask's pixels without depth keep
    their 2-D label: the cut only decides where there is 3-D evidence."""


def _disk(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


@lru_cache(maxsize=16)
def _template_size(class_name: str) -> float:
    """Bounding-box diagonal of the class at its largest parameters, lod 0, metres."""
    tpl = get_template(class_name)
    big = {n: hi for n, (_, hi) in tpl.param_ranges.items()}
    b = tpl.instantiate(big, lod=0).bounds
    return float(np.linalg.norm(b[1] - b[0]))


def _class_size(class_name: str, lifted_points: np.ndarray) -> float:
    """The object's largest possible size; the keypoints' spread for unknown classes."""
    try:
        return _template_size(class_name)
    except (TemplateError, KeyError, ValueError):
        return float(np.linalg.norm(lifted_points.max(axis=0) - lifted_points.min(axis=0)))


def _empty(shape) -> RefinedObject:
    return RefinedObject(mask=np.zeros(shape, bool), points_cam=np.zeros((0, 3)))


def refine_mask(
    det: Detection,
    depth: DepthFrame,
    lifted: LiftedKeypoints,
    cfg: MinCutConfig = MinCutConfig(),
    image: np.ndarray | None = None,
) -> RefinedObject:
    """Min-cut refinement of ``det.mask`` (H, W) on ``depth`` (left camera).

    ``image``: the left image (H, W, 3) or (H, W), for stereo depth's lit holes
    (``MinCutConfig.sky_level``, and the outline's snap onto image edges,
    ``MinCutConfig.snap``).  Returns the refined (H, W) bool mask and the (N, 3)
    float64 camera-frame points of its pixels with depth that the 3-D cut kept (a
    pixel the snap adds keeps its 2-D label but lends the fit no point).  An empty mask or
    a region without depth gives an empty RefinedObject (the fitting stage skips it
    with a reason).
    """
    mask = np.asarray(det.mask, bool)
    h, w = depth.depth.shape
    if mask.shape != (h, w):
        raise ValueError(f"mask shape {mask.shape} differs from depth shape {(h, w)}")
    if not mask.any():
        return _empty((h, w))
    # everything below runs on the mask's bounding box plus the dilation margin
    ys, xs = np.nonzero(mask)
    m = cfg.dilate_px + cfg.fill_px + 2
    Y0, Y1 = max(ys.min() - m, 0), min(ys.max() + m + 1, h)
    X0, X1 = max(xs.min() - m, 0), min(xs.max() + m + 1, w)
    lp = lifted.points_cam[lifted.valid] if lifted is not None else np.zeros((0, 3))
    lw = lifted.weight[lifted.valid] if lifted is not None else np.zeros(0)
    if image is not None and image.shape[:2] != (h, w):
        raise ValueError(f"image shape {image.shape[:2]} differs from depth shape {(h, w)}")
    lit = grey = None
    if image is not None:
        win_img = image[Y0:Y1, X0:X1]
        if cfg.sky_level > 0 and depth.source == "stereo":
            lit = (win_img.max(axis=2) if win_img.ndim == 3 else win_img) > cfg.sky_level
        if cfg.snap == "always" or (cfg.snap == "stereo" and depth.source == "stereo"):
            grey = (cv2.cvtColor(win_img, cv2.COLOR_BGR2GRAY) if win_img.ndim == 3
                    else win_img).astype(np.float32)
    win = _refine_window(mask[Y0:Y1, X0:X1], depth.depth[Y0:Y1, X0:X1],
                         depth.points_cam[Y0:Y1, X0:X1], det.class_name, lp, lw, cfg, lit,
                         grey)
    if win is None:
        return _empty((h, w))
    refined = np.zeros((h, w), bool)
    refined[Y0:Y1, X0:X1] = win[0]
    return RefinedObject(mask=refined, points_cam=win[1])


def _snap_to_edges(label, region, grey, cfg, valid=None):
    """(h, w) bool: ``label`` relabelled by a 2-D graph cut whose unary terms are the
    label, weak near its outline and fixed beyond the band (``snap_band_px``), and
    whose pairwise terms are contrast-sensitive (GrabCut's exp(-beta dI^2)), so the
    outline moves onto the strongest image edge within the band.  Outside ``region``
    is background.  Only the band's pixels are graph nodes: a fixed neighbour adds its
    edge to the node's source (foreground) or sink capacity."""
    lab8 = label.astype(np.uint8)
    inside = cv2.distanceTransform(lab8, cv2.DIST_L2, 3)
    d = np.where(label, inside, cv2.distanceTransform(1 - lab8, cv2.DIST_L2, 3))
    # a thin part may move by half its half thickness at most
    band = min(cfg.snap_band_px, float(inside.max()) / 2.0)
    free = (d <= band) & region
    if valid is not None:  # only where the cut's outline came from depth
        free &= cv2.dilate(valid.astype(np.uint8), _disk(int(np.ceil(band)))).astype(bool)
    if not free.any():
        return label & region
    conf = cfg.snap_floor + (1 - cfg.snap_floor) * np.clip((d - 1) / max(band - 1, 1), 0, 1)
    fixed_fg = label & ~free & region
    dx = (grey[:, 1:] - grey[:, :-1]) ** 2
    dy = (grey[1:] - grey[:-1]) ** 2
    beta = 1.0 / max(float(dx.sum() + dy.sum()) / max(dx.size + dy.size, 1) * 2.0, 1e-6)
    node = np.full(label.shape, -1, np.int64)
    node[free] = np.arange(int(free.sum()))
    src = np.where(label[free], conf[free], 0.0)
    snk = np.where(label[free], 0.0, conf[free])
    pairs = []
    for a, b, fa, fb, d2 in ((node[:, :-1], node[:, 1:], fixed_fg[:, :-1], fixed_fg[:, 1:], dx),
                             (node[:-1], node[1:], fixed_fg[:-1], fixed_fg[1:], dy)):
        wgt = cfg.snap_smooth * np.exp(-beta * d2)
        both = (a >= 0) & (b >= 0)
        pairs.append((a[both], b[both], wgt[both]))
        # a free node beside a fixed pixel: the edge becomes a terminal capacity
        for n_, other_fg, other_free in ((a, fb, b >= 0), (b, fa, a >= 0)):
            m = (n_ >= 0) & ~other_free
            np.add.at(src, n_[m & other_fg], wgt[m & other_fg])
            np.add.at(snk, n_[m & ~other_fg], wgt[m & ~other_fg])
    g = maxflow.Graph[float](len(src), sum(len(p[0]) for p in pairs))
    ids = g.add_nodes(len(src))
    for a, b, wgt in pairs:
        g.add_edges(ids[a], ids[b], wgt, wgt)
    g.add_grid_tedges(ids, src, snk)
    g.maxflow()
    out = fixed_fg.copy()
    out[free] = ~g.get_grid_segments(ids)
    return out


def _occluded_parts(comp, linked, core_n, node_ok, in_mask, z, lit, cfg) -> np.ndarray:
    """Nodes of the unlinked components that something in front cuts off from the
    linked part (``MinCutConfig.occluded_parts``).  comp, linked, core_n, z: per node;
    node_ok, in_mask, lit (None with sensor depth): on the node grid."""
    gh, gw = node_ok.shape
    grid = np.full((gh, gw), -1)
    grid[node_ok] = comp
    zgrid = np.full((gh, gw), np.nan)
    zgrid[node_ok] = z
    out_mask = ~in_mask  # on the whole grid
    unseen = ~node_ok & (lit if lit is not None else False)  # lit, no stereo depth
    lgrid = np.zeros((gh, gw), bool)
    lgrid[node_ok] = linked
    out = np.zeros(len(comp), bool)
    box = np.ones((3, 3), np.uint8)
    for c in np.unique(comp[~linked & core_n]):
        members = comp == c
        if (members & core_n).sum() < cfg.occluded_min_core:
            continue
        cg = grid == c
        ring = cv2.dilate(cg.astype(np.uint8), box).astype(bool) & ~cg
        if (ring & lgrid).any():
            continue  # it touches the keypoints' part: a surface behind it, or a bleed
        zc = float(np.median(z[members]))
        with np.errstate(invalid="ignore"):
            front = ring & out_mask & ((zgrid < zc - cfg.occluded_margin_m) | unseen)
        if front.sum() >= cfg.occluded_min_front:
            out |= members
    return out


def _refine_window(mask, zimg, points, class_name, lp, lw, cfg, lit=None, grey=None):
    """The min-cut on one window: (refined mask, (N, 3) points) or None if no depth."""
    h, w = mask.shape
    valid = np.isfinite(zimg) & (zimg > 0)
    m8 = mask.astype(np.uint8)
    region = cv2.dilate(m8, _disk(cfg.dilate_px)).astype(bool)
    # the core: eroded by erode_px, or by half the mask's thickness where it is thin
    inset = cv2.distanceTransform(np.pad(m8, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
    core = inset > min(float(cfg.erode_px), 0.5 * float(inset.max()))
    if len(lp):
        half = 0.5 * _class_size(class_name, lp)
        zlo = lp[:, 2].min() - half
        zhi = lp[:, 2].max() + half
        with np.errstate(invalid="ignore"):
            core &= (zimg >= zlo - cfg.core_depth_margin_m) & (
                zimg <= zhi + cfg.core_depth_margin_m)
    # the region's bounding box: the mask's grown by the (elliptic) dilation radius
    rows_any, cols_any = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    r = cfg.dilate_px
    y0, y1 = max(rows_any[0] - r, 0), min(rows_any[-1] + r + 1, h)
    x0, x1 = max(cols_any[0] - r, 0), min(cols_any[-1] + r + 1, w)
    n_valid = int((region[y0:y1, x0:x1] & valid[y0:y1, x0:x1]).sum())
    s = max(cfg.stride_px, int(np.ceil(np.sqrt(n_valid / cfg.max_nodes))))
    # graph nodes: the valid region pixels on the stride grid of the bounding box
    gv, gu = np.mgrid[y0:y1:s, x0:x1:s]
    node_ok = region[gv, gu] & valid[gv, gu]
    if node_ok.sum() < 2:
        if not (mask & valid).any():
            return None
        return mask & valid, points[mask & valid].astype(np.float64)
    nv, nu = gv[node_ok], gu[node_ok]
    P = points[nv, nu].astype(np.float64)
    n = len(P)
    tree = cKDTree(P)
    kk = min(cfg.k_neighbors + 1, n)
    dist, idx = tree.query(P, k=kk)
    dist, idx = dist[:, 1:], idx[:, 1:]
    sigma = cfg.sigma_m if cfg.sigma_m is not None else cfg.sigma_factor * max(
        float(np.median(dist[:, 0])), 1e-6)
    src = np.repeat(np.arange(n), kk - 1)
    dst = idx.ravel()
    a, b = np.minimum(src, dst), np.maximum(src, dst)
    key = np.unique((a * n + b)[a != b])  # kNN is not symmetric: one edge per pair
    pair = np.stack([key // n, key % n], axis=1)
    lengths = np.linalg.norm(P[pair[:, 0]] - P[pair[:, 1]], axis=1)
    cap = np.exp(-((lengths / sigma) ** 2))

    # seeds: core nodes 3-D connected (edges shorter than link_sigmas * sigma) to a
    # confident lifted keypoint, so a core that a loose mask spreads onto a surface
    # behind does not seed it; the keypoints' own nodes are seeds too
    core_n = core[nv, nu]
    seed = core_n.copy()
    linked = np.ones(n, bool)
    if len(lp):
        conf = lw >= cfg.seed_min_weight
        lq = lp[conf] if conf.any() else lp
        d_kp, i_kp = tree.query(lq, k=1)
        i_kp = i_kp[d_kp < cfg.core_depth_margin_m]
        if len(i_kp):
            short = lengths < cfg.link_sigmas * sigma
            graph = coo_matrix((np.ones(short.sum()), (pair[short, 0], pair[short, 1])),
                               shape=(n, n))
            _, comp = connected_components(graph, directed=False)
            linked = np.isin(comp, comp[i_kp])
            seed = core_n & linked
            if not cfg.seed_linked_only or seed.sum() < cfg.linked_core_min * core_n.sum():
                seed = core_n.copy()
            elif cfg.occluded_parts:
                part = _occluded_parts(comp, linked, core_n, node_ok, mask[gv, gu],
                                       zimg[nv, nu], None if lit is None else lit[gv, gu],
                                       cfg)
                seed |= core_n & part
                linked |= part
            seed[i_kp] = True
    if not seed.any():
        seed = core_n if core_n.any() else mask[nv, nu]
    if not seed.any():
        # no node with depth lies on the mask (a textureless object, or a sliver
        # between grid nodes): nothing anchors the cut, so the mask is kept as it is
        keep = mask & valid
        return (keep, points[keep].astype(np.float64)) if keep.any() else None

    # background penalty: distance to the nearest seed across the mean viewing ray
    if cfg.penalty_distance == "lateral":
        ray = P[seed].mean(axis=0)
        ray /= np.linalg.norm(ray)
        Q = P @ (np.eye(3) - np.outer(ray, ray)).T
    elif cfg.penalty_distance == "3d":
        Q = P
    else:
        raise ValueError(f"penalty_distance must be '3d' or 'lateral', got "
                         f"{cfg.penalty_distance!r}")
    d_seed, _ = cKDTree(Q[seed]).query(Q, k=1)
    sink = cfg.background_weight * d_seed / cfg.radius_m
    sink[~mask[nv, nu]] += cfg.outside_weight
    source = np.where(mask[nv, nu], np.where(linked, cfg.linked_weight, cfg.source_weight), 0.0)
    source[seed] = cfg.seed_weight
    sink[seed] = 0.0

    g = maxflow.Graph[float](n, len(pair))
    nodes = g.add_nodes(n)
    g.add_edges(nodes[pair[:, 0]], nodes[pair[:, 1]], cap, cap)
    g.add_grid_tedges(nodes, source, sink)
    g.maxflow()
    fg_node = ~g.get_grid_segments(nodes)  # True = source side

    # label every region pixel by the nearest in 3-D of the 4 surrounding nodes with
    # depth (ties: the first of (0, 0), (0, 1), (1, 0), (1, 1)).  Where those nodes
    # agree that is their label; only the pixels of the grid cells that the cut
    # crosses need the distances
    gh, gw = gv.shape
    fg_grid = np.zeros((gh, gw), bool)
    fg_grid[node_ok] = fg_node
    offsets = ((0, 0), (0, 1), (1, 0), (1, 1))
    cell_rows = [np.minimum(np.arange(gh) + dy, gh - 1) for dy in (0, 1)]
    cell_cols = [np.minimum(np.arange(gw) + dx, gw - 1) for dx in (0, 1)]
    any_fg = np.zeros((gh, gw), bool)
    any_bg = np.zeros((gh, gw), bool)
    for dy, dx in offsets:
        rr, cc = np.ix_(cell_rows[dy], cell_cols[dx])
        any_fg |= fg_grid[rr, cc]
        any_bg |= node_ok[rr, cc] & ~fg_grid[rr, cc]
    pix_rows, pix_cols = np.ix_(np.arange(y1 - y0) // s, np.arange(x1 - x0) // s)
    todo = region[y0:y1, x0:x1] & valid[y0:y1, x0:x1]
    lab = todo & (any_fg & ~any_bg)[pix_rows, pix_cols]
    ry, rx = np.nonzero(todo & (any_fg & any_bg)[pix_rows, pix_cols])
    if len(ry):
        node_p = np.where(node_ok[..., None], points[gv, gu], np.inf)  # inf: no depth
        pp = points[ry + y0, rx + x0].astype(np.float64)
        by, bx = ry // s, rx // s
        best = np.full(len(ry), np.inf)
        best_fg = np.zeros(len(ry), bool)
        for dy, dx in offsets:
            iy, ix = cell_rows[dy][by], cell_cols[dx][bx]
            d3 = np.sqrt(((node_p[iy, ix] - pp) ** 2).sum(axis=1))
            nearer = d3 < best
            best[nearer] = d3[nearer]
            best_fg[nearer] = fg_grid[iy, ix][nearer]
        lab[ry, rx] = best_fg
    fg_valid = np.zeros((h, w), bool)
    fg_valid[y0:y1, x0:x1] = lab
    closed = cv2.morphologyEx(fg_valid.astype(np.uint8), cv2.MORPH_CLOSE,
                              _disk(cfg.fill_px)).astype(bool)
    density = (mask & valid).sum() / max(int(mask.sum()), 1)
    hole = mask & ~valid
    if density < cfg.sparse_density:
        keep_2d = hole
    else:
        keep_2d = closed & hole
        if cfg.holes == "enclosed" and hole.any():
            # Stereo leaves holes inside objects (textureless faces) that a small
            # closing cannot bridge.  A hole wholly inside the mask takes the label of
            # the nearest pixel with depth; a hole that runs out of the mask (open sky
            # or background the mask bled onto) keeps the closing rule.
            n, comp = cv2.connectedComponents((region & ~valid).astype(np.uint8), connectivity=8)
            leaks = np.zeros(n, bool)
            leaks[np.unique(comp[region & ~valid & ~mask])] = True
            interior = hole & ~leaks[comp]
            if interior.any():
                _, (iy, ix) = distance_transform_edt(~(region & valid), return_indices=True)
                keep_2d |= interior & fg_valid[iy, ix]
    if lit is not None:
        keep_2d |= hole & lit
    out = fg_valid | keep_2d
    if grey is not None and out.any():
        out = _snap_to_edges(out, region, grey, cfg, valid)
        fg_valid &= out  # a pixel the outline left is not the object's, whatever its depth
    return out, points[fg_valid].astype(np.float64)
