"""Stage 4d: a mounted target's height above, and its turn towards, the surface it
stands on.

A handrail seen from above shows its bar and the tops of its standoffs; its feet,
where the standoff height S ends, are hidden behind the bar or in the standoffs'
own shadow of the view.  The keypoints then lie on one line (the bar's ends and
grip), which fixes the bar but neither S nor the turn of the standoffs about the
bar; the refined points fix that turn only as well as the few standoff pixels do
(with stereo depth, badly), and the joint fit leaves S where it started.  But the
catalog puts the handrail's origin *on the mounting surface*, +z away from it, and
that surface is in view around the rail.  So, after the joint fit:

1. the depth points around the detection's mask that lie within reach of the bar
   (a shell about its axis out to where the surface can be for any S in the catalog
   range, over the bar's length and a margin) are searched for a plane (Open3D's
   RANSAC ``segment_plane``, as the map's background planes are);
2. a plane parallel to the bar, at a distance from it that a catalog S allows,
   under the rail's length, on which most points near it lie within a few
   millimetres, is the mounting surface;
3. the handrail turns about its bar until +z points from the surface to the bar,
   S becomes the bar's height above the surface (clipped to the catalog range), and
   the origin moves onto it; the bar stays where it was seen.

A handrail whose surroundings look into open space (a quarter of the ring around
its mask or more without depth, and dark with stereo: ``ring_open_share``) is not
mounted, and no surface is sought for it: one floating beside an antenna dish took
the dish for its surface.  With nothing at all within that reach, its standoffs' far
ends are its silhouette, so S is the standoffs' reach below the bar in the refined
points (``standoff_height``).  A handrail with depth around it but no such surface
(far in front of the hull) keeps its fit, and so does every other class.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from orbitsight.catalog import get_template


@dataclass(frozen=True)
class SupportSpec:
    """How a mounted class stands on its surface (the catalog's frame)."""

    param: str
    """The parameter that is the height of the rest above the surface."""
    axis_offset_m: float
    """The seen part's axis (along x) lies at height param + this."""
    base_keypoints: tuple[str, ...] = ()
    """Keypoints on the mounting surface: with one of them fitted the height is
    measured, and ``standoff_height`` leaves it."""


SUPPORT_PARAM: dict[str, SupportSpec] = {
    "handrail": SupportSpec("S", 0.0125, ("foot_a", "foot_b"))}
"""Classes whose origin lies on their mounting surface: the handrail's bar, 25 mm
thick, has its axis 12.5 mm above the standoffs' height S; its feet are on the
surface."""


@dataclass(frozen=True)
class SupportConfig:
    """Finding the mounting surface of a fitted target."""

    inner_px: int = 3
    """The ring of pixels searched starts this far outside the detection's mask ..."""
    outer_px: int = 30
    """... and ends this far outside it."""
    max_points: int = 4000
    """Ring points kept (every n-th)."""
    lateral_m: float = 0.12
    """Reach beyond the bar's ends, and across it on the surface, metres."""
    margin_m: float = 0.01
    """Slack of the surface's distance beyond what the catalog range allows, metres."""
    inlier_m: float = 0.008
    """Largest distance of a point from the plane to count as on it, metres ..."""
    inlier_z2: float = 0.0
    """... plus this times the squared median depth of the ring's points (1/m): depth
    noise that grows with z^2, as stereo's does (``FitConfig.for_depth`` sets
    ``FitConfig.support_stereo_z2`` for stereo depth)."""
    iterations: int = 100
    """RANSAC draws of three points (a fixed seed: the same input, the same answer)."""
    min_points: int = 30
    """Fewest points on the surface."""
    band_m: float = 0.03
    """Points this close to the plane (metres) ..."""
    min_on_plane: float = 0.5
    """... must lie within ``inlier_m`` of it at least this often: else they are a
    rough or curved surface (or several), not one plane."""
    max_bar_tilt_deg: float = 10.0
    """Largest angle between the plane and the bar."""
    min_span: float = 0.5
    """The points on the plane must spread along the bar over at least this fraction
    of the standoffs' distance A (5th to 95th percentile): a surface under the whole
    rail, not a strip that another surface happens to cross."""
    min_across_z: float = 0.05
    """... and across the bar, in the plane, over at least this times their median
    depth (5th to 95th percentile; 0.05 z is about 28 px with the project's rig): a
    row of points along the rail (a hull seam, the only stereo depth on a plain
    hull) leaves the plane's turn about it free.  Measured on 399 surfaces found in
    `make eval`, map40h, map92003 and ho93102 (both depths): the 5 under 0.05 z, all
    of map92003's stereo rail, put S 15-24 mm off; of the 244 that made S better,
    none was under 0.064 z."""
    camera_side: bool = True
    """A surface that puts the camera behind it, on the side away from the rail, is not
    the rail's: f693703 frame 20, a rail seen with its surface nearly edge-on, took the
    far side for it and was placed upside down (160 degrees off)."""
    standoff_min_points: int = 15
    """Open space (``standoff_height``): fewest refined points on the standoffs below
    the bar for S to be measured from them."""
    open_share: float = 0.25
    """A target whose ring looks into open space at least this often
    (``ring_open_share``) is in open space: no surface is sought for it (a rail
    floating beside an antenna dish took the dish for its surface, ho93103) and
    ``standoff_height`` may measure it instead.  Measured: mounted rails 0-0.03 (make
    eval, ho93102, map40h, map92003, both depths), floating ones 0.42-0.61 (map60,
    ho93103)."""
    open_level: int = 8
    """With stereo depth a pixel without depth looks into open space when its
    brightest channel is at most this (0-255): the black sky, not a lit hull."""
    standoff_band_m: float = 0.03
    """A standoff's points lie within this of its axis along the bar (|x| = A/2)."""
    standoff_ring: bool = True
    """``standoff_height`` also takes the standoffs' points that lie in the ring around
    the detector's mask (within the catalog's reach of the bar): a mask cut short of the
    far ends (eroded or shifted) leaves the refined points' reach short, and S at the
    catalog's lower bound (f4097203d's floating rail, true S 0.081: 14 of its 60 RGB-D
    frames at 0.05, the refined points reaching 6.0-6.5 cm from the bar's axis and the
    ring's 9.3-9.6 cm; fused 18 % short; fortieth session).  Their reach
    (``standoff_ring_quantile`` of their distances) counts where it is the larger.
    Sensor depth only (``FitConfig.support_stereo_ring``): stereo spreads a rail's depth
    past its silhouette, into the ring."""
    standoff_ring_quantile: float = 0.5
    """The ring's reach: this quantile of its standoff points' distances from the bar's
    axis.  The ring holds a standoff's part outside the mask more sparsely than the mask
    holds the rest, and points past the feet too: over the 85 RGB-D rail estimates of the
    map runs that the ring changes (every frame of the 50 RGB-D map runs with a handrail
    screened, fortieth session), S off by 7.7 % at the median without the ring (35 over
    10 %), 3.4 % with its 0.95 quantile (15 over 10 %), 3.0 % with 0.9 (15), 3.2 % with
    0.8 (13), 3.6 % with 0.5 (4)."""
    standoff_ring_min_points: int = 5
    """Fewest such points in the ring for their reach to count."""
    standoff_quantile: float = 0.95
    """Their reach from the bar's axis: this quantile of their distances from it."""


def _ring(mask: np.ndarray, cfg: SupportConfig):
    """(window, ring): the mask's box grown by the ring's width, and (h, w) bool the
    pixels of that window ``inner_px``-``outer_px`` outside ``mask``; None if empty."""
    m8 = np.asarray(mask, np.uint8)
    if not m8.any():
        return None
    # only the mask's box grown by the ring's width: the distance transform's window
    ys, xs = np.nonzero(m8.any(axis=1))[0], np.nonzero(m8.any(axis=0))[0]
    r = cfg.outer_px + 1
    win = (slice(max(ys[0] - r, 0), min(ys[-1] + r + 1, m8.shape[0])),
           slice(max(xs[0] - r, 0), min(xs[-1] + r + 1, m8.shape[1])))
    far = cv2.distanceTransform(1 - m8[win], cv2.DIST_L2, 3)
    return win, (far > cfg.inner_px) & (far <= cfg.outer_px)


def _has_depth(points: np.ndarray) -> np.ndarray:
    return np.all(np.isfinite(points), axis=-1) & (points[..., 2] > 0)


def ring_points(mask: np.ndarray, points_cam: np.ndarray, cfg: SupportConfig = SupportConfig()
                ) -> np.ndarray:
    """(N, 3) camera-frame points with depth in a ring of pixels around ``mask`` (H, W);
    ``points_cam``: the frame's (H, W, 3) organised cloud (NaN or z <= 0 where none)."""
    return ring_support(mask, points_cam, None, "sensor", cfg)[0]


def ring_open_share(mask: np.ndarray, points_cam: np.ndarray, image: np.ndarray | None,
                    source: str, cfg: SupportConfig = SupportConfig()) -> float:
    """Share of the ring's pixels around ``mask`` that look into open space: no depth,
    and with stereo depth also dark (brightest channel of the left ``image`` at most
    ``open_level``; stereo finds no depth on a lit textureless hull either).  0 with
    stereo depth and no image; 0 for an empty mask."""
    return ring_support(mask, points_cam, image, source, cfg)[1]


def ring_support(mask: np.ndarray, points_cam: np.ndarray, image: np.ndarray | None,
                 source: str, cfg: SupportConfig = SupportConfig()) -> tuple[np.ndarray, float]:
    """``ring_points`` and ``ring_open_share`` from one pass over the ring."""
    found = _ring(mask, cfg)
    if found is None:
        return np.zeros((0, 3)), 0.0
    win, ring = found
    window = points_cam[win]
    has = _has_depth(window)
    p = window[ring & has].astype(np.float64)
    step = max(1, len(p) // cfg.max_points)
    if (source == "stereo" and image is None) or not ring.any():
        return p[::step], 0.0
    open_ = ~has
    if source == "stereo":
        img = np.asarray(image)[win]
        open_ &= (img.max(axis=2) if img.ndim == 3 else img) <= cfg.open_level
    return p[::step], float(open_[ring].mean())


def _plane(q: np.ndarray, cfg: SupportConfig, inlier_m: float
           ) -> tuple[np.ndarray, float, np.ndarray] | None:
    """(unit normal, offset d with n . p = d, inlier mask) of the dominant plane of the
    (N, 3) points (Open3D's RANSAC ``segment_plane``, seeded, inliers within
    ``inlier_m``), or None."""
    import open3d as o3d

    if len(q) < max(cfg.min_points, 3):
        return None
    o3d.utility.random.seed(0)  # RANSAC: the same points give the same plane
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(q))
    # probability 1 turns off the early stop, whose iteration count depends on which
    # thread finds a good plane first: with it, the seed alone did not make the answer
    # repeatable under load (map92003 frame 24: two planes in ten calls)
    model, idx = pcd.segment_plane(inlier_m, 3, cfg.iterations, probability=1.0)
    if len(idx) < cfg.min_points:
        return None
    n = np.asarray(model[:3], np.float64)
    norm = np.linalg.norm(n)
    n, d = n / norm, -float(model[3]) / norm  # a x + b y + c z + e = 0  ->  n . p = d
    inl = np.zeros(len(q), bool)
    inl[np.asarray(idx, np.int64)] = True
    return n, d, inl


def _within_reach(q: np.ndarray, spec: SupportSpec, params: dict[str, float],
                  bounds: tuple[float, float], cfg: SupportConfig) -> np.ndarray:
    """(N,) bool: the object-frame points ``q`` (N, 3) where the mounting surface can be
    for a height within ``bounds``: a shell about the bar's axis out to the surface for
    the largest height, across it, over the bar's length and ``lateral_m`` each side."""
    lo, hi = bounds
    radial = np.hypot(q[:, 1], q[:, 2] - (params[spec.param] + spec.axis_offset_m))
    near = lo + spec.axis_offset_m - cfg.margin_m
    far = np.hypot(hi + spec.axis_offset_m + cfg.margin_m, cfg.lateral_m)
    return ((np.abs(q[:, 0]) <= 0.5 * params.get("A", 0.0) + cfg.lateral_m)
            & (radial >= near) & (radial <= far))


def keep_seen_part(class_name: str, T_obj: np.ndarray, height: float, new_height: float
                   ) -> np.ndarray:
    """(4, 4) ``T_obj`` (object to any frame) of a mounted class with its height changed
    from ``height`` to ``new_height`` and the part seen (the bar) where it was: the
    origin moves along the object's z by the difference."""
    T = np.array(T_obj, np.float64, copy=True)
    if class_name in SUPPORT_PARAM:
        T[:3, 3] = T[:3, 3] + T[:3, 2] * (height - new_height)
    return T


def onto_support(class_name: str, T_cam_obj: np.ndarray, params: dict[str, float],
                 support: np.ndarray, cfg: SupportConfig = SupportConfig()):
    """(T_cam_obj, params, extras) of the target stood on the mounting surface found
    in ``support`` (N, 3) camera-frame points, or None when there is none (or the class
    has no mounting surface)."""
    spec = SUPPORT_PARAM.get(class_name)
    if spec is None or support is None or len(support) < cfg.min_points:
        return None
    lo, hi = get_template(class_name).param_ranges[spec.param]
    R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
    h = params[spec.param]
    axis_z = h + spec.axis_offset_m
    support = np.asarray(support, np.float64)
    inlier_m = cfg.inlier_m + cfg.inlier_z2 * float(np.median(support[:, 2])) ** 2
    q = (support - t) @ R  # object frame
    near = lo + spec.axis_offset_m - cfg.margin_m
    length = params.get("A", 0.0)
    sel = _within_reach(q, spec, params, (lo, hi), cfg)
    if sel.sum() < cfg.min_points:
        return None
    q = q[sel]
    found = _plane(q, cfg, inlier_m)
    if found is None:
        return None
    n, d, inl = found
    off = np.abs(q @ n - d)
    on_plane = inl.sum() / max(int((off <= cfg.band_m).sum()), 1)
    bar_tilt = float(np.degrees(np.arcsin(min(1.0, abs(n[0])))))
    dist = float(n @ np.array([0.0, 0.0, axis_z]) - d)  # the bar's height above the plane
    if dist < 0:  # n pointed from the bar to the surface: turn it round
        n, d, dist = -n, -d, -dist
    if cfg.camera_side and float(n @ (-t @ R) - d) <= 0:
        return None  # the camera behind the surface could not see the rail on it
    x_on = q[inl, 0]
    span = float(np.subtract(*np.percentile(x_on, [95, 5]))) if len(x_on) else 0.0
    across_dir = np.cross(n, [1.0, 0.0, 0.0])
    across_dir /= max(float(np.linalg.norm(across_dir)), 1e-12)
    across = float(np.subtract(*np.percentile(q[inl] @ across_dir, [95, 5]))) if len(x_on) else 0.0
    if (inl.sum() < cfg.min_points or on_plane < cfg.min_on_plane
            or bar_tilt > cfg.max_bar_tilt_deg
            or span < cfg.min_span * length
            or across < cfg.min_across_z * float(np.median(support[:, 2]))
            or not near <= dist <= hi + spec.axis_offset_m + cfg.margin_m):
        return None
    # +z from the surface to the bar, square to the bar
    z_new = n - n[0] * np.array([1.0, 0.0, 0.0])
    z_new /= np.linalg.norm(z_new)
    y_new = np.cross(z_new, [1.0, 0.0, 0.0])
    R_new = R @ np.column_stack([[1.0, 0.0, 0.0], y_new, z_new])
    new_h = float(np.clip(dist - spec.axis_offset_m, lo, hi))
    bar = R @ np.array([0.0, 0.0, axis_z]) + t  # the bar's centre stays
    T = np.eye(4)
    T[:3, :3] = R_new
    T[:3, 3] = bar - R_new @ np.array([0.0, 0.0, new_h + spec.axis_offset_m])
    turn = float(np.degrees(np.arctan2(-z_new[1], z_new[2])))
    return T, {**params, spec.param: new_h}, {"support_points": int(inl.sum()),
                                              "support_shift_m": float(h - new_h),
                                              "support_turn_deg": turn}


def standoff_height(class_name: str, T_cam_obj: np.ndarray, params: dict[str, float],
                    points_cam: np.ndarray, support: np.ndarray, open_share: float,
                    cfg: SupportConfig = SupportConfig()):
    """(T_cam_obj, params, extras) of a mounted target in open space with its height
    measured on its own standoffs, or None.

    Open space: at least ``cfg.open_share`` of the ring around the mask looks into it
    (``open_share``, from ``ring_open_share``) and fewer than ``min_points`` of the
    ``support`` ring's (N, 3) camera-frame points lie where the mounting surface could
    be (``onto_support``'s reach), so the standoffs' far ends are the silhouette.
    The height is then the reach of the refined ``points_cam`` (M, 3) on the
    standoffs (within ``standoff_band_m`` of |x| = A/2, outside the bar) from the
    bar's axis, less the axis offset, clipped to the catalog range; with
    ``cfg.standoff_ring`` the ring's points on the standoffs within the catalog's reach
    give the reach where theirs is the larger.  The bar stays where it was seen and the
    turn about it is kept."""
    spec = SUPPORT_PARAM.get(class_name)
    if (spec is None or support is None or points_cam is None or "A" not in params
            or not open_share >= cfg.open_share):
        return None
    lo, hi = get_template(class_name).param_ranges[spec.param]
    R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
    ring = (np.asarray(support, np.float64).reshape(-1, 3) - t) @ R
    if _within_reach(ring, spec, params, (lo, hi), cfg).sum() >= cfg.min_points:
        return None  # depth where the surface could be: not open space
    h = params[spec.param]
    axis_z = h + spec.axis_offset_m

    def on_standoffs(q):  # distances from the bar's axis of the points on the standoffs
        radial = np.hypot(q[:, 1], q[:, 2] - axis_z)
        # below the bar: farther from its axis than the bar is wide
        return radial[(np.abs(np.abs(q[:, 0]) - 0.5 * params["A"]) <= cfg.standoff_band_m)
                      & (radial > 2 * spec.axis_offset_m)]

    radial = on_standoffs((np.asarray(points_cam, np.float64).reshape(-1, 3) - t) @ R)
    if len(radial) < cfg.standoff_min_points:
        return None
    reach = float(np.quantile(radial, cfg.standoff_quantile))
    count = len(radial)
    if cfg.standoff_ring:  # the standoffs' ends outside a mask cut short of them
        ends = on_standoffs(ring[np.all(np.isfinite(ring), axis=1)])
        ends = ends[ends <= hi + spec.axis_offset_m + cfg.margin_m]
        if len(ends) >= cfg.standoff_ring_min_points:
            reach = max(reach, float(np.quantile(ends, cfg.standoff_ring_quantile)))
            count += len(ends)
    new_h = float(np.clip(reach - spec.axis_offset_m, lo, hi))
    T = keep_seen_part(class_name, T_cam_obj, h, new_h)  # the bar's centre stays
    return T, {**params, spec.param: new_h}, {"standoff_points": count,
                                              "standoff_shift_m": float(h - new_h)}
