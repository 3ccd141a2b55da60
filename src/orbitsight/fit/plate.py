"""Solar panels seen in part: the plane from the cloud, the rectangle from the outline.

A solar panel near the camera is cut by the image border or hidden in part, and shows
0-2 of its keypoints: the corners of its cell face, which its own thickness hides when
the camera sees its back.  The signed distance of the points seen cannot tell a larger
plate from the part seen, so a fit to the cloud shrinks the panel to that part
(docs/fitting.md section 7).  Here the panel is measured where it is seen:

1. its plane, from the refined cloud;
2. its outline, the mask's contour carried onto that plane along the pixels' rays.  A
   contour pixel on the image border, or next to a surface nearer than the plane, is
   the edge of the view or of an occluder there; the others are the panel's own edge;
3. the rectangle's directions, the dominant pair of perpendicular directions of the
   panel's own edge; each of its four sides is *closed* where that edge runs along it,
   *open* where the outline there is the view's or an occluder's: the panel goes on,
   and the extent seen is a lower bound;
4. the template's frame: which side is the hinge's (-x) and which face is the cell
   face (+z) comes from the keypoints seen in 2-D, whose rays meet the plane where the
   panel's sides must put them, and from the colour of the face seen (the catalog's
   cell face is dark blue, its back white or beige).

An open side leaves its parameter unmeasured (``ObjectEstimate.extra['unmeasured']``:
the map fuses it from the frames that saw both sides, ``map.fusion``) and is listed in
``extra['open_sides']``, so that the map keeps the seen side where it was seen.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np

from orbitsight.camera import normalized_coords
from orbitsight.catalog import get_template
from orbitsight.errors import OrbitsightError
from orbitsight.fit.sides import lower_bounds

#: Names of the sides in ``extra['open_sides']``, axis by axis and low side first.
SIDE_NAMES = (("-x", "+x"), ("-y", "+y"))
_SIZES = ("L", "W")  # the parameters measured along the plate's x and y


@dataclass(frozen=True)
class PlateConfig:
    """The outline fit of a thin rectangular plate (``fit_plate``)."""

    classes: tuple[str, ...] = ("solar_panel",)
    """Classes placed from their outline when fewer than 3 keypoints have depth."""
    plane_inlier_m: float = 0.02
    """Points farther than this from the cloud's first plane are left out of the next."""
    min_view_cos: float = 0.25
    """Smallest cosine between the plane's normal and the ray to its centre: a plate seen
    nearly edge-on carries each pixel's error far along the plane."""
    border_px: int = 10
    """Outline pixels this close to the image border are the edge of the view (a mask
    eroded by a few pixels ends short of the border: f893901d's panel, cut by the
    top border, had its outline 7 px below it)."""
    occluder_px: int = 6
    """Outline pixels this close to a surface nearer than the plane ..."""
    occluder_m: float = 0.03
    """... by this much are the edge of an occluder."""
    step_px: int = 6
    """The outline's direction at a pixel runs between the pixels this far either side."""
    min_straight: float = 0.5
    """Smallest agreement of the panel's own edge with two perpendicular directions
    (the length-weighted mean of exp(4i angle), 1 for a rectangle's sides)."""
    min_seen_m: float = 0.15
    """A plate seen narrower than this along either axis shows too little of itself to
    be placed: the strip seen is its hinge, or the plate edge-on (f293302: a hinge
    alone, placed 29 degrees off)."""
    along_deg: float = 20.0
    """An edge pixel runs along a side when its direction is within this of the side's."""
    side_band_m: float = 0.02
    """Outline points this close to the extent seen along an axis lie on its side."""
    min_side_m: float = 0.05
    """A side is closed when the panel's own edge runs along it over at least this ..."""
    min_side_share: float = 0.6
    """... and makes up this share of the outline points on the side."""
    corner_max_m: float = 0.06
    """A keypoint whose ray meets the plane farther than this from where the panel's
    sides put it rules that frame out."""
    decisive_m: float = 0.03
    """The best frame must score this much better than the next, or the hinge side and
    the cell face are not decided and the panel is skipped."""
    face_penalty_m: float = 0.1
    """Score added to a frame whose cell face disagrees with the face's colour."""
    size_tolerance: float = 0.1
    """A frame is ruled out where the outline makes a length or width larger than the
    catalog's largest by more than this fraction, or, both its sides seen, smaller than
    the smallest (f293302d: a panel hidden but for its hinge, whose 4-cm outline had
    been taken for the plate)."""
    cell_blue_ratio: float = 1.6
    """Median blue / red over the mask at least this: the camera sees the cell face ..."""
    back_blue_ratio: float = 1.05
    """... at most this: its back (between the two, and on a grey image, no cue)."""
    min_colour: float = 12.0
    """A face whose median blue and red are both darker than this gives no cue."""
    shell_without_keypoints: bool = True
    """A plate seen with no keypoint is still placed where its outline tells which side
    is its length (only one of the two axes fits the catalog's sizes): the hinge side is
    then a guess, named in ``Placement.undecided``, and the placement is no estimate but
    the plate's shell for the map (``fit.config.Skip.shell``)."""
    shell_either_axis: bool = False
    """... and where either of its outline's axes fits the catalog's sizes as its length,
    with the length along the longer side seen and the quarter turns a guess too.  Off:
    over the 21 map runs with such panels it mapped 4 more targets, but up to 0.49 m off,
    and its shells, seen mostly in part, joined the tracks of panels placed in other
    frames and moved them (f1394403's panel 5 fused 71 -> 494 mm: docs/fitting.md §9)."""
    hinge_reach: bool = True
    """Put the -x side where the hinge's silhouette, seen from the camera, puts it
    (``without_hinge_reach``), not 4 cm in from the outline whatever the view."""
    edge_faces: bool = True
    """Move each closed side but the hinge's in by what its edge face, where the camera
    sees it, adds to the outline (``without_edge_faces``)."""
    thickness: bool = False
    """Measure the plate's thickness (``measure_thickness``) from the depth of its edge
    faces; ``FitConfig.for_depth`` turns it on for sensor depth.  Stereo's depth on the
    face scatters by more than a panel is thick (f2895901's panel, 23 mm: 0.03-0.06 m
    came out), so there it stays the catalog's middle, named unmeasured."""
    thickness_grow_px: int = 8
    """The edge faces are sought in the mask grown by this many pixels (a degraded mask
    is eroded or shifted by up to 3 px) ..."""
    thickness_margin_m: float = 0.02
    """... whose points lie, along the plate, within its sides grown by this ..."""
    thickness_hinge_m: float = 0.03
    """... and this far from its -x side, where the hinge is (a cylinder of 2 cm radius
    about the mid-plane, past the side) ..."""
    thickness_range_m: tuple[float, float] = (0.002, 0.06)
    """... and behind the face seen by this much: nearer is the face itself, farther is
    what lies behind the plate (the catalog's thickest panel is 5 cm)."""
    thickness_start_m: float = 0.01
    """The face's plane is fitted again to those points within this of the placement's
    face ..."""
    thickness_plane_m: float = 0.004
    """... then twice to those within this of the last plane (the outline's plane, 2 cm
    inliers, takes in the edge faces and sits up to 4 mm off the face: f2895901d's 33-mm
    panel measured 28 mm on it; a plane fitted to the whole of a panel seen obliquely
    takes in its hinge and an end face: map92001d's 47-mm panel, 33-39 mm)."""
    thickness_max_points: int = 30000
    """Where the grown mask has more pixels than this, every s-th row and column of it
    (an even grid, s as small as keeps them under this)."""
    thickness_min_points: int = 30
    """Fewer edge-face points than this measure nothing."""
    thickness_quantile: float = 0.98
    """An edge face seen from the side spreads its points evenly over the thickness, so
    the thickness is where this quantile of their depths behind the face puts the whole
    spread ..."""
    thickness_tail: float = 0.05
    """... unless more than this share of them lies 20 % beyond it (something behind
    the plate: a hull, another object, not its edge) ..."""
    thickness_even: float = 0.5
    """... or the spread is not even: fewer than this many points in either half of it
    for each in the other (a face seen nearly edge-on, or the surface behind the plate's
    edge, gather near the face).  Chosen on every 5th frame of the 22 RGB-D map runs with
    a panel (200 fits whose edge faces gave 30 points or more): quantile 0.9 without the
    evenness test measured 158 of them, T a median 0.97 % off and up to 43 %; 0.98 with
    it 154, a median 0.70 %, 4 over 5 % (at most 14 %)."""


