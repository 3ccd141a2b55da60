"""Antenna dishes with little depth on their face: the boresight and the size from the rim.

Stereo finds little depth on a dish's face, a flat disc of white paint or gold foil
(no texture, or a mirror), and a cloud-only fit to the depth there is (the mount, the
boom) does not fix the boresight (``FitConfig.cloud_min_depth_share``).  The rim, a
circle of diameter D, is the outline of the dish's mask, an ellipse in the image, and
the image of a circle fixes the circle's plane (two ways) and its centre up to scale.
So the dish is measured from its outline (docs/fitting.md section 11):

1. the outline: the mask's contour, less the pixels on the image border or next to a
   nearer surface (``fit.plate.occluders``);
2. the ellipse: RANSAC over the outline (the boom, feed and mount stick out of it),
   then least squares on its inliers, which must cover enough of it;
3. the circle: the two planes that cut the cone of rays through the ellipse in a
   circle, each with the circle's centre at unit radius (``circle_poses``);
4. the dish: each plane's normal, towards or away from the camera, is a boresight:
   four placements, each scaled (D) to the depth there is (the refined points and
   the keypoints with depth), its boom length F from the feed keypoint, and scored on
   that depth and on the keypoints seen in 2-D (the feed on the boresight's side,
   the mount behind).  The best must beat the others by a margin, or, where it does
   not, the depth decides between those within it: the one whose surface, rendered,
   lies nearest the depth the camera measures (a dish turned 180 degrees about its
   rim fits its points as well, but not what the camera sees).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from orbitsight.camera import normalized_coords
from orbitsight.catalog import get_template
from orbitsight.fit.bar import along_line
from orbitsight.fit.fastsdf import parametric_sdf
from orbitsight.fit.plate import occluders, on_border
from orbitsight.fit.size import keypoint_basis
from orbitsight.fit.visibility import view_shares


@dataclass(frozen=True)
class RimConfig:
    """The outline fit of a dish (``measure_rim``, ``place_rim``)."""

    classes: tuple[str, ...] = ("antenna_dish",)
    """Classes placed from their rim when a cloud-only fit lacks depth on their face."""
    border_px: int = 10
    """Outline pixels this close to the image border are the edge of the view."""
    occluder_px: int = 6
    """Outline pixels this close to a surface nearer than the object ..."""
    occluder_m: float = 0.05
    """... by this much (than its nearest points, ``near_quantile``) are an occluder's."""
    near_quantile: float = 0.05
    """The object's depth an occluder must be nearer than: this quantile of its points."""
    max_outline: int = 600
    """Outline pixels RANSAC draws from, at most (every k-th)."""
    iterations: int = 400
    """RANSAC draws of 5 outline pixels."""
    inlier_px: float = 2.0
    """An outline pixel this close to the ellipse is on the rim."""
    min_inliers: int = 40
    """Fewest outline pixels on the rim."""
    min_coverage: float = 0.35
    """Smallest share of the ellipse (36 sectors of its parametric angle) with inliers.
    Measured on every 4th frame of the 24 map runs with a dish, stereo dishes with too
    little depth for a cloud-only fit (docs/fitting.md section 11): the 4 rims seen on
    22-31 % were placed 3-81 degrees and 35-490 mm off (f693701's dish, hidden but for its
    boom and a sliver), the 38 seen on 39-94 % within 5 degrees and 57 mm."""
    min_axis_ratio: float = 0.15
    """Smallest minor / major axis: a rim seen nearly edge-on fixes no plane."""
    seed: int = 0
    """RANSAC's random generator."""
    cap_m: float = 0.03
    """A point's or keypoint's distance counts up to this in the scores, metres."""
    keypoint_weight: float = 1.0
    """Weight of the mean keypoint term against the mean point term."""
    scale_steps: int = 24
    """D is searched on this many values over its catalog range (+- size_tolerance), then
    once more around the best."""
    size_tolerance: float = 0.1
    """A dish scaled beyond its catalog range by more than this fraction is refused."""
    decisive_m: float = 0.004
    """The best boresight's score must be lower than that of every other more than
    ``alternative_deg`` from it by this much, metres."""
    alternative_deg: float = 10.0
    """Boresights closer than this are the same placement."""
    view_decisive_m: float = 0.002
    """Where the scores do not decide (``decisive_m``) and the frame's depth is given,
    the placements within ``decisive_m`` of the best are rendered against the depth
    (``fit.visibility.view_shares``, its ``gap``), and the one whose surface lies
    nearest the depth is taken if it beats every other more than ``alternative_deg``
    from it by this much, metres.  The score cannot tell a dish's face from its back:
    the face is the flat base of a cone, and a point on it is on the surface either
    way, but a dish turned about its rim puts its apex, 0.15 D deep, where the camera
    sees the face (f1294302's dish, scores 6-9 mm both ways).  Measured on every 4th
    frame of the 32 map runs with a dish (docs/fitting.md section 11)."""
    max_points: int = 400
    """Refined points the scores use, at most (every k-th)."""
    feed_slack_m: float = 0.05
    """A boresight is no placement where the feed keypoint puts the boom's length F
    (with depth, or its ray's nearest point on the axis) more than this outside the
    catalog range, metres; for a ray, this over the sine of its angle to the axis.  A
    boresight turned about the rim puts the feed behind the dish: F -0.31 to -0.40 m on
    f3096201's dish 1, which the scores chose so in 4 of its 13 stereo frames, and the map
    fused it 122 mm off (docs/fitting.md section 11)."""


