"""Shape errors: Chamfer distance between point sets and between placed replacing models.

Point sets are (N, 3) float64 in metres, all in one frame (camera or world);
``T_est`` / ``T_gt`` are (4, 4) T_frame_obj, mapping the template frame to it.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import trimesh
from scipy.spatial import cKDTree

#: Level of detail of the true model every shape error is measured against.
GT_LOD = 2
#: Default number of surface samples per model.
N_SURFACE = 3000


def _points(p: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise ValueError(f"{name} must be (N, 3) with N > 0, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} holds NaN or inf; drop invalid points first")
    return a


def _transform_T(T: np.ndarray, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be (4, 4), got shape {T.shape}")
    return T


def directed_chamfer(points_from: np.ndarray, points_to: np.ndarray) -> float:
    """Mean distance from each point of ``points_from`` to its nearest in ``points_to``, m."""
    a = _points(points_from, "points_from")
    b = _points(points_to, "points_to")
    d, _ = cKDTree(b).query(a, k=1)
    return float(d.mean())


def chamfer_distance(points_a: np.ndarray, points_b: np.ndarray) -> float:
    """Symmetric Chamfer distance, metres: the mean of the two directed mean NN distances.

    0.5 * (mean_a min_b |a - b| + mean_b min_a |a - b|); a copy shifted by a
    small d scores about d.
    """
    return 0.5 * (directed_chamfer(points_a, points_b) + directed_chamfer(points_b, points_a))


def sample_surface(mesh: trimesh.Trimesh, n: int = N_SURFACE, seed: int = 0) -> np.ndarray:
    """(n, 3) float64 points drawn uniformly by area on the mesh surface (deterministic)."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    pts, _ = trimesh.sample.sample_surface(mesh, int(n), seed=seed)
    return np.asarray(pts, dtype=np.float64)


def apply_T(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points mapped by the (4, 4) transform T."""
    T = _transform_T(T, "T")
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def model_surface(
    cls: str | int,
    params: Mapping[str, float],
    T: np.ndarray,
    lod: int = GT_LOD,
    n: int = N_SURFACE,
    seed: int = 0,
) -> np.ndarray:
    """(n, 3) surface samples of a catalog model at ``lod``, placed by T = T_frame_obj."""
    from orbitsight.catalog import get_template

    T = _transform_T(T, "T")
    mesh = get_template(cls).instantiate(params, lod).mesh()
    return apply_T(T, sample_surface(mesh, n, seed))


def model_chamfer(
    cls: str | int,
    params_est: Mapping[str, float],
    T_est: np.ndarray,
    params_gt: Mapping[str, float],
    T_gt: np.ndarray,
    lod_est: int = 2,
    n: int = N_SURFACE,
    seed: int = 0,
) -> float:
    """Chamfer distance (m) from the fitted replacing model to the true full model.

    The estimate is the template at ``params_est`` and ``lod_est`` placed by T_est,
    the truth the same class at ``params_gt``, lod 2, placed by T_gt; both (4, 4)
    T_frame_obj into the same frame.  n surface samples each, drawn with the same
    seed, so a perfect fit scores exactly 0 rather than the sampling floor.
    """
    est = model_surface(cls, params_est, T_est, lod_est, n, seed)
    gt = model_surface(cls, params_gt, T_gt, GT_LOD, n, seed)
    return chamfer_distance(est, gt)
