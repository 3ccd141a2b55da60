"""Pose and size errors of a placed replacing model, bop_toolkit style (pure NumPy).

Conventions: R_est, t_est, R_gt, t_gt map the object (template) frame to one
common frame (camera or world): x_frame = R @ x_obj + t.  Rotations (3, 3),
translations (3,) in metres, model points (N, 3) in the object frame.
Symmetries are the catalog's (``Template.symmetries``); only those whose
``applies_to`` holds 'pose' count here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.spatial import cKDTree

#: Two rotations closer than this (Frobenius norm) are the same group element.
_GROUP_TOL = 1e-6


def _rot(R: np.ndarray, name: str) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"{name} must be (3, 3), got shape {R.shape}")
    return R


def _vec(t: np.ndarray, name: str) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if t.shape != (3,):
        raise ValueError(f"{name} must be (3,), got shape {t.shape}")
    return t


def _angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle between two rotations, degrees."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(c, -1.0, 1.0))))


def _pose_symmetries(symmetries) -> list:
    return [s for s in (symmetries or ()) if "pose" in s.applies_to]


def symmetry_group(symmetries) -> list[np.ndarray]:
    """(3, 3) object-frame rotations of the discrete pose symmetries, identity first.

    The closure of the discrete generators (catalog: at most one, order 2).
    """
    gens = [s.rotation() for s in _pose_symmetries(symmetries) if s.kind == "discrete"]
    group = [np.eye(3)]
    frontier = [np.eye(3)]
    while frontier:
        nxt = []
        for g in frontier:
            for s in gens:
                h = g @ s
                if not any(np.linalg.norm(h - q) < _GROUP_TOL for q in group):
                    group.append(h)
                    nxt.append(h)
        frontier = nxt
    return group


def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray, symmetries=()) -> float:
    """Symmetry-aware rotation error, degrees.

    No symmetry: the geodesic angle between R_est and R_gt.  Discrete symmetries:
    the minimum over the group, min_S angle(R_est, R_gt @ S).  A continuous
    symmetry about the object axis a (antenna boresight): the angle between
    R_est @ a and R_gt @ a (minimised over any discrete symmetries too).
    """
    R_est, R_gt = _rot(R_est, "R_est"), _rot(R_gt, "R_gt")
    syms = _pose_symmetries(symmetries)
    group = symmetry_group(syms)
    cont = [s for s in syms if s.kind == "continuous"]
    if len(cont) > 1:
        raise ValueError("more than one continuous symmetry: the rotation error is undefined")
    if cont:
        a = cont[0].axis_vector
        v_est = R_est @ a
        errs = []
        for S in group:
            c = float(np.dot(v_est, R_gt @ S @ a))
            errs.append(math.degrees(math.acos(float(np.clip(c, -1.0, 1.0)))))
        return min(errs)
    return min(_angle_deg(R_est, R_gt @ S) for S in group)


def translation_error(t_est: np.ndarray, t_gt: np.ndarray) -> float:
    """||t_est - t_gt||, metres."""
    return float(np.linalg.norm(_vec(t_est, "t_est") - _vec(t_gt, "t_gt")))


def translation_error_rel(t_est: np.ndarray, t_gt: np.ndarray) -> float:
    """||t_est - t_gt|| / ||t_gt||: the error as a fraction of the true distance.

    Meaningful with t in the camera frame (||t_gt|| is then the range).
    """
    d = float(np.linalg.norm(_vec(t_gt, "t_gt")))
    if d <= 0:
        raise ValueError("t_gt is the origin: the relative translation error is undefined")
    return translation_error(t_est, t_gt) / d


def _transform(R: np.ndarray, t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ R.T + t[None, :]


def _pts(pts: np.ndarray) -> np.ndarray:
    p = np.asarray(pts, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"pts must be (N, 3) with N > 0, got shape {p.shape}")
    return p


def add(R_est, t_est, R_gt, t_gt, pts) -> float:
    """ADD: mean distance between corresponding model points under the two poses, metres."""
    p = _pts(pts)
    e = _transform(_rot(R_est, "R_est"), _vec(t_est, "t_est"), p)
    g = _transform(_rot(R_gt, "R_gt"), _vec(t_gt, "t_gt"), p)
    return float(np.linalg.norm(e - g, axis=1).mean())


def adds(R_est, t_est, R_gt, t_gt, pts) -> float:
    """ADD-S: mean distance from each true-pose point to the closest estimated-pose point, m."""
    p = _pts(pts)
    e = _transform(_rot(R_est, "R_est"), _vec(t_est, "t_est"), p)
    g = _transform(_rot(R_gt, "R_gt"), _vec(t_gt, "t_gt"), p)
    dist, _ = cKDTree(e).query(g, k=1)
    return float(dist.mean())


def add_s(R_est, t_est, R_gt, t_gt, pts, symmetries=()) -> float:
    """ADD-S for a class with pose symmetries, ADD otherwise (the usual 'ADD(-S)'), metres."""
    if _pose_symmetries(symmetries):
        return adds(R_est, t_est, R_gt, t_gt, pts)
    return add(R_est, t_est, R_gt, t_gt, pts)


def _template_for(keys: Sequence[str], cls: str | int | None):
    from orbitsight.catalog import CLASS_NAMES, get_template

    if cls is not None:
        return get_template(cls)
    found = [get_template(n) for n in CLASS_NAMES
             if set(get_template(n).param_names) == set(keys)]
    if len(found) != 1:
        raise ValueError(f"parameters {sorted(keys)} match {len(found)} catalog classes; "
                         "pass cls")
    return found[0]


def param_error_pct(
    params_est: Mapping[str, float],
    params_gt: Mapping[str, float],
    cls: str | int | None = None,
) -> dict[str, float]:
    """Per-parameter size error in percent: |e - g| / g * 100.

    A parameter whose catalog range starts at 0 (fuel_tank's C, the length of the
    cylindrical section, which may be 0) is normalised by its range width instead:
    |e - g| / (hi - lo) * 100.  ``cls`` (name or id) defaults to the catalog class
    whose parameter names are exactly these (they are unique per class).
    """
    if set(params_est) != set(params_gt):
        raise ValueError(f"params_est has {sorted(params_est)}, params_gt {sorted(params_gt)}")
    tpl = _template_for(tuple(params_gt), cls)
    ranges = tpl.param_ranges
    if set(ranges) != set(params_gt):
        raise ValueError(f"{tpl.name} has parameters {sorted(ranges)}, got {sorted(params_gt)}")
    out = {}
    for name in tpl.param_names:
        e, g = float(params_est[name]), float(params_gt[name])
        lo, hi = ranges[name]
        denom = (hi - lo) if lo <= 0 else g
        if denom <= 0:
            raise ValueError(f"{tpl.name}.{name}: true value {g} gives no scale")
        out[name] = abs(e - g) / denom * 100.0
    return out