class Outline(NamedTuple):
    """A plate's plane and its rectangle's sides as seen, left camera frame."""

    origin: np.ndarray
    """(3,) a point of the plane."""
    normal: np.ndarray
    """(3,) unit normal towards the camera."""
    axes: np.ndarray
    """(2, 3) the rectangle's in-plane unit axes a, b."""
    lo: np.ndarray
    """(2,) the extent seen along a and b from ``origin``: low sides ..."""
    hi: np.ndarray
    """(2,) ... and high sides, metres."""
    closed: np.ndarray
    """(2, 2) bool, [low a, low b], [high a, high b]: the panel's own edge runs there."""
    straight: float
    """Agreement of the panel's own edge with the axes (``PlateConfig.min_straight``)."""


class Placement(NamedTuple):
    """The template's frame on an outline."""

    R: np.ndarray
    """(3, 3) template frame to camera."""
    t: np.ndarray
    """(3,) template origin, camera frame."""
    params: dict[str, float]
    open_sides: tuple[str, ...]
    unmeasured: tuple[str, ...]
    face: str
    """'cell' or 'back': the face the placement turns to the camera."""
    undecided: str = ""
    """Where no keypoint was seen (``PlateConfig.shell_without_keypoints``): 'hinge side'
    when the sizes told the length's axis (the half turn about the template's z is a
    guess), 'length axis and hinge side' when they did not (the quarter turns too: the
    length is put along the longer side seen)."""


