"""Stage 4d: pose hypotheses from the refined cloud alone (fewer than 3 keypoints).

The cloud's principal axes are matched to the template's (its mesh at the current
parameters, area-weighted face centres) under every proper signed permutation (24
rotations: the axis order and signs of a PCA frame are ambiguous).  Each rotation
gets the translation that puts the centroid of the template faces turned towards
the camera on the cloud's centroid (the cloud is the visible surface only).  The
hypotheses are scored by the robust SDF cost plus the keypoint distances, when
there are one or two keypoints; the best few are refined jointly by the caller.
"""

from __future__ import annotations

from functools import lru_cache
from itertools import permutations

import numpy as np
from scipy.spatial.transform import Rotation

from orbitsight.catalog import get_template
from orbitsight.eval.pose_error import rotation_error_deg
from orbitsight.fit.joint import JointConfig, _robust, robust_cost


@lru_cache(maxsize=64)
def _surface(class_name: str, key: tuple[float, ...]) -> tuple[np.ndarray, ...]:
    """(F, 3) face centres, (F, 3) unit normals, (F,) areas of the template mesh (lod 1)."""
    tpl = get_template(class_name)
    mesh = tpl.instantiate(dict(zip(tpl.param_names, key, strict=True)), lod=1).mesh()
    return (np.asarray(mesh.triangles_center, np.float64),
            np.asarray(mesh.face_normals, np.float64), np.asarray(mesh.area_faces, np.float64))


