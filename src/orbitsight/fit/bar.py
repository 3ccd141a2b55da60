"""Handrails seen with fewer than 2 keypoints: the bar from the cloud, its ends from the
outline.

A handrail near the camera is cut by the image border or hidden in part, and then
shows one keypoint or none (f893903d's rail, cut by the top border, shows its foot_b
alone in every frame).  The cloud fixes the bar's line but not where along it the rail
lies, nor its length A: a cloud-only fit placed such rails 36 mm off at the median and
41 of 125 more than 5 cm off (docs/fitting.md section 10).  Here the rail is measured
where it is seen, as a panel is (``fit.plate``):

1. the bar's axis: a robust 3-D line through the refined cloud (OpenCV's ``fitLine``,
   Huber, then least squares on the points near it), moved away from the camera by the
   bar's half thickness;
2. its ends: the extent along the axis of the points near it (the bar's, not the
   standoffs': in the image a standoff can run on where the bar ends).  An end whose
   outline (the mask's contour around the end's projection) lies on the image border,
   or next to a surface nearer than the bar, is the edge of the view or of an occluder
   there: the rail goes on (*open*), and the extent seen is a lower bound; otherwise it
   is the bar's own end (*closed*);
3. the keypoints seen (with depth, or as rays) put their end of the bar, or its centre
   (the grip), on the line: a keypoint near an open end closes it; the two ways round
   the bar are the two labellings of the symmetric rail, and the one the keypoints fit
   best is kept;
4. the turn about the bar and the standoff height S come from the mounting surface
   around the rail (``fit.support.onto_support``); in open space, or where no surface
   is found, from a foot seen with depth (``foot_turn``); without either the rail is
   skipped.

An open end leaves A unmeasured (``ObjectEstimate.extra['unmeasured']``) and is listed
in ``extra['open_sides']`` ('-x', '+x'), so that the map keeps the seen end where it
was seen (``fit.sides``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np
from scipy.spatial import cKDTree

from orbitsight.camera import normalized_coords, project
from orbitsight.catalog import get_template
from orbitsight.fit.plate import occluders, on_border, plane_crossings
from orbitsight.fit.sides import SIDE_PARAMS, lower_bounds
from orbitsight.fit.support import SUPPORT_PARAM


@dataclass(frozen=True)
class BarConfig:
    """The outline fit of a handrail's bar (``measure_bar``, ``place_bar``)."""

    classes: tuple[str, ...] = ("handrail",)
    """Classes placed from their bar when fewer than 2 keypoints are seen."""
    min_points: int = 30
    """Fewest refined points for a line."""
    max_points: int = 5000
    """Points the line is fitted to (every k-th)."""
    huber_m: float = 0.01
    """Huber scale of the first line fit: a standoff's points, up to 10 cm off the bar,
    weigh little."""
    near_line_m: float = 0.02
    """The second, least-squares, fit keeps the points this close to the first line, and
    they are the bar's points, whose extent along it is the bar's seen."""
    max_along_cos: float = 0.9
    """Largest cosine between the bar and the ray to it: a bar seen nearly end-on
    carries each pixel's error far along itself."""
    border_px: int = 10
    """Outline pixels this close to the image border are the edge of the view."""
    occluder_px: int = 6
    """Outline pixels this close to a surface nearer than the bar ..."""
    occluder_m: float = 0.03
    """... by this much are the edge of an occluder."""
    own_reach_m: float = 0.03
    """A nearer surface within this of the refined points is the rail's own (a standoff
    towards the camera, spread past the mask by stereo), not an occluder."""
    end_quantile: float = 0.01
    """The bar's ends seen: this quantile of its points along it, and one less it."""
    end_reach_m: float = 0.03
    """Outline pixels within this of an end's face seen (and ``end_slack_px`` more) are
    the end's outline ..."""
    end_slack_px: float = 4.0
    """... pixels: a mask is dilated or eroded by a few."""
    min_end_points: int = 3
    """An end is closed when at least this many outline points lie on it ..."""
    min_own_share: float = 0.9
    """... and this share of them is the rail's own edge."""
    min_beyond_depth: float = 0.5
    """A mounted rail's end is closed only where at least this share of the pixels just
    beyond it has depth."""
    min_seen_m: float = 0.1
    """A bar seen over less than this is too little of the rail to place."""
    keypoint_max_m: float = 0.05
    """A keypoint farther than this along the bar from where the ends put it rules that
    way round out."""
    size_tolerance: float = 0.1
    """A bar longer than the catalog's longest (shorter than its shortest, both ends
    seen) by more than this fraction is not a catalog handrail."""