class Rim(NamedTuple):
    """A dish's rim as seen: the ellipse and the circles it can be the image of."""

    circles: list[tuple[np.ndarray, np.ndarray]]
    """(unit normal towards the camera (3,), centre of the circle at radius 1 (3,)),
    left camera frame: ``circle_poses``."""
    inliers: int
    """Outline pixels on the ellipse."""
    coverage: float
    """Share of the ellipse with inliers."""
    axis_ratio: float
    """Minor over major axis."""


class RimPlacement(NamedTuple):
    """The template's frame on a rim."""

    R: np.ndarray
    """(3, 3) template frame to camera."""
    t: np.ndarray
    """(3,) template origin (the dish vertex), camera frame."""
    params: dict[str, float]
    unmeasured: tuple[str, ...]
    """'F' when no feed keypoint measured the boom."""
    score: float
    """The placement's score (``place_rim``), metres."""
    margin: float
    """The next other boresight's score minus this one's (inf when there is none;
    negative when the view chose a placement the score did not)."""
    view_margin: float = float("nan")
    """When the view decided (``RimConfig.view_decisive_m``): the next other boresight's
    gap to the depth minus this one's, metres; NaN when the scores decided."""


def ellipse_conic(box) -> np.ndarray:
    """(3, 3) conic Q (x^T Q x = 0, x = (u, v, 1)) of an OpenCV RotatedRect
    ((cx, cy), (w, h), angle in degrees)."""
    (cx, cy), (w, h), ang = box
    th = np.radians(ang)
    Rm = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    E = Rm @ np.diag([4.0 / w**2, 4.0 / h**2]) @ Rm.T
    c = np.array([cx, cy])
    Q = np.empty((3, 3))
    Q[:2, :2] = E
    Q[:2, 2] = Q[2, :2] = -E @ c
    Q[2, 2] = c @ E @ c - 1.0
    return Q