def _pca(points: np.ndarray, w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Weighted centroid (3,) and principal axes (3, 3), columns, largest first, det +1."""
    w = np.ones(len(points)) if w is None else w
    c = np.average(points, axis=0, weights=w)
    C = ((points - c) * w[:, None]).T @ (points - c) / w.sum()
    _, V = np.linalg.eigh(C)
    V = V[:, ::-1].copy()
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    return c, V


@lru_cache(maxsize=1)
def _signed_permutations() -> tuple[np.ndarray, ...]:
    """The 24 proper (det +1) signed permutation matrices."""
    out = []
    for perm in permutations(range(3)):
        for signs in np.ndindex(2, 2, 2):
            P = np.zeros((3, 3))
            P[np.arange(3), perm] = 1.0 - 2.0 * np.array(signs)
            if np.linalg.det(P) > 0:
                out.append(P)
    return tuple(out)


def visible_translation(class_name: str, params: dict[str, float], R: np.ndarray,
                        cloud_centroid: np.ndarray) -> np.ndarray:
    """t putting the centroid of the template faces that face the camera (at rotation R,
    seen along the ray to ``cloud_centroid``) on the cloud's centroid."""
    tpl = get_template(class_name)
    ctr, nrm, area = _surface(tpl.name, tuple(round(params[n], 4) for n in tpl.param_names))
    v = cloud_centroid / max(np.linalg.norm(cloud_centroid), 1e-9)
    facing = (nrm @ R.T) @ v < -0.1
    if not facing.any():
        facing = np.ones(len(ctr), bool)
    w = area[facing] * -((nrm[facing] @ R.T) @ v).clip(max=-0.1)  # projected area
    return cloud_centroid - R @ np.average(ctr[facing], axis=0, weights=w)


def cloud_hypotheses(
    class_name: str,
    params: dict[str, float],
    points_cam: np.ndarray,
    kp_cam: np.ndarray,
    kp_valid: np.ndarray,
    cfg: JointConfig | None = None,
    keep: int = 4,
    kp_scale_m: float = 0.05,
    kp_weight: float = 0.2,
    kp_ray_only: np.ndarray | None = None,
    score_points: np.ndarray | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Up to ``keep`` poses (R (3, 3), t (3,)) of the template from (N, 3) camera-frame
    points, best first; (k, 3) lifted keypoints where ``kp_valid`` add their distance
    to the score (for those where ``kp_ray_only`` is True: their distance from the
    ray through kp_cam's row).  ``score_points``: the points scored, when not all
    of ``points_cam`` (whose axes and centre place the hypotheses)."""
    cfg = JointConfig() if cfg is None else cfg
    tpl = get_template(class_name)
    pts = np.asarray(points_cam, np.float64)
    scored_pts = pts if score_points is None else score_points
    ctr, nrm, area = _surface(tpl.name, tuple(round(params[n], 4) for n in tpl.param_names))
    _, M = _pca(ctr, area)
    c_cloud, E = _pca(pts)
    scored = []
    for P in _signed_permutations():
        R = E @ P @ M.T
        t = visible_translation(tpl.name, params, R, c_cloud)
        cost = hypothesis_cost(tpl.name, R, t, params, scored_pts, kp_cam, kp_valid, cfg,
                               kp_scale_m, kp_weight, kp_ray_only)
        scored.append((cost, R, t))
    scored.sort(key=lambda s: s[0])
    kept: list[tuple[float, np.ndarray, np.ndarray]] = []
    for h in scored:
        if not any(_same_pose(h, k, tpl.symmetries) for k in kept):
            kept.append(h)
        if len(kept) == keep:
            break
    return [(R, t) for _, R, t in kept]


def tilted_starts(class_name: str, params: dict[str, float], R: np.ndarray,
                  cloud_centroid: np.ndarray, deg: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Four starts with the object's z axis (a continuous symmetry's axis) turned by
    ``deg`` towards +-x and +-y of R, each placed by ``visible_translation``: a dish seen
    from behind has its cloud's axes tilted by its boom, and from a start 7 degrees
    off the brief fit stays in a basin 7-12 degrees off with D too large."""
    out = []
    for axis in (R[:, 0], -R[:, 0], R[:, 1], -R[:, 1]):
        Rt = Rotation.from_rotvec(np.radians(deg) * axis).as_matrix() @ R
        out.append((Rt, visible_translation(class_name, params, Rt, cloud_centroid)))
    return out


def _same_pose(a: tuple, b: tuple, symmetries, deg: float = 1.0, m: float = 1e-3,
               rel_cost: float = 1e-6) -> bool:
    """Two scored hypotheses (cost, R, t) that are one pose under the class's symmetries
    at the same score: the dish's 24 signed permutations are 6 boresights, 4 times each,
    and 4 such copies used to fill every start a cloud-only fit refines."""
    (ca, Ra, ta), (cb, Rb, tb) = a, b
    return (abs(ca - cb) <= rel_cost * max(abs(ca), abs(cb), 1e-12)
            and float(np.linalg.norm(ta - tb)) <= m
            and rotation_error_deg(Ra, Rb, symmetries) <= deg)


def hypothesis_cost(class_name: str, R: np.ndarray, t: np.ndarray, params: dict[str, float],
                    points_cam: np.ndarray, kp_cam: np.ndarray, kp_valid: np.ndarray,
                    cfg: JointConfig, kp_scale_m: float = 0.05, kp_weight: float = 0.2,
                    kp_ray_only: np.ndarray | None = None) -> float:
    """Score of one pose: the points' mean soft-L1 signed distance (at most
    ``cfg.max_points`` of them) plus ``kp_weight`` times the keypoints' mean soft-L1
    distance (across the ray for those where ``kp_ray_only``)."""
    cost = robust_cost(class_name, R, t, params, points_cam, cfg)
    kv = np.flatnonzero(kp_valid)
    if len(kv):
        model_kp = get_template(class_name).keypoints_at(params)
        e = model_kp[kv] @ R.T + t - kp_cam[kv]
        if kp_ray_only is not None:
            ray = np.asarray(kp_ray_only, bool)[kv]
            u = kp_cam[kv][ray] / np.linalg.norm(kp_cam[kv][ray], axis=1, keepdims=True)
            e[ray] -= np.sum(e[ray] * u, axis=1, keepdims=True) * u
        d = np.linalg.norm(e, axis=1)
        cost += kp_weight * float(np.mean(_robust(d, kp_scale_m) ** 2))
    return cost


EXTENT_PARAMS: dict[str, tuple[tuple[str, int], ...]] = {"solar_panel": (("L", 0), ("W", 1))}
"""Cloud-only fits: parameters set to the cloud's extent along an object axis (the
signed distance of visible points cannot tell a plate larger than the one seen)."""


def extent_mask(class_name: str) -> np.ndarray:
    """(P,) bool: the parameters ``extents_from_cloud`` measures, template order."""
    tpl = get_template(class_name)
    names = {n for n, _ in EXTENT_PARAMS.get(tpl.name, ())}
    return np.array([n in names for n in tpl.param_names])


def extents_from_cloud(class_name: str, params: dict[str, float], R: np.ndarray, t: np.ndarray,
                       points_cam: np.ndarray, q: float = 0.01):
    """(params, t): ``EXTENT_PARAMS`` set to the (q, 1 - q) quantile extent of the
    (N, 3) points along their object axis (widened for the quantiles' cut), clipped
    to the catalog ranges, and t shifted so the template centre sits at the extent
    centre; unchanged for other classes.  Solar panel: only the points within 1 cm of
    the plate's thickness count (the hinge cylinder sticks out of it)."""
    tpl = get_template(class_name)
    spec = EXTENT_PARAMS.get(tpl.name, ())
    if not spec:
        return dict(params), t
    p = (np.asarray(points_cam, np.float64) - t) @ R
    if tpl.name == "solar_panel":
        p = p[np.abs(p[:, 2]) <= params["T"] / 2 + 0.01]
    if len(p) < 20:
        return dict(params), t
    out, shift = dict(params), np.zeros(3)
    for name, axis in spec:
        lo_q, hi_q = np.quantile(p[:, axis], [q, 1 - q])
        lo, hi = tpl.param_ranges[name]
        out[name] = float(np.clip((hi_q - lo_q) / (1 - 2 * q), lo, hi))
        shift[axis] = 0.5 * (lo_q + hi_q)
    return out, t + R @ shift