class Bar(NamedTuple):
    """A bar's axis and its extent as seen, left camera frame."""

    point: np.ndarray
    """(3,) a point of the axis."""
    axis: np.ndarray
    """(3,) unit direction of the axis."""
    toward: np.ndarray
    """(3,) unit direction square to the axis, towards the camera."""
    lo: float
    """Extent seen along ``axis`` from ``point``: the low end ..."""
    hi: float
    """... and the high end, metres (the bar's outer ends)."""
    closed: np.ndarray
    """(2,) bool, [low, high]: the bar's own end is seen there."""


class BarPlacement(NamedTuple):
    """The template's x axis and centre on a bar, and its length."""

    x: np.ndarray
    """(3,) the template's +x, camera frame."""
    centre: np.ndarray
    """(3,) the bar's centre on its axis, camera frame."""
    params: dict[str, float]
    """The length parameter (A) along the bar."""
    open_sides: tuple[str, ...]
    unmeasured: tuple[str, ...]


def _unit_rays(uv: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    xy = normalized_coords(K, dist, np.asarray(uv, np.float64).reshape(-1, 2))
    r = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def along_line(rays: np.ndarray, point: np.ndarray, axis: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """((M,) s, (M,) gap): for each of the (M, 3) unit camera rays, the parameter s of
    the point ``point + s axis`` of a line nearest to it, and their distance; NaN for a
    ray parallel to the line."""
    b = rays @ axis
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (b * (rays @ point) - axis @ point) / (1.0 - b**2)
    s[~np.isfinite(s)] = np.nan
    on_line = point + s[:, None] * axis
    gap = np.linalg.norm(on_line - np.sum(on_line * rays, axis=1)[:, None] * rays, axis=1)
    return s, gap


def fit_axis(points: np.ndarray, cfg: BarConfig = BarConfig()) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit direction) of the (N, 3) points' robust line."""
    pts = np.asarray(points, np.float64)[:: -(-len(points) // cfg.max_points)]
    line = cv2.fitLine(pts.astype(np.float32), cv2.DIST_HUBER, cfg.huber_m, 1e-4, 1e-3)
    u, p = line.ravel()[:3].astype(np.float64), line.ravel()[3:].astype(np.float64)
    rel = pts - p
    near = np.linalg.norm(rel - np.outer(rel @ u, u), axis=1) <= cfg.near_line_m
    if near.sum() >= 2:
        p = pts[near].mean(axis=0)
        u = np.linalg.svd(pts[near] - p, full_matrices=False)[2][0]
    return p, u / np.linalg.norm(u)


def measure_bar(class_name: str, mask: np.ndarray, points: np.ndarray, K: np.ndarray,
                dist: np.ndarray, depth: np.ndarray | None = None,
                cfg: BarConfig = BarConfig(), own_mask: np.ndarray | None = None,
                mounted: bool = False) -> Bar | str:
    """The bar's axis from the (N, 3) camera-frame refined ``points`` and its ends from
    the (H, W) ``mask``'s outline; ``depth`` (H, W) z of the frame (NaN or 0 where
    invalid) tells occluders' edges from the bar's, outside ``own_mask`` (the
    detection's mask, which can hold standoffs the refined mask left out, nearer than
    the bar).  A ``mounted`` rail's end is its own only where the surface beyond it has
    depth: a dark occluder has none (map40h frame 24: a rail's end hidden behind a
    black box was taken for its end, A 30 % short).  A string says why not."""
    mask = np.asarray(mask, bool)
    own_mask = mask if own_mask is None else np.asarray(own_mask, bool)
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) < cfg.min_points:
        return f"too few points for its bar ({len(points)} < {cfg.min_points})"
    p, u = fit_axis(points, cfg)
    v = p / np.linalg.norm(p)
    if abs(u @ v) > cfg.max_along_cos:
        return f"its bar is seen end-on ({np.degrees(np.arccos(abs(u @ v))):.0f} degrees)"
    toward = -(v - (v @ u) * u)
    toward /= np.linalg.norm(toward)
    point = p - SUPPORT_PARAM[class_name].axis_offset_m * toward  # seen face -> axis
    rel = points - p  # from the fitted line, which runs through the face seen
    along = rel @ u
    on_bar = np.linalg.norm(rel - np.outer(along, u), axis=1) <= cfg.near_line_m
    if on_bar.sum() < cfg.min_points:
        return f"too few points on its bar ({int(on_bar.sum())} < {cfg.min_points})"
    lo, hi = np.quantile(along[on_bar], [cfg.end_quantile, 1 - cfg.end_quantile])
    if hi - lo < cfg.min_seen_m:
        return f"too little of its bar is seen ({100 * (hi - lo):.0f} cm)"
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    if not contours:
        return "its outline is empty"
    c = np.concatenate([x.reshape(-1, 2) for x in contours])

    def z_at(uv):  # the depth of the plane through the axis that faces the camera
        return plane_crossings(_unit_rays(uv, K, dist), point, toward)[:, 2]

    tree = cKDTree(points[:: -(-len(points) // cfg.max_points)])

    def others(uv, z):  # not the rail's own standoffs, which stereo spreads past its mask
        r = _unit_rays(uv, K, dist)
        return tree.query(r * (z / r[:, 2])[:, None])[0] > cfg.own_reach_m

    blocked = occluders(mask | own_mask, depth, z_at, cfg.occluder_px, cfg.occluder_m,
                        others)
    own = ~on_border(c, mask.shape, cfg.border_px) & ~blocked[c[:, 1], c[:, 0]]
    # an end is the bar's own where the outline around the end's face seen is
    ends = point + np.outer([lo, hi], u) + SUPPORT_PARAM[class_name].axis_offset_m * toward
    px = project(K, dist, ends)
    radius = K[0, 0] * cfg.end_reach_m / ends[:, 2] + cfg.end_slack_px
    closed = np.zeros(2, bool)
    inside = mask | own_mask
    for k in range(2):
        on = np.linalg.norm(c - px[k], axis=1) <= radius[k]
        closed[k] = (on.sum() >= cfg.min_end_points
                     and own[on].mean() >= cfg.min_own_share)
        if closed[k] and mounted:  # what lies beyond the end must be seen: the surface
            closed[k] = _beyond_seen(inside, depth, px[k], radius[k] + cfg.occluder_px,
                                     cfg.min_beyond_depth)
    return Bar(point, u, toward, float(lo), float(hi), closed)


def _beyond_seen(inside: np.ndarray, depth: np.ndarray | None, centre: np.ndarray,
                 radius: float, share: float) -> bool:
    """Whether at least ``share`` of the pixels outside ``inside`` within ``radius`` of
    ``centre`` (x, y) have depth."""
    if depth is None or not np.all(np.isfinite(centre)):
        return False
    h, w = inside.shape
    x0, y0 = (max(int(v - radius), 0) for v in centre)
    x1, y1 = min(int(centre[0] + radius) + 1, w), min(int(centre[1] + radius) + 1, h)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    near = ~inside[y0:y1, x0:x1] & (np.hypot(xx - centre[0], yy - centre[1]) <= radius)
    z = depth[y0:y1, x0:x1][near]
    return bool(near.any()) and float(np.mean(np.isfinite(z) & (z > 0))) >= share


@lru_cache(maxsize=8)
def _layout(class_name: str) -> tuple[np.ndarray, float]:
    """(k,) how each keypoint's x moves with half the length parameter (-1, 0 or 1: at
    an end or the centre), and how far the lod-1 model reaches past the end keypoints."""
    tpl = get_template(class_name)
    name = SIDE_PARAMS[class_name]["x"]
    p = tpl.default_params()
    base = tpl.keypoints_at(p)[:, 0]
    q = dict(p)
    q[name] += 0.1
    slope = (tpl.keypoints_at(q)[:, 0] - base) / 0.05
    over = float(tpl.instantiate(p, 1).bounds[1, 0]) - p[name] / 2
    return slope, over


def place_bar(class_name: str, bar: Bar, kp_s: np.ndarray, cfg: BarConfig = BarConfig()
              ) -> BarPlacement | str:
    """The template's x axis, centre and length on ``bar``: ``kp_s`` (k,) is where along
    the bar's axis each keypoint seen lies (NaN for the others).  A string says why not."""
    tpl = get_template(class_name)
    name = SIDE_PARAMS[class_name]["x"]
    lo_a, hi_a = tpl.param_ranges[name]
    slope, over = _layout(class_name)
    kp_s = np.asarray(kp_s, np.float64)
    seen = np.isfinite(kp_s)
    if not seen.any() and not bar.closed.any():
        return "no keypoint seen and neither end of its bar"
    scored = []
    for sign in (1.0, -1.0):
        ends = np.sort([sign * bar.lo, sign * bar.hi])
        shut = bar.closed[::-1].copy() if sign < 0 else bar.closed.copy()
        cost = _keypoint_cost(sign * kp_s[seen], slope[seen], over, ends, shut, cfg)
        scored.append((cost[0], sign, cost[1], cost[2]))
    scored.sort(key=lambda e: e[0])
    cost, sign, ends, shut = scored[0]
    if not np.isfinite(cost):
        return "its keypoints lie off where its bar's ends put them"
    a, b = ends
    length = (b - a) - 2 * over
    if length > hi_a * (1 + cfg.size_tolerance):
        return f"its bar is longer than a catalog {class_name}'s ({100 * length:.0f} cm)"
    if shut.all() and length < lo_a * (1 - cfg.size_tolerance):
        return f"its bar is shorter than a catalog {class_name}'s ({100 * length:.0f} cm)"
    need = max(lo_a - length, 0.0)
    if need and not shut.all():  # an open end goes on at least to the smallest size
        if shut[0]:
            b += need
        elif shut[1]:
            a -= need
        else:
            a, b = a - need / 2, b + need / 2
    size = float(np.clip((b - a) - 2 * over, lo_a, hi_a))
    mid = 0.5 * (a + b)
    if (b - a) - 2 * over > hi_a:  # too long: keep a closed end
        half = hi_a / 2 + over
        mid = a + half if shut[0] else b - half if shut[1] else mid
    x = sign * bar.axis
    open_sides = tuple(side for side, s in zip(("-x", "+x"), shut, strict=True) if not s)
    unmeasured = tuple(sorted(lower_bounds(class_name, open_sides)))
    return BarPlacement(x, bar.point + mid * x, {name: size}, open_sides, unmeasured)


def _keypoint_cost(q: np.ndarray, slope: np.ndarray, over: float, ends: np.ndarray,
                   shut: np.ndarray, cfg: BarConfig):
    """(cost, ends, shut): the summed distance of the seen keypoints' positions ``q``
    (m,) along the bar from where its ends put them (inf when one is farther than
    ``keypoint_max_m``); an end keypoint near or past an open end closes it there, the
    centre keypoint with one end closed closes the other, with none it centres them."""
    ends, shut = np.array(ends, np.float64), shut.copy()
    total = 0.0
    for qi, tie in zip(q, slope, strict=True):
        if abs(abs(tie) - 1) < 1e-6:  # at an end
            k = int(tie > 0)
            pred = ends[k] - tie * over
            e = qi - pred
            if not shut[k] and e * tie >= -cfg.keypoint_max_m:
                ends[k] = max(ends[k], qi + over) if k else min(ends[k], qi - over)
                shut[k], e = True, 0.0
        elif abs(tie) < 1e-6:  # the centre
            if shut.all():
                e = qi - ends.mean()
            elif shut.any():
                k = int(shut[0])  # the open end
                mirror = 2 * qi - ends[1 - k]
                e = 0.5 * (ends[k] - mirror) * (1 if k else -1)  # > 0: seen past it
                if e <= cfg.keypoint_max_m:
                    ends[k] = max(ends[k], mirror) if k else min(ends[k], mirror)
                    shut[k], e = True, 0.0
            else:
                half = max(qi - ends[0], ends[1] - qi)
                ends, e = np.array([qi - half, qi + half]), 0.0
        else:
            e = 0.0
        if abs(e) > cfg.keypoint_max_m:
            return float("inf"), ends, shut
        total += abs(e)
    return total, ends, shut


def foot_turn(class_name: str, feet: np.ndarray, bar: Bar
              ) -> tuple[np.ndarray, float] | None:
    """((3,) unit +z, height) of a rail with no surface found to turn it or measure its
    height on: its standoffs run from the bar to its feet (-z), and the
    (m, 3) camera-frame ``feet`` seen with depth that lie as far from the axis as a
    catalog standoff reaches give both.  None without one.

    Not from the standoffs' points: with stereo, the points 4-12 cm off the axis were
    the bar's own depth spread past it (f893902 frame 32: a rail turned 111 degrees
    off), and without that margin, faces seen 1.5 cm nearer than the standoffs' centre
    lines turned the rails 10-15 degrees towards the camera."""
    spec = SUPPORT_PARAM[class_name]
    lo, hi = get_template(class_name).param_ranges[spec.param]
    rel = np.asarray(feet, np.float64).reshape(-1, 3) - bar.point
    off = rel - np.outer(rel @ bar.axis, bar.axis)
    r = np.linalg.norm(off, axis=1)
    ok = (r >= lo) & (r <= hi + 2 * spec.axis_offset_m)
    if not ok.any():
        return None
    mean = (off[ok] / r[ok, None]).mean(axis=0)
    height = float(np.clip(np.mean(r[ok]) - spec.axis_offset_m, lo, hi))
    return -mean / np.linalg.norm(mean), height