def fit_plane(points: np.ndarray, inlier_m: float,
              max_points: int = 20000) -> tuple[np.ndarray, np.ndarray, float]:
    """(point, unit normal towards the camera, median |distance|) of the (N, 3) points'
    plane: a least-squares plane, then again on the points within ``inlier_m`` of it;
    on every k-th point where there are more than ``max_points`` (a panel filling an
    RGB-D frame holds 100 000: 12 ms a fit)."""
    points = points[::-(-len(points) // max_points)]
    keep = np.ones(len(points), bool)
    for _ in range(2):
        c = points[keep].mean(axis=0)
        n = np.linalg.svd(points[keep] - c, full_matrices=False)[2][2]
        d = (points - c) @ n
        nxt = np.abs(d) <= inlier_m
        if nxt.sum() < 3:
            break
        keep = nxt
    if n @ c > 0:
        n = -n
    return c, n, float(np.median(np.abs((points - c) @ n)))


def plane_crossings(rays: np.ndarray, origin: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(M, 3) where the (M, 3) camera-frame rays meet the plane through ``origin`` with
    ``normal``; NaN rows where they do not (NaN, parallel, or behind the camera)."""
    rays = np.asarray(rays, np.float64).reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (origin @ normal) / (rays @ normal)
    s[~np.isfinite(s) | (s <= 0)] = np.nan
    return rays * s[:, None]


def _on_plane(uv: np.ndarray, K: np.ndarray, dist: np.ndarray, origin: np.ndarray,
              normal: np.ndarray) -> np.ndarray:
    """(M, 3) where the rays of the (M, 2) pixels meet the plane; NaN where they do not."""
    xy = normalized_coords(K, dist, np.asarray(uv, np.float64).reshape(-1, 2))
    return plane_crossings(np.concatenate([xy, np.ones((len(xy), 1))], axis=1), origin, normal)


def occluders(mask: np.ndarray, depth: np.ndarray | None, z_at, px: int, m: float,
              others=None) -> np.ndarray:
    """(H, W) bool: pixels within ``px`` of a surface outside the mask nearer than the
    object by ``m``; ``z_at`` maps (M, 2) pixels to the object's (M,) depth there, and
    ``others``, if given, maps (M, 2) pixels and their (M,) depths to whether they are
    another surface's (not the object's own, which stereo spreads past its mask)."""
    out = np.zeros(mask.shape, np.uint8)
    if depth is None:
        return out.astype(bool)
    k = np.ones((2 * px + 1,) * 2, np.uint8)
    ring = cv2.dilate(mask.astype(np.uint8), k).astype(bool) & ~mask
    ys, xs = np.nonzero(ring)
    z_obj = z_at(np.stack([xs, ys], axis=1))
    z = depth[ys, xs]
    with np.errstate(invalid="ignore"):
        near = np.isfinite(z) & (z > 0) & (z < z_obj - m)
    if others is not None and near.any():
        near[near] = others(np.stack([xs[near], ys[near]], axis=1), z[near])
    out[ys[near], xs[near]] = 1
    return cv2.dilate(out, k).astype(bool)


def on_border(uv: np.ndarray, shape: tuple[int, ...], px: int) -> np.ndarray:
    """(M,) bool: the (M, 2) pixels within ``px`` of the border of an image of ``shape``."""
    h, w = shape[:2]
    return ((uv[:, 0] <= px) | (uv[:, 1] <= px) | (uv[:, 0] >= w - 1 - px)
            | (uv[:, 1] >= h - 1 - px))


def measure_outline(mask: np.ndarray, points: np.ndarray, K: np.ndarray, dist: np.ndarray,
                    depth: np.ndarray | None = None,
                    cfg: PlateConfig = PlateConfig()) -> Outline | str:
    """The plate's plane from the (N, 3) camera-frame ``points`` and its rectangle from
    the (H, W) ``mask``'s outline; ``depth`` (H, W) z of the frame (NaN or 0 where
    invalid) tells occluders' edges from the plate's.  A string says why not."""
    mask = np.asarray(mask, bool)
    origin, normal, _ = fit_plane(points, cfg.plane_inlier_m)
    view = abs(normal @ origin) / max(float(np.linalg.norm(origin)), 1e-9)
    if view < cfg.min_view_cos:
        return f"its plane is seen edge-on ({np.degrees(np.arccos(view)):.0f} degrees)"
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    s = cfg.step_px
    contours = [c.reshape(-1, 2) for c in contours if len(c) >= 4 * s + 4]
    if not contours:
        return "its outline is too short"
    occluded = occluders(mask, depth,
                         lambda uv: _on_plane(uv, K, dist, origin, normal)[:, 2],
                         cfg.occluder_px, cfg.occluder_m)
    e1 = np.cross(normal, [0.0, 1.0, 0.0] if abs(normal[1]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    basis = np.stack([e1, np.cross(normal, e1)])
    parts = []  # per contour of the mask (an occluder can split it): points, steps, edge
    for c in contours:
        own = ~on_border(c, mask.shape, cfg.border_px) & ~occluded[c[:, 1], c[:, 0]]
        uv = (_on_plane(c, K, dist, origin, normal) - origin) @ basis.T
        fin = np.all(np.isfinite(uv), axis=1)
        ok = own & fin
        parts.append((uv, np.roll(uv, -s, axis=0) - np.roll(uv, s, axis=0),
                      ok & np.roll(ok, -s) & np.roll(ok, s), fin))
    uv, step, edge, fin = (np.concatenate(x) for x in zip(*parts, strict=True))
    if edge.sum() < 4 * s:
        return "its own edge is not seen in its outline"
    phi = np.arctan2(step[:, 1], step[:, 0])
    length = np.linalg.norm(step, axis=1)
    z4 = np.sum(length[edge] * np.exp(4j * phi[edge])) / max(length[edge].sum(), 1e-12)
    straight = float(abs(z4))
    if straight < cfg.min_straight:
        return f"its outline is not a rectangle's (straightness {straight:.2f})"
    theta = float(np.angle(z4)) / 4
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    ab = uv @ rot
    axes = rot.T @ basis
    psi = phi - theta
    along = (np.abs(np.sin(psi)) >= np.cos(np.radians(cfg.along_deg)),  # runs along b
             np.abs(np.cos(psi)) >= np.cos(np.radians(cfg.along_deg)))  # runs along a
    lo, hi = np.zeros(2), np.zeros(2)
    closed = np.zeros((2, 2), bool)
    for j in range(2):
        x = ab[fin, j]
        lo[j], hi[j] = np.quantile(x, 0.01), np.quantile(x, 0.99)
        for k, ext in enumerate((lo[j], hi[j])):
            on = fin & (np.abs(ab[:, j] - ext) <= cfg.side_band_m)
            runs = on & edge & along[j]
            span = np.ptp(ab[runs, 1 - j]) if runs.any() else 0.0
            closed[k, j] = (span >= cfg.min_side_m
                            and runs.sum() >= cfg.min_side_share * max(on.sum(), 1))
    if np.min(hi - lo) < cfg.min_seen_m:
        return f"too little of it is seen ({100 * np.min(hi - lo):.0f} cm across)"
    return Outline(origin, normal, axes, lo, hi, closed, straight)


def face_from_colour(image: np.ndarray | None, mask: np.ndarray,
                     cfg: PlateConfig = PlateConfig()) -> str | None:
    """'cell', 'back' or None: the face the camera sees, from the RGB ``image``'s median
    blue / red over ``mask`` (catalog: cell face dark blue to black, back white or
    beige); None on a grey image, a dark face or a ratio in between."""
    if image is None or np.ndim(image) != 3 or not np.asarray(mask).any():
        return None
    image, mask = np.asarray(image), np.asarray(mask, bool)
    if image.shape[:2] != mask.shape or image.shape[2] < 3:
        raise OrbitsightError(f"face_from_colour: the image is {image.shape}, the mask "
                              f"{mask.shape}: an (H, W, 3) RGB image of the mask's size "
                              "is needed")
    px = image[mask]
    r, b = float(np.median(px[:, 0])), float(np.median(px[:, 2]))
    if max(r, b) < cfg.min_colour:
        return None
    ratio = b / max(r, 1.0)
    if ratio >= cfg.cell_blue_ratio:
        return "cell"
    if ratio <= cfg.back_blue_ratio:
        return "back"
    return None


@lru_cache(maxsize=8)
def _template_layout(class_name: str) -> tuple[np.ndarray, np.ndarray, float]:
    """(k, 2) how each keypoint's x, y move with the half length and half width (-1, 0,
    1, or between: tied to a side, to the centre, or to both), (k, 2) the rest, and how
    far the lod-1 model reaches past -L/2 (the hinge), for the plate's L, W."""
    tpl = get_template(class_name)
    p = tpl.default_params()
    base = tpl.keypoints_at(p)[:, :2]
    slope = np.zeros_like(base)
    for j, name in enumerate(_SIZES):
        q = dict(p)
        q[name] += 0.1
        slope[:, j] = (tpl.keypoints_at(q)[:, j] - base[:, j]) / 0.05
    over = -p["L"] / 2 - float(tpl.instantiate(p, 1).bounds[0, 0])
    return slope, base - slope * np.array([p["L"], p["W"]]) / 2, over


