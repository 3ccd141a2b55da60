"""Distance queries for trajectory planners: point distance and swept-sphere clearance.

    q = MapQuery(scene_map, lod=2)               # occupancy=True: the voxel map too
    d = q.distance(points_world)                 # (N,) metres, negative inside
    hit = q.swept_sphere(p0, p1, radius=0.05)    # hit.clearance, hit.point_world, hit.t

The distance is signed: positive outside, negative inside.  Replacing models use
their analytic signed distance (the minimum over the catalog primitives at the
lod: exact outside, a bound inside where parts overlap); obstacles the exact
distance to their convex hull (point-triangle outside, the largest face-plane
distance inside) or to their oriented box where the hull is missing.  Each is
1-Lipschitz, so the map's distance is too, and the swept-sphere search uses that:
an interval [a, b] of the segment with distances d_a, d_b cannot come closer than
(d_a + d_b - (b - a)) / 2, so intervals are split until none can beat the best
sample by more than ``tol`` -- nothing thin is skipped, however long the segment.

``occupancy=True`` adds the occupied voxels of the map's voxel map (cubes of
``VoxelConfig.voxel_m``, 3 cm: the background structure, the obstacles, and the
surfaces of detections stage 4 could not place, which are neither models nor
obstacles), at the distance to their union: exact near them, elsewhere never
above the exact one and at most 1.1 cm below it (``_Voxels``); ``nearest`` names
them ``OCCUPIED_ID``.  Off by default: stereo depth's spill around a target's
silhouette occupies voxels next to its model, so a grasp approach would see
clutter that is not there.  The voxel map is the ``SceneMap``'s ``free_space``:
``MapBuilder.scene()`` has it, and ``map.export.read_scene`` loads it from the
``occupancy.npz`` that ``orbitsight run`` writes beside scene.json.

``conservative=True`` subtracts each object's ``lod_margin`` (how far the full
model sticks out of the coarse one): the coarse lod then never over-estimates the
distance to the full-detail model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from orbitsight.catalog.primitives import Box, PrimitiveStack
from orbitsight.map.lod import (
    MapGeometryError,
    check_lod,
    lod_margin,
    object_model,
    object_pose,
    obstacle_box,
    obstacle_mesh_world,
    shown_lod,
)
from orbitsight.map.types import SceneMap

DEFAULT_TOL = 1e-4
"""Swept-sphere tolerance: the true minimum lies within this of the returned one, m."""

MAX_EVALUATIONS = 2_000_000
"""Cap on distance evaluations of one swept-sphere query."""

OCCUPIED_ID = 0
"""The map id ``MapQuery.nearest`` gives an occupied voxel (map ids start at 1)."""

_PAIRS_PER_CHUNK = 1_000_000
"""Point-triangle pairs evaluated at once (memory bound)."""


def _points(points, what: str = "points_world") -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{what} must have shape (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{what} must be finite")
    return p


def _point(p, what: str) -> np.ndarray:
    v = np.asarray(p, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be 3 finite numbers, got {np.asarray(p).tolist()}")
    return v


class _Hull:
    """Signed distance to a convex polytope given by its outward triangles (world)."""

    def __init__(self, mesh: trimesh.Trimesh):
        self.triangles = np.asarray(mesh.triangles, dtype=np.float64)
        n = np.cross(self.triangles[:, 1] - self.triangles[:, 0],
                     self.triangles[:, 2] - self.triangles[:, 0])
        norm = np.linalg.norm(n, axis=1)
        ok = norm > 1e-15
        self.triangles, n = self.triangles[ok], n[ok] / norm[ok, None]
        # orient outwards (the hull is convex: the centroid is inside every face)
        centre = self.triangles.reshape(-1, 3).mean(axis=0)
        flip = np.einsum("fk,fk->f", n, centre - self.triangles[:, 0]) > 0
        n[flip] *= -1.0
        self.normals, self.offsets = n, np.einsum("fk,fk->f", n, self.triangles[:, 0])

    def sdf(self, p: np.ndarray) -> np.ndarray:
        planes = p @ self.normals.T - self.offsets[None]
        inside = planes.max(axis=1)
        out = np.empty(len(p))
        outside = inside > 0
        out[~outside] = inside[~outside]
        q = p[outside]
        F = len(self.triangles)
        step = max(1, _PAIRS_PER_CHUNK // max(F, 1))
        dist = np.empty(len(q))
        for i in range(0, len(q), step):
            qq = q[i:i + step]
            tri = np.broadcast_to(self.triangles[None], (len(qq), F, 3, 3)).reshape(-1, 3, 3)
            pts = np.repeat(qq, F, axis=0)
            c = trimesh.triangles.closest_point(tri, pts)
            dist[i:i + step] = np.linalg.norm(c - pts, axis=1).reshape(len(qq), F).min(axis=1)
        out[outside] = dist
        return out


class _OrientedBox:
    """Signed distance to an oriented box (world)."""

    def __init__(self, T_world_box: np.ndarray, size: np.ndarray):
        self.R, self.t = T_world_box[:3, :3], T_world_box[:3, 3]
        self.box = Box(np.maximum(size, 1e-9), np.zeros(3))

    def sdf(self, p: np.ndarray) -> np.ndarray:
        return self.box.sdf((p - self.t) @ self.R)


class _Voxels:
    """Signed distance to the union of the occupied voxels (cubes of half-edge h),
    from their ``K`` nearest centres: min(exact, d_K - h sqrt 3), where d_K is the
    K-th centre's distance.  A cube past the K-th is at least d_K - h sqrt 3 away,
    so this never exceeds the exact distance, equals it wherever the K nearest hold
    the nearest cube (near a surface), falls short by at most (sqrt 3 - 1) h
    elsewhere, and is 1-Lipschitz (a minimum of two such functions)."""

    K = 8

    def __init__(self, centres: np.ndarray, voxel_m: float):
        from scipy.spatial import cKDTree

        self.centres, self.h = np.asarray(centres, np.float64), 0.5 * float(voxel_m)
        self.tree = cKDTree(self.centres)

    def sdf(self, p: np.ndarray) -> np.ndarray:
        k = min(self.K, len(self.centres))
        dc, idx = self.tree.query(p, k=k)
        dc, idx = dc.reshape(len(p), k), idx.reshape(len(p), k)
        q = np.abs(p[:, None, :] - self.centres[idx]) - self.h
        box = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)
        best = box.min(axis=1)
        if k < len(self.centres):
            best = np.minimum(best, dc[:, -1] - self.h * np.sqrt(3.0))
        return best


class _PlacedModel:
    """Signed distance to a replacing model placed by T_world_obj."""

    def __init__(self, stack: PrimitiveStack, T_world_obj: np.ndarray, margin: float):
        self.stack, self.R, self.t, self.margin = stack, T_world_obj[:3, :3], \
            T_world_obj[:3, 3], margin

    def sdf(self, p: np.ndarray) -> np.ndarray:
        return self.stack.sdf((p - self.t) @ self.R) - self.margin


@dataclass(frozen=True)
class SweptSphere:
    """The closest approach of a sphere moved along a segment p0 -> p1."""

    clearance: float
    """min over the segment of (map distance - radius), metres; inf for an empty map."""
    point_world: np.ndarray
    """(3,) float64 sphere centre on the segment where the minimum is reached, world."""
    t: float
    """Its parameter on the segment, p0 + t (p1 - p0), t in [0, 1]."""
    clearance_lower_bound: float
    """Guaranteed lower bound on the true minimum: clearance - tol or tighter."""
    evaluations: int
    """Distance evaluations spent."""


class MapQuery:
    """A map's geometry at one lod, cached for repeated distance queries."""

    def __init__(self, scene: SceneMap, lod: int = 2, conservative: bool = False,
                 occupancy: bool = False):
        self.lod = check_lod(lod)
        self.items: list = []
        self.ids: list[int] = []
        if occupancy:
            vox = scene.free_space
            if vox is None:
                raise MapGeometryError("occupancy=True needs the map's voxel map "
                                       "(scene.free_space), and this map has none")
            centres = vox.occupied_points()
            if len(centres):
                self.items.append(_Voxels(centres, vox.cfg.voxel_m))
                self.ids.append(OCCUPIED_ID)
        for obj in scene.objects:
            lod = shown_lod(obj, self.lod)
            model = object_model(obj, lod)
            stack = PrimitiveStack.from_primitives(p.primitive for p in model.parts)
            margin = lod_margin(obj, lod) if conservative else 0.0
            self.items.append(_PlacedModel(stack, object_pose(obj), margin))
            self.ids.append(int(obj.id))
        for obs in scene.obstacles:
            faces = np.asarray(obs.hull_faces).reshape(-1, 3)
            if len(faces) >= 4:
                self.items.append(_Hull(obstacle_mesh_world(obs)))
            else:
                self.items.append(_OrientedBox(*obstacle_box(obs)))
            self.ids.append(int(obs.id))

    def nearest(self, points_world) -> tuple[np.ndarray, np.ndarray]:
        """(N,) signed distances and (N,) int64 map id of the nearest item (-1: empty map)."""
        p = _points(points_world)
        if not self.items:
            return np.full(len(p), np.inf), np.full(len(p), -1, np.int64)
        d = np.stack([it.sdf(p) for it in self.items])
        k = np.argmin(d, axis=0)
        return d[k, np.arange(len(p))], np.asarray(self.ids, np.int64)[k]

    def distance(self, points_world) -> np.ndarray:
        """(N,) signed distance from each point (N, 3) to the nearest surface; inf if empty."""
        return self.nearest(points_world)[0]

    def swept_sphere(self, p0, p1, radius: float, tol: float = DEFAULT_TOL) -> SweptSphere:
        """Closest approach of a sphere of ``radius`` moved from p0 to p1 (world, metres)."""
        a, b = _point(p0, "p0"), _point(p1, "p1")
        r, tol = float(radius), float(tol)
        if not np.isfinite(r) or r < 0:
            raise ValueError(f"radius must be a non-negative finite number, got {radius!r}")
        if not np.isfinite(tol) or tol <= 0:
            raise ValueError(f"tol must be a positive finite number, got {tol!r}")
        if not self.items:
            return SweptSphere(np.inf, a.copy(), 0.0, np.inf, 0)
        length = float(np.linalg.norm(b - a))
        if length == 0.0:
            d = float(self.distance(a[None])[0])
            return SweptSphere(d - r, a.copy(), 0.0, d - r, 1)
        u = (b - a) / length

        def dist(s: np.ndarray) -> np.ndarray:
            return self.distance(a[None] + s[:, None] * u[None])

        s = np.linspace(0.0, length, 9)
        d = dist(s)
        evals = len(s)
        k = int(np.argmin(d))
        best_s, best_d = float(s[k]), float(d[k])
        lo, hi, dlo, dhi = s[:-1], s[1:], d[:-1], d[1:]
        bound = best_d
        while len(lo):
            lb = 0.5 * (dlo + dhi - (hi - lo))
            keep = lb < best_d - tol
            if (~keep).any():
                bound = min(bound, float(lb[~keep].min()))
            lo, hi, dlo, dhi = lo[keep], hi[keep], dlo[keep], dhi[keep]
            if not len(lo):
                break
            if evals + len(lo) > MAX_EVALUATIONS:
                raise MapGeometryError(f"swept sphere: more than {MAX_EVALUATIONS} distance "
                                       f"evaluations for tol {tol:g} m over {length:.3f} m; "
                                       f"raise tol")
            mid = 0.5 * (lo + hi)
            dm = dist(mid)
            evals += len(mid)
            k = int(np.argmin(dm))
            if dm[k] < best_d:
                best_s, best_d = float(mid[k]), float(dm[k])
            lo, hi = np.concatenate([lo, mid]), np.concatenate([mid, hi])
            dlo, dhi = np.concatenate([dlo, dm]), np.concatenate([dm, dhi])
        bound = min(bound, best_d)
        return SweptSphere(best_d - r, a + best_s * u, best_s / length, bound - r, evals)


def distance_to_point(scene: SceneMap, points_world, lod: int = 2,
                      occupancy: bool = False) -> np.ndarray:
    """(N,) signed distance (m, negative inside) from points (N, 3) to the map's surfaces."""
    return MapQuery(scene, lod, occupancy=occupancy).distance(points_world)


def swept_sphere_distance(scene: SceneMap, p0, p1, radius: float, lod: int = 2,
                          tol: float = DEFAULT_TOL, occupancy: bool = False) -> SweptSphere:
    """Closest approach of a sphere moved along p0 -> p1; see ``MapQuery.swept_sphere``."""
    return MapQuery(scene, lod, occupancy=occupancy).swept_sphere(p0, p1, radius, tol)