def _in_ellipse_axes(box, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (M, 2) points' coordinates along the axes of the ellipse ``box``, from its centre."""
    (cx, cy), _, ang = box
    th = np.radians(ang)
    d = pts - (cx, cy)
    return (d[:, 0] * np.cos(th) + d[:, 1] * np.sin(th),
            -d[:, 0] * np.sin(th) + d[:, 1] * np.cos(th))


def ellipse_distance(box, pts: np.ndarray) -> np.ndarray:
    """(M,) distance of the (M, 2) points to the ellipse ``box`` along the ray from its
    centre (close to the true distance for the near points RANSAC counts)."""
    w, h = box[1]
    q1, q2 = _in_ellipse_axes(box, pts)
    k = np.sqrt((2 * q1 / w) ** 2 + (2 * q2 / h) ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.hypot(q1, q2) * np.abs(1.0 - 1.0 / k)
    return np.where(np.isfinite(out), out, np.inf)


def _sector_share(box, pts: np.ndarray, sectors: int = 36) -> float:
    w, h = box[1]
    q1, q2 = _in_ellipse_axes(box, pts)
    phi = np.arctan2(q2 / h, q1 / w)
    bins = np.floor((phi + np.pi) / (2 * np.pi) * sectors).astype(int) % sectors
    return len(np.unique(bins)) / sectors


def fit_ellipse(pts: np.ndarray, cfg: RimConfig = RimConfig()):
    """(RotatedRect, (M,) inlier mask) of the (M, 2) points' RANSAC ellipse, or None."""
    pts = np.asarray(pts, np.float64)
    if len(pts) < max(cfg.min_inliers, 5):
        return None
    rng = np.random.default_rng(cfg.seed)
    best, best_n = None, 0
    span = float(np.ptp(pts, axis=0).max())
    for _ in range(cfg.iterations):
        sample = pts[rng.choice(len(pts), 5, replace=False)].astype(np.float32)
        try:
            box = cv2.fitEllipseDirect(sample)
        except cv2.error:
            continue
        (w, h) = box[1]
        if not (np.isfinite(w) and np.isfinite(h)) or min(w, h) <= 1.0 or max(w, h) > 4 * span:
            continue
        n = int((ellipse_distance(box, pts) <= cfg.inlier_px).sum())
        if n > best_n:
            best, best_n = box, n
    if best is None:
        return None
    for _ in range(2):  # least squares on the inliers, and their set again
        inl = ellipse_distance(best, pts) <= cfg.inlier_px
        if inl.sum() < 5:
            return None
        best = cv2.fitEllipseDirect(pts[inl].astype(np.float32))
    return best, ellipse_distance(best, pts) <= cfg.inlier_px


def _frame(b: np.ndarray) -> np.ndarray:
    """(3, 3) a right-handed frame whose third axis is the unit vector ``b``."""
    x = np.cross(b, [1.0, 0.0, 0.0] if abs(b[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(b, x), b])


def circle_poses(Q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The circles whose image is the conic ``Q`` (3, 3) in normalised coordinates: two
    (unit normal towards the camera (3,), centre at radius 1 (3,)), or [] when Q is not
    the image of a circle in front of the camera."""
    Q = 0.5 * (np.asarray(Q, np.float64) + np.asarray(Q, np.float64).T)
    if np.linalg.det(Q[:2, :2]) <= 0:  # a parabola or a hyperbola: no whole circle ahead
        return []
    w, V = np.linalg.eigh(Q / np.abs(Q).max())
    if (w > 0).sum() == 1:
        w = -w
    if (w > 0).sum() != 2 or (w < 0).sum() != 1:
        return []
    order = np.argsort(-w)  # l1 >= l2 > 0 > l3
    (l1, l2, l3), V = w[order], V[:, order]
    Qn = V @ np.diag([l1, l2, l3]) @ V.T
    a, c = np.sqrt((l1 - l2) / (l1 - l3)), np.sqrt((l2 - l3) / (l1 - l3))
    out = []
    for sign in (1.0, -1.0):
        n = V @ np.array([sign * a, 0.0, c])
        # the plane n.P = 1 cuts the cone in a circle: its centre and radius there
        B = _frame(n)  # two axes in the plane, then n
        M = B.T @ Qn @ B
        lam = 0.5 * (M[0, 0] + M[1, 1])
        p0 = -np.linalg.solve(M[:2, :2], M[:2, 2])
        r2 = -(M[2, 2] + M[:2, 2] @ p0) / lam
        if not (np.isfinite(r2) and r2 > 0):
            continue
        centre = B @ np.array([p0[0], p0[1], 1.0])
        if centre[2] < 0:  # the section behind the camera: the one in front is its mirror
            centre = -centre
        centre = centre / np.sqrt(r2)
        out.append((-n if n @ centre > 0 else n, centre))
    return out


def measure_rim(mask: np.ndarray, points: np.ndarray, K: np.ndarray, dist: np.ndarray,
                depth: np.ndarray | None = None, cfg: RimConfig = RimConfig()) -> Rim | str:
    """The rim of a dish seen in the (H, W) bool ``mask``, its (N, 3) camera-frame
    refined ``points`` and the frame's ``depth`` (H, W) metres (for its occluders): a
    Rim, or why there is none."""
    mask = np.asarray(mask, bool)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    if not contours:
        return "empty mask"
    uv = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    z_near = float(np.quantile(pts[:, 2], cfg.near_quantile)) if len(pts) else np.inf
    hidden = occluders(mask, depth, lambda q: np.full(len(q), z_near), cfg.occluder_px,
                       cfg.occluder_m)
    ui = uv.astype(int)
    own = ~on_border(uv, mask.shape, cfg.border_px) & ~hidden[ui[:, 1], ui[:, 0]]
    uv = uv[own][:: -(-int(own.sum()) // cfg.max_outline) or 1]
    f = float(np.mean(np.diag(K)[:2]))
    xy = f * normalized_coords(K, dist, uv)  # undistorted, in pixel units
    fit = fit_ellipse(xy, cfg)
    if fit is None:
        return f"no ellipse in the outline ({len(xy)} pixels of it seen)"
    box, inl = fit
    ratio = float(min(box[1]) / max(box[1]))
    coverage = _sector_share(box, xy[inl])
    if inl.sum() < cfg.min_inliers:
        return f"the rim shows on {int(inl.sum())} outline pixels (< {cfg.min_inliers})"
    if coverage < cfg.min_coverage:
        return (f"the rim's ellipse is seen on {100 * coverage:.0f} % of its length "
                f"(< {100 * cfg.min_coverage:.0f} %)")
    if ratio < cfg.min_axis_ratio:
        return f"the rim is seen edge-on (axis ratio {ratio:.2f} < {cfg.min_axis_ratio})"
    S = np.diag([f, f, 1.0])
    circles = circle_poses(S @ ellipse_conic(box) @ S)
    if not circles:
        return "the outline's ellipse is not the image of a circle"
    return Rim(circles, int(inl.sum()), coverage, ratio)


def _ray_gap(rays: np.ndarray, X: np.ndarray) -> np.ndarray:
    return np.linalg.norm(X - np.sum(X * rays, axis=1)[:, None] * rays, axis=1)


def rim_candidates(class_name: str, rim: Rim, points: np.ndarray, kp_cam: np.ndarray,
                   kp_valid: np.ndarray, kp_rays: np.ndarray, kp_seen: np.ndarray,
                   cfg: RimConfig = RimConfig(), lod: int = 1) -> list[tuple]:
    """Every boresight ``rim`` allows (each circle's normal, towards the camera and
    away), scaled to the (N, 3) camera-frame refined ``points`` and the keypoints with
    depth (``kp_cam`` (k, 3), ``kp_valid`` (k,)), and scored on those and on the
    keypoints seen in 2-D only (``kp_rays`` (k, 3) unit rays, ``kp_seen`` (k,)): a list
    of (score, boresight (3,), (R, t, params, F measured)), best first, without the
    boresights on which the feed keypoint puts F outside its range
    (``RimConfig.feed_slack_m``)."""
    tpl = get_template(class_name)
    names = list(tpl.param_names)
    sdf = parametric_sdf(class_name, lod)
    k_off, k_slope = keypoint_basis(class_name)  # affine: D may leave its range here
    (d_lo, d_hi), (f_lo, f_hi) = tpl.param_ranges["D"], tpl.param_ranges["F"]
    f_mid = 0.5 * (f_lo + f_hi)
    kn = list(tpl.keypoint_names)
    feed = kn.index("feed_tip")
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    pts = pts[:: -(-len(pts) // cfg.max_points) or 1]
    kp_valid = np.asarray(kp_valid, bool)
    rays = np.where(np.asarray(kp_seen, bool)[:, None], kp_rays, np.nan)
    seen = np.all(np.isfinite(rays), axis=1) & ~kp_valid
    tol = cfg.size_tolerance
    grid = np.linspace(d_lo * (1 - tol), d_hi * (1 + tol), cfg.scale_steps)
    step = grid[1] - grid[0]

    def placed(b, R, c1, D):
        t = 0.5 * D * c1 - 0.15 * D * b  # the circle at unit radius, scaled to the rim's
        F, measured = f_mid, False
        if kp_valid[feed]:
            F, measured = float((kp_cam[feed] - t) @ b) - 0.06, True
        elif seen[feed]:
            along = float(along_line(rays[feed:feed + 1], t, b)[0][0])
            if np.isfinite(along):  # the ray's nearest point on the axis
                F, measured = along - 0.06, True
        return R, t, {"D": float(D), "F": float(np.clip(F, f_lo, f_hi))}, measured, F

    def feed_fits(b, F_seen):
        """Whether the feed keypoint's own F lies within the catalog range, widened by
        ``feed_slack_m`` over the sine of the feed ray's angle to the axis (a ray
        nearly along the axis fixes F poorly)."""
        if kp_valid[feed]:
            slack = cfg.feed_slack_m
        else:
            sin = float(np.linalg.norm(np.cross(rays[feed], b)))
            slack = cfg.feed_slack_m / max(sin, 1e-3)
        return f_lo - slack <= F_seen <= f_hi + slack

    def score(R, t, p):
        x = np.array([p[n] for n in names])
        d = np.abs(sdf.sdf(x, (pts - t) @ R)) if len(pts) else np.zeros(0)
        cost = float(np.mean(np.minimum(d, cfg.cap_m))) if len(d) else 0.0
        model = (k_off + np.tensordot(x, k_slope, axes=1)) @ R.T + t
        gaps = list(np.linalg.norm(model[kp_valid] - kp_cam[kp_valid], axis=1))
        if seen.any():
            gaps += list(_ray_gap(rays[seen], model[seen]))
        if gaps:
            cost += cfg.keypoint_weight * float(np.mean(np.minimum(gaps, cfg.cap_m)))
        return cost

    def at(D, b, R, c1):
        R, t, p, measured, F_seen = placed(b, R, c1, D)
        return score(R, t, p), (R, t, p, measured), F_seen

    results = []
    for n, c1 in rim.circles:
        for b in (n, -n):  # the face towards the camera, or its back
            R = _frame(b)
            costs = [at(D, b, R, c1)[0] for D in grid]
            D0 = grid[int(np.argmin(costs))]
            fine = np.linspace(D0 - step, D0 + step, 9)
            best = min((at(D, b, R, c1) for D in fine), key=lambda r: r[0])
            if best[1][3] and not feed_fits(b, best[2]):
                continue  # the feed keypoint puts the boom where this boresight has none
            results.append((best[0], b, best[1]))
    results.sort(key=lambda r: r[0])
    return results


def _apart(b1: np.ndarray, b2: np.ndarray, cfg: RimConfig) -> bool:
    return bool(np.degrees(np.arccos(np.clip(b1 @ b2, -1, 1))) > cfg.alternative_deg)


def _by_view(class_name: str, tied: list[tuple], view, cfg: RimConfig,
             lod: int) -> tuple[tuple, float] | str:
    """Of the ``tied`` ``rim_candidates``, the one whose camera-facing surface lies
    nearest the frame's depth (``view``: depth, K, dist), and its margin; or why none."""
    lo, hi = get_template(class_name).param_ranges["D"]
    gaps = []
    for r in tied:
        R, t, p, _ = r[2]
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        q = {"D": float(np.clip(p["D"], lo, hi)), "F": p["F"]}
        gaps.append(view_shares(class_name, q, T, *view, lod=lod).gap)
    order = [i for i in np.argsort(gaps) if np.isfinite(gaps[i])]
    if not order:
        return "none of them is seen where there is depth"
    best = tied[order[0]]
    rest = [gaps[i] for i in order[1:] if _apart(tied[i][1], best[1], cfg)]
    margin = min(rest) - gaps[order[0]] if rest else float("inf")
    if margin < cfg.view_decisive_m:
        return (f"nor does the depth (gaps {1000 * gaps[order[0]]:.1f} and "
                f"{1000 * min(rest):.1f} mm, decisive {1000 * cfg.view_decisive_m:.1f} mm)")
    return best, margin


def place_rim(class_name: str, rim: Rim, points: np.ndarray, kp_cam: np.ndarray,
              kp_valid: np.ndarray, kp_rays: np.ndarray, kp_seen: np.ndarray,
              cfg: RimConfig = RimConfig(), lod: int = 1, view=None) -> RimPlacement | str:
    """The dish on its rim: the best of ``rim_candidates`` (same arguments), which must
    beat every other boresight by ``RimConfig.decisive_m``, or, where it does not and
    ``view`` (the frame's depth (H, W), K, dist) is given, the one of those within that
    margin that lies nearest the depth (``RimConfig.view_decisive_m``); or why it cannot
    be placed."""
    tpl = get_template(class_name)
    (d_lo, d_hi) = tpl.param_ranges["D"]
    tol = cfg.size_tolerance
    results = rim_candidates(class_name, rim, points, kp_cam, kp_valid, kp_rays, kp_seen,
                             cfg, lod)
    if not results:
        return "no placement on the rim (none puts the feed keypoint on its boom's range)"
    cost, b, _ = results[0]
    others = [c for c, bo, _ in results[1:] if _apart(bo, b, cfg)]
    margin = min(others) - cost if others else float("inf")
    chosen, view_margin = results[0], float("nan")
    if margin < cfg.decisive_m:
        why = (f"two boresights fit about as well (scores {1000 * cost:.1f} and "
               f"{1000 * min(others):.1f} mm, decisive {1000 * cfg.decisive_m:.1f} mm)")
        if view is None:
            return why
        tied = [results[0]] + [r for r in results[1:]
                               if _apart(r[1], b, cfg) and r[0] - cost < cfg.decisive_m]
        picked = _by_view(class_name, tied, view, cfg, lod)
        if isinstance(picked, str):
            return f"{why}, {picked}"
        chosen, view_margin = picked
        cost, b, _ = chosen
        others = [c for c, bo, _ in results if _apart(bo, b, cfg)]
        margin = min(others) - cost if others else float("inf")
    R, t, p, measured = chosen[2]
    D = p["D"]
    if D < d_lo * (1 - tol) + 1e-9 or D > d_hi * (1 + tol) - 1e-9:
        return f"the rim makes D {D:.2f} m, out of its range [{d_lo}, {d_hi}]"
    p = {"D": float(np.clip(D, d_lo, d_hi)), "F": p["F"]}
    return RimPlacement(R, t, p, () if measured else ("F",), cost, margin, view_margin)