def place_plate(class_name: str, outline: Outline, kp_plane: np.ndarray, face: str | None,
                cfg: PlateConfig = PlateConfig()) -> Placement | str:
    """The template's frame on ``outline``: the hinge side and the cell face chosen by the
    (k, 3) ``kp_plane`` (where the rays of the keypoints seen in 2-D meet the plane, NaN
    rows for the others) and ``face`` (``face_from_colour``).  A string says why not."""
    tpl = get_template(class_name)
    rng = tpl.param_ranges
    slope, rest, over = _template_layout(class_name)
    seen = np.all(np.isfinite(kp_plane), axis=1)
    if not seen.any() and not cfg.shell_without_keypoints:
        return "no keypoint seen: its outline does not tell the hinge side"
    rel = kp_plane[seen] - outline.origin
    scored = []
    for jx in (0, 1):
        for sx in (1.0, -1.0):
            for sz in (1.0, -1.0):
                x = sx * outline.axes[jx]
                z = sz * outline.normal
                y = np.cross(z, x)
                jy = 1 - jx
                sy = float(np.sign(y @ outline.axes[jy]))
                sides, shut = [], []
                for j, sg in ((jx, sx), (jy, sy)):
                    a, b = sg * outline.lo[j], sg * outline.hi[j]
                    ca, cb = outline.closed[0, j], outline.closed[1, j]
                    sides.append([min(a, b), max(a, b)])
                    shut.append([ca, cb] if sg > 0 else [cb, ca])
                sides, shut = np.array(sides), np.array(shut)
                if shut[0, 0]:
                    sides[0, 0] += over  # the outline's -x side is the hinge's
                q = np.stack([rel @ x, rel @ y], axis=1)
                cost, sides, shut = _keypoint_cost(q, slope[seen], rest[seen], sides, shut,
                                                   cfg)
                if face is not None and (face == "cell") != (sz > 0):
                    cost += cfg.face_penalty_m
                size = sides[:, 1] - sides[:, 0]
                for v, both, name in zip(size, shut.all(axis=1), _SIZES, strict=True):
                    lo, hi = rng[name]
                    if v > hi * (1 + cfg.size_tolerance) or (
                            both and v < lo * (1 - cfg.size_tolerance)):
                        cost = float("inf")
                scored.append((cost, x, y, z, sides, shut, jx))
    scored.sort(key=lambda e: e[0])
    cost, x, y, z, sides, shut, _ = scored[0]
    undecided = ""
    if not seen.any():
        # the sizes alone may tell which axis is the length; the hinge's side stays a
        # guess (the half turn about z), so the placement is a shell, not an estimate
        if not np.isfinite(cost):
            return "no keypoint seen, and its sides do not fit the catalog's sizes"
        undecided = "hinge side"
        if len({e[6] for e in scored if np.isfinite(e[0])}) != 1:
            if not cfg.shell_either_axis:
                return ("no keypoint seen: its outline does not tell the hinge side, nor "
                        "its sizes which side is its length")
            # either axis fits the sizes: the length along the longer side seen, the
            # quarter turns undecided too
            undecided = "length axis and hinge side"
            longer = int(np.argmax(outline.hi - outline.lo))
            cost, x, y, z, sides, shut, _ = min(
                (e for e in scored if np.isfinite(e[0])),
                key=lambda e: (e[6] != longer, e[0]))
    elif not np.isfinite(cost):
        return ("its keypoints' rays meet the plane off every corner of the outline, or "
                "its sides do not fit the catalog's sizes")
    elif scored[1][0] - cost < cfg.decisive_m:
        return "its keypoints and the face seen do not decide the hinge side"
    params = tpl.default_params()
    for j, name in enumerate(_SIZES):
        lo, hi = rng[name]
        a, b = sides[j]
        need = max(lo - (b - a), 0.0)
        if need and not shut[j].all():  # an open side goes on at least to the smallest size
            if shut[j, 0]:
                b += need
            elif shut[j, 1]:
                a -= need
            else:
                a, b = a - need / 2, b + need / 2
        size = float(np.clip(b - a, lo, hi))
        mid = 0.5 * (a + b)
        if b - a > hi:  # too large: keep a closed side
            mid = a + hi / 2 if shut[j, 0] else b - hi / 2 if shut[j, 1] else mid
        sides[j] = (mid - size / 2, mid + size / 2)
        params[name] = size
    c = sides.mean(axis=1)
    t = outline.origin + c[0] * x + c[1] * y - 0.5 * params["T"] * outline.normal
    open_sides = tuple(SIDE_NAMES[j][k] for j in range(2) for k in range(2) if not shut[j, k])
    unmeasured = tuple(n for n in _SIZES if n in lower_bounds(class_name, open_sides))
    return Placement(np.stack([x, y, z], axis=1), t, params, open_sides, unmeasured,
                     "cell" if z @ outline.normal > 0 else "back", undecided)


