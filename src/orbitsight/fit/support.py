"""Stage 4d: a mounted target's height above the surface it stands on.

A handrail seen from above shows its bar and the tops of its standoffs; its feet,
where the standoff height S ends, are hidden behind the bar or in the standoffs'
own shadow of the view.  The keypoints and the refined points then constrain the
bar, not S, and the joint fit leaves S where it started (mid-range).  But the
catalog puts the handrail's origin *on the mounting surface*, and that surface is
in view around it.  So, after the joint fit: the depth points around the
detection's mask that lie under the rail (where the feet may be, for any S in the
catalog range) and form a plane parallel to the rail's base give the height of the
surface; S becomes the bar's height above it, and the origin moves onto it.  A
handrail with no such surface under it (open space, or far in front of the hull)
keeps its fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from orbitsight.catalog import get_template

SUPPORT_PARAM: dict[str, str] = {"handrail": "S"}
"""Classes whose origin lies on their mounting surface, and the parameter that is
the height of the rest above it (the catalog's frames)."""


@dataclass(frozen=True)
class SupportConfig:
    """Finding the mounting surface under a fitted target."""

    inner_px: int = 3
    """The ring of pixels searched starts this far outside the detection's mask ..."""
    outer_px: int = 30
    """... and ends this far outside it."""
    max_points: int = 4000
    """Ring points kept (every n-th)."""
    lateral_m: float = 0.12
    """Half width of the region under the rail, across it, metres (and its margin
    beyond the standoffs along it)."""
    margin_m: float = 0.01
    """Slack of the height window beyond the catalog range of the parameter, metres."""
    min_points: int = 30
    """Fewest points in the region for a surface."""
    max_mad_m: float = 0.006
    """Median absolute deviation from the fitted plane above which the points are
    not one surface, metres."""
    max_tilt_deg: float = 10.0
    """Largest angle between that plane and the target's base."""


def ring_points(mask: np.ndarray, points_cam: np.ndarray, cfg: SupportConfig = SupportConfig()
                ) -> np.ndarray:
    """(N, 3) camera-frame points with depth in a ring of pixels around ``mask`` (H, W);
    ``points_cam``: the frame's (H, W, 3) organised cloud (NaN or z <= 0 where none)."""
    m8 = np.asarray(mask, np.uint8)
    if not m8.any():
        return np.zeros((0, 3))
    far = cv2.distanceTransform(1 - m8, cv2.DIST_L2, 3)
    ring = (far > cfg.inner_px) & (far <= cfg.outer_px)
    p = points_cam[ring].astype(np.float64)
    p = p[np.all(np.isfinite(p), axis=1) & (p[:, 2] > 0)]
    step = max(1, len(p) // cfg.max_points)
    return p[::step]


def onto_support(class_name: str, T_cam_obj: np.ndarray, params: dict[str, float],
                 support: np.ndarray, cfg: SupportConfig = SupportConfig()):
    """(T_cam_obj, params, extras) with the origin moved onto the mounting surface
    found in ``support`` (N, 3) camera-frame points, or None when there is none (or
    the class has no mounting surface)."""
    name = SUPPORT_PARAM.get(class_name)
    if name is None or support is None or len(support) < cfg.min_points:
        return None
    tpl = get_template(class_name)
    lo, hi = tpl.param_ranges[name]
    R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
    q = (np.asarray(support, np.float64) - t) @ R  # object frame
    h = params[name]
    half = 0.5 * params.get("A", 0.0) + cfg.lateral_m
    # where the surface can be: under the rail, at a height giving a parameter in range
    sel = ((np.abs(q[:, 0]) <= half) & (np.abs(q[:, 1]) <= cfg.lateral_m)
           & (q[:, 2] >= h - hi - cfg.margin_m) & (q[:, 2] <= h - lo + cfg.margin_m))
    if sel.sum() < cfg.min_points:
        return None
    s = q[sel]
    # z = a x + b y + c, twice: least squares, then again without the points beyond 3 MAD
    keep = np.ones(len(s), bool)
    for _ in range(2):
        A = np.c_[s[keep, :2], np.ones(keep.sum())]
        coef, *_ = np.linalg.lstsq(A, s[keep, 2], rcond=None)
        res = s[:, 2] - np.c_[s[:, :2], np.ones(len(s))] @ coef
        mad = float(np.median(np.abs(res[keep])))
        keep = np.abs(res) <= max(3.0 * mad, 1e-4)
        if keep.sum() < cfg.min_points:
            return None
    tilt = float(np.degrees(np.arctan(np.hypot(coef[0], coef[1]))))
    if mad > cfg.max_mad_m or tilt > cfg.max_tilt_deg:
        return None
    new_h = float(np.clip(h - coef[2], lo, hi))
    T = np.array(T_cam_obj, np.float64, copy=True)
    T[:3, 3] = t + R[:, 2] * (h - new_h)
    return T, {**params, name: new_h}, {"support_points": int(keep.sum()),
                                        "support_shift_m": float(h - new_h)}
