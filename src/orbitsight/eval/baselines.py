"""The two baselines the replacing model is scored against, on the same frames.

(a) Direct reconstruction: the object's observed 3-D points themselves, which the
    paper calls noisy and incomplete (one side seen, holes where stereo fails).
(b) A fitted oriented bounding box of those points: the parallelepiped that
    PointVoxel-RCNN-style systems report and the paper criticises.

Both are compared by Chamfer distance with the true full model (lod 2) sampled
in the same frame.  Points are (N, 3) float64 metres, camera or world frame;
rows with NaN or inf (invalid depth) are dropped.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from orbitsight.eval.shape import (
    GT_LOD,
    N_SURFACE,
    directed_chamfer,
    model_surface,
    sample_surface,
)

#: Quantiles that define the robust extent of the points along an axis.
OBB_QUANTILES = (0.02, 0.98)
#: Points this far (fraction of the robust extent) beyond the quantiles still count.
OBB_GUARD = 0.05
#: Statistical outlier removal: neighbours and the cut in standard deviations.
SOR_NEIGHBOURS = 12
SOR_STD_RATIO = 3.0


def _points(p: np.ndarray, name: str = "points", min_n: int = 1) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3), got shape {a.shape}")
    a = a[np.all(np.isfinite(a), axis=1)]
    if len(a) < min_n:
        raise ValueError(f"{name}: {len(a)} finite points, need at least {min_n}")
    return a


def _remove_outliers(p: np.ndarray) -> np.ndarray:
    """Drop isolated points: mean k-NN distance beyond mean + SOR_STD_RATIO std."""
    k = min(SOR_NEIGHBOURS, len(p) - 1)
    if k < 2:
        return p
    d, _ = cKDTree(p).query(p, k=k + 1)
    m = d[:, 1:].mean(axis=1)
    keep = m <= m.mean() + SOR_STD_RATIO * m.std()
    return p[keep] if keep.sum() >= 4 else p


def _trim(local: np.ndarray) -> np.ndarray:
    """(N,) bool: points within OBB_GUARD of the per-axis quantile range (local frame)."""
    lo, hi = np.quantile(local, OBB_QUANTILES, axis=0)
    guard = OBB_GUARD * (hi - lo)
    return np.all((local >= lo - guard) & (local <= hi + guard), axis=1)


def _min_box_axes(p: np.ndarray) -> np.ndarray:
    """(3, 3) rows = axes of the minimal-volume box of p (Open3D, exact on clean data)."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    try:
        box = pc.get_minimal_oriented_bounding_box(robust=True)
    except RuntimeError:  # degenerate hull (all points on a line): principal axes
        _, _, vt = np.linalg.svd(p - p.mean(axis=0), full_matrices=False)
        return vt
    return np.asarray(box.R, dtype=np.float64).T


def obb_from_points(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Oriented bounding box of a noisy point set, robust to outliers.

    Isolated points are dropped (statistical outlier removal); points beyond the
    2-98 % quantile range (plus a guard of OBB_GUARD of it) along the principal
    axes are dropped; the orientation is the minimal-volume box of what is left
    (Open3D); each side spans the points within the guarded quantile range along
    it.  Returns (T_frame_box (4, 4): origin at the box centre, axes along its
    sides, right-handed; size (3,) metres, longest first).
    """
    p = _remove_outliers(_points(points, min_n=4))
    centre0 = np.median(p, axis=0)
    q = p - centre0
    _, _, vt = np.linalg.svd(q - q.mean(axis=0), full_matrices=False)
    keep = _trim(q @ vt.T)
    if keep.sum() >= 4:
        q = q[keep]
    frame = _min_box_axes(q)
    local = q @ frame.T
    inside = _trim(local)
    lo, hi = local[inside].min(axis=0), local[inside].max(axis=0)
    size = hi - lo
    order = np.argsort(-size, kind="stable")
    axes = frame[order]
    if np.linalg.det(axes) < 0:
        axes[2] = -axes[2]
    T = np.eye(4)
    T[:3, :3] = axes.T
    T[:3, 3] = centre0 + ((lo + hi) / 2) @ frame
    return T, size[order]


def box_surface(T_box: np.ndarray, size: np.ndarray, n: int = N_SURFACE,
                seed: int = 0) -> np.ndarray:
    """(n, 3) surface samples of a box of ``size`` placed by T_box (T_frame_box)."""
    size = np.maximum(np.asarray(size, dtype=np.float64), 1e-6)   # a flat box still samples
    box = trimesh.creation.box(extents=size, transform=np.asarray(T_box, dtype=np.float64))
    return sample_surface(box, n, seed)


def _scores(points: np.ndarray, surface_gt: np.ndarray) -> dict[str, float]:
    acc = directed_chamfer(points, surface_gt)
    comp = directed_chamfer(surface_gt, points)
    return {"chamfer": 0.5 * (acc + comp), "accuracy": acc, "completeness": comp}


def direct_reconstruction_chamfer(points: np.ndarray, surface_gt: np.ndarray) -> dict:
    """Baseline (a): the observed points scored against the true model's surface samples.

    points: (N, 3) the object's observed points; surface_gt: (M, 3) samples of the
    true full model in the same frame.  Returns metres: 'chamfer' (symmetric,
    as ``chamfer_distance``), 'accuracy' (points -> model: noise) and
    'completeness' (model -> points: what is missing).
    """
    return _scores(_points(points), _points(surface_gt, "surface_gt"))


def obb_chamfer(points: np.ndarray, surface_gt: np.ndarray, n: int = N_SURFACE,
                seed: int = 0) -> dict:
    """Baseline (b): the OBB of the observed points, its surface scored like (a).

    Returns the same keys as ``direct_reconstruction_chamfer`` plus 'T_box'
    (4, 4) and 'size' (3,) of the fitted box.
    """
    T_box, size = obb_from_points(points)
    out = _scores(box_surface(T_box, size, n, seed), _points(surface_gt, "surface_gt"))
    out.update(T_box=T_box, size=size)
    return out


def baseline_chamfers(
    points: np.ndarray,
    cls: str | int,
    params_gt: Mapping[str, float],
    T_gt: np.ndarray,
    n: int = N_SURFACE,
    seed: int = 0,
) -> dict:
    """Both baselines of one object against its true full model (lod 2) placed by T_gt.

    points: (N, 3) observed points; T_gt: (4, 4) T_frame_obj in the points' frame.
    Returns {'direct': {...}, 'obb': {...}} as the two functions above.
    """
    surface_gt = model_surface(cls, params_gt, T_gt, GT_LOD, n, seed)
    return {
        "direct": direct_reconstruction_chamfer(points, surface_gt),
        "obb": obb_chamfer(points, surface_gt, n, seed),
    }