def measure_thickness(class_name: str, R: np.ndarray, t: np.ndarray, params: dict[str, float],
                      toward: np.ndarray, mask: np.ndarray, depth: np.ndarray, K: np.ndarray,
                      dist: np.ndarray, cfg: PlateConfig = PlateConfig()) -> float | None:
    """The plate's thickness from its edge faces, or None where they do not measure it.

    ``R``, ``t``: the plate placed (template frame to camera) at ``params``; ``toward``
    (3,) the normal of the face seen, towards the camera.  The face seen is fitted again
    to the depth of the (H, W) ``mask``, grown; the edge faces are where that depth lies
    behind the face, within the plate's sides and away from its hinge.  Seen from the
    side, each edge face's points spread evenly from the face to the thickness, so the
    thickness is read off a high quantile of how far behind the face they lie
    (``PlateConfig.thickness_*``).  ``depth`` (H, W) left-camera z, NaN or 0 where
    invalid."""
    m8 = np.asarray(mask, bool).astype(np.uint8)
    r = cfg.thickness_grow_px
    grown = cv2.dilate(m8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    z = np.asarray(depth, np.float64)
    with np.errstate(invalid="ignore"):
        v, u = np.nonzero(grown.astype(bool) & np.isfinite(z) & (z > 0))
    # an even grid of the pixels (the edge faces' depths must be sampled evenly)
    step = int(np.ceil(np.sqrt(len(v) / cfg.thickness_max_points)))
    if step > 1:
        keep = (v % step == 0) & (u % step == 0)
        v, u = v[keep], u[keep]
    if len(v) < cfg.thickness_min_points:
        return None
    xy = normalized_coords(K, dist, np.stack([u, v], axis=1).astype(np.float64))
    P = np.column_stack([xy * z[v, u, None], z[v, u]])
    # the face seen, again from the mask's inside near where the placement puts it: a
    # plane fitted to all of the cloud takes in the edge faces and the hinge, and one a
    # few millimetres off puts face points behind itself
    toward = np.asarray(toward, np.float64)
    origin, normal = t + 0.5 * params["T"] * toward, toward
    for inlier in (cfg.thickness_start_m, cfg.thickness_plane_m, cfg.thickness_plane_m):
        near = P[np.abs((P - origin) @ normal) <= inlier]
        if len(near) < cfg.thickness_min_points:
            return None
        origin = near.mean(axis=0)
        normal = np.linalg.svd(near - origin, full_matrices=False)[2][2]
        normal = normal if normal @ toward > 0 else -normal
    if normal @ toward < np.cos(np.radians(10.0)):
        return None
    behind = (origin - P) @ normal
    q = (P - t) @ R
    half = np.array([params["L"], params["W"]]) / 2 + cfg.thickness_margin_m
    lo, hi = cfg.thickness_range_m
    on = ((np.abs(q[:, :2]) <= half).all(axis=1)
          & (q[:, 0] >= -params["L"] / 2 + cfg.thickness_hinge_m)
          & (behind > lo) & (behind < hi))
    s = behind[on]
    if len(s) < cfg.thickness_min_points:
        return None
    th = lo + (float(np.quantile(s, cfg.thickness_quantile)) - lo) / cfg.thickness_quantile
    if np.mean(s > 1.2 * th) > cfg.thickness_tail:
        return None
    near, far = np.sum(s < 0.5 * (lo + th)), np.sum((s >= 0.5 * (lo + th)) & (s <= th))
    if min(near, far) < cfg.thickness_even * max(near, far):
        return None
    a, b = get_template(class_name).param_ranges["T"]
    if not a * (1 - cfg.size_tolerance) <= th <= b * (1 + cfg.size_tolerance):
        return None
    return float(np.clip(th, a, b))


def without_edge_faces(class_name: str, R: np.ndarray, t: np.ndarray,
                       params: dict[str, float], open_sides: tuple[str, ...],
                       toward: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
    """(t, params) of an outline placement with each closed side moved in by what its edge
    face adds to the outline.

    Where the camera sees a side's edge face, the mask's outline there is the edge face's
    far edge, the thickness T behind the face seen; carried onto that face's plane along
    its rays it lands T * a / (b + T) past the face's own edge (a: the camera's distance
    past the side's plane, b: past the face's plane), so the outline fit measured L and W
    long (over the 22 RGB-D panel runs a median 2.7 and 7.2 mm, with stereo 8.8 and 11.8
    mm).  The -x side is the hinge's, whose outline is the hinge's own (``place_plate``
    already reaches past it); open sides are where the view ends, not the panel."""
    th = float(params["T"])
    toward = np.asarray(toward, np.float64) / np.linalg.norm(toward)
    t, out = np.array(t, np.float64), dict(params)
    face = t + 0.5 * th * toward  # the centre of the face seen
    lo_hi = get_template(class_name).param_ranges
    for j, name in enumerate(_SIZES):
        for k, side in enumerate(SIDE_NAMES[j]):
            if side in open_sides or side == "-x":
                continue
            out_n = (1.0 if k else -1.0) * R[:, j]
            edge = face + out_n * params[name] / 2
            a, b = -(edge @ out_n), -(edge @ toward)  # the camera past the side, the face
            if a <= 0 or b <= 0:
                continue  # the edge face is turned away: the outline is the face's edge
            step = min(th * a / (b + th), out[name] - lo_hi[name][0])
            out[name] -= step
            t = t - 0.5 * step * out_n
    return t, out


def _hinge(class_name: str, params: dict[str, float]) -> tuple[float, float, float] | None:
    """(x, z, r) of the template's hinge, the lod-1 cylinder along y past its -x side, at
    ``params``; None for a template without one."""
    tpl = get_template(class_name)
    for part in tpl.part_specs:
        if part.primitive != "cylinder" or part.lod < 1:
            continue
        f = part.evaluate(params)
        c = np.asarray(f["center"], np.float64)
        if abs(abs(float(np.asarray(f["axis"])[1])) - 1.0) < 1e-9 and c[0] < -params["L"] / 2:
            return float(c[0]), float(c[2]), float(f["r"])
    return None


def without_hinge_reach(class_name: str, R: np.ndarray, t: np.ndarray,
                        params: dict[str, float], open_sides: tuple[str, ...],
                        toward: np.ndarray) -> tuple[np.ndarray, dict[str, float]]:
    """(t, params) of an outline placement with its -x side where the hinge's silhouette
    puts it.

    ``place_plate`` takes the outline's -x side for the hinge's reach past the panel,
    as seen face-on (the lod-1 model's extent, 4 cm).  Seen at an angle, the outline
    there is where the ray grazing the hinge's far side meets the face's plane: farther
    out where the camera looks across the hinge, nearer where it looks from beyond it
    (a 50-mm panel tilted 50 degrees came out 15 mm short).  The tangent from the camera
    to the hinge's circle, in the plane across the hinge, gives that point."""
    hinge = _hinge(class_name, params)
    if hinge is None or "-x" in open_sides:
        return np.array(t, np.float64), dict(params)
    xh, zh, r = hinge
    R, t = np.asarray(R, np.float64), np.array(t, np.float64)
    cam = -R.T @ t  # the camera in the template frame
    zf = 0.5 * params["T"] * (1.0 if np.asarray(toward) @ R[:, 2] > 0 else -1.0)
    d = np.array([xh - cam[0], zh - cam[2]])
    dist = float(np.linalg.norm(d))
    if dist <= r:
        return t, dict(params)
    a = np.arcsin(r / dist)
    hits = []
    for s in (a, -a):  # the two tangents from the camera to the hinge's circle
        u = np.array([[np.cos(s), -np.sin(s)], [np.sin(s), np.cos(s)]]) @ (d / dist)
        if abs(u[1]) > 1e-9:
            hits.append(cam[0] + (zf - cam[2]) / u[1] * u[0])
    if not hits:
        return t, dict(params)
    half = params["L"] / 2
    reach = max(-half - min(hits), 0.0)  # how far the outline lies past the face's edge
    assumed = _template_layout(class_name)[2]  # the reach place_plate gave the hinge
    out = dict(params)
    lo, hi = get_template(class_name).param_ranges["L"]
    step = float(np.clip(reach - assumed, out["L"] - hi, out["L"] - lo))  # + shortens L
    out["L"] -= step
    return t + 0.5 * step * R[:, 0], out


def _keypoint_cost(q: np.ndarray, slope: np.ndarray, rest: np.ndarray, sides: np.ndarray,
                   shut: np.ndarray, cfg: PlateConfig):
    """(cost, sides, shut): the summed distance of the seen keypoints' in-plane (m, 2)
    positions ``q`` from where the sides put them (inf when one is farther than
    ``corner_max_m``); a keypoint tied to an open side closes it where the keypoint puts
    it, past the extent seen or short of it by up to ``corner_max_m``: an open side's
    outline is not the panel's own edge, and where the corner is seen the side ends
    there (f2695703d's panel 1: the degraded mask puts that outline 0.4-3.3 cm out)."""
    sides, shut = sides.copy(), shut.copy()
    total = 0.0
    for i in range(len(q)):
        err = np.zeros(2)
        for j in range(2):
            half = 0.5 * (sides[j, 1] - sides[j, 0])
            pred = sides[j].mean() + slope[i, j] * half + rest[i, j]
            e = q[i, j] - pred
            tie = slope[i, j]
            if abs(abs(tie) - 1) < 1e-6:  # on one side
                k = int(tie > 0)
                if not shut[j, k]:
                    past = e * tie >= -cfg.corner_max_m  # beyond, or near, the extent seen
                    if past:  # the corner closes the side where it puts it
                        sides[j, k] = q[i, j] - rest[i, j]
                        shut[j, k] = True
                        e = 0.0
            elif abs(tie) > 1e-6 and not shut[j].all():
                e = 0.0  # between the sides, one of them open: no evidence
            err[j] = e
        d = float(np.hypot(*err))
        if d > cfg.corner_max_m:
            return float("inf"), sides, shut
        total += d
    return total, sides, shut
