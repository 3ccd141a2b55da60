"""Obstacles kept in the map: per-frame clusters fused across frames.

An observation joins every map obstacle it overlaps (a share of its points within
``merge_m`` of the obstacle's points); joined obstacles merge.  Points are
voxel-downsampled after each merge, each voxel counting the frames whose points fell
in it (a depth sensor's frame counts as confirmation at once).  Before a frame's
observations join, the frame's depth carves the map: a kept point that the camera now
sees through (depth well beyond it all around its pixel) is gone, so an obstacle that
moves leaves no trail, while one out of view or hidden keeps its points; before that,
an obstacle seen to have moved since its reference view (ICP) moves its points with it
(``ObstacleMap.follow``), so a moving obstacle's frames add up.  At output,
voxels fewer than ``min_support`` stereo frames saw are dropped (stereo's errors move
with the viewpoint), points within a margin of a map target's surface are dropped (a
target is never reported as an obstacle), obstacles that touch (points within
``merge_m``) are reported as one, and one whose points left fall apart (parts more than
``merge_m`` apart: stereo scatter, seen in too few frames to be kept, had joined two
obstacles) as its parts of at least ``min_points``; then each obstacle gets its
oriented box (PCA) and convex hull (Qhull), world frame.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from orbitsight.camera import invert_transform, project, transform_points
from orbitsight.map.obstacles import ObstacleObservation, explained_by_models
from orbitsight.map.types import MapObject, MapObstacle


@dataclass(frozen=True)
class ObstacleMapConfig:
    """Fusion of obstacle observations across frames."""

    merge_m: float = 0.04
    """Points closer than this to a map obstacle's points are on it."""
    merge_fraction: float = 0.2
    """An observation joins an obstacle when this share of its points is on it."""
    voxel_m: float = 0.01
    """Voxel size of the kept points."""
    max_points: int = 4000
    """The voxel grows until an obstacle keeps at most this many points."""
    min_observations: int = 2
    """Obstacles seen in fewer frames do not enter the output map."""
    min_support: int = 5
    """At output, an obstacle keeps only the voxels that points of at least this many
    stereo frames fell in (each frame counts once per voxel as it joins; voxels merged
    when obstacles merge or the voxel grows add their counts).  Stereo's errors move
    with the viewpoint and true surfaces do not (docs/map.md, *The obstacle layer*:
    on the five dev stereo runs 3 found 7 of their 10 obstacles, 5 found 8, 8 found 7).
    A sensor frame counts this much at once: its depth needs no confirmation, and a
    moving obstacle's newest points, which no earlier frame saw there, stay (map92003d's
    rotating tool went from 89 to 58 % of its surface covered when they had to wait)."""
    min_points: int = 20
    """Obstacles, and parts of one, with fewer points (after removing target surfaces)
    are dropped."""
    touch_points: int = 3
    """At output, map obstacles with at least this many points within ``merge_m`` of
    each other are one obstacle: pieces of one object that no single frame saw
    together (a stereo blanket in two parts that never joined: 3 cm apart)."""
    target_margin_m: float = 0.02
    """Obstacle points this close to a map target's surface belong to the target."""
    carve: bool = True
    """Remove kept points that a later frame sees through (``ObstacleMap.carve``)."""
    carve_margin_m: float = 0.05
    """A point is seen through when the depth around its pixel lies this much ..."""
    carve_margin_z2: float = 0.01
    """... plus this times z^2 beyond it (stereo noise grows with the square of the range)."""
    carve_window_px: int = 2
    """... everywhere within this many pixels of its pixel, all with depth (so a point
    at a silhouette, or over a hole in stereo depth, is kept)."""
    follow: bool = True
    """Follow an obstacle that moves (``ObstacleMap.follow``): when a frame's
    observation lies where its map obstacle has moved to, the kept points move with it,
    so the frames' support adds up on the obstacle and not on the voxels it passed."""
    follow_min_m: float = 0.005
    """A motion is taken only when it moves the observation's points this much (median)
    ..."""
    follow_max_m: float = 0.02
    """... and at most this much per frame since the obstacle's reference view ..."""
    follow_max_deg: float = 3.0
    """... turning it at most this much per frame (what the map can follow: a loose
    object drifting; the generator's move at most 4 mm and 1.4 degrees a frame) ..."""
    follow_inlier_m: float = 0.01
    """... and when it puts at least ``follow_fraction`` of the observation's points
    within this distance of the reference view's ..."""
    follow_fraction: float = 0.5
    """... and ``follow_gain`` more of them than no motion does."""
    follow_gain: float = 0.15
    """See ``follow_inlier_m``."""
    follow_skipped_px: int = 10
    """``MapBuilder`` does not follow an observation that touches a detection the
    frame's fit did not place (in 3-D, as a target's fringe does: ``ObstacleConfig``'s
    ``fringe_gap_m``, with that detection's depth within this many pixels of it): a
    moving target that could not be placed carries its fringe along, and following
    would confirm it (f693701's moving fuel tank, never placed with stereo: a 26 cm
    sliver of it, followed through three motions, became a map obstacle)."""
    follow_stale_frames: int = 8
    """A reference view this many frames old that no motion was found against is
    replaced by the frame's observation: an obstacle that has not moved is compared
    with a recent view, so the per-frame limits never add up to a large motion."""


def voxel_downsample(points: np.ndarray, voxel_m: float, max_points: int) -> np.ndarray:
    """(M, 3) centroids of the occupied voxels of (N, 3) points; the voxel doubles until
    at most ``max_points`` remain."""
    return voxel_support(points, np.ones(len(points)), voxel_m, max_points)[0]


def voxel_support(points: np.ndarray, support: np.ndarray, voxel_m: float,
                  max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """``voxel_downsample`` that also sums a per-point ``support`` (N,) over each voxel:
    ((M, 3) centroids, (M,) sums)."""
    p = np.asarray(points, np.float64)
    w = np.asarray(support, np.float64)
    while True:
        keys = np.floor(p / voxel_m).astype(np.int64)
        _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        inv = inv.ravel()
        sums = np.zeros((len(counts), 3))
        np.add.at(sums, inv, p)
        out = sums / counts[:, None]
        if len(out) <= max_points:
            return out, np.bincount(inv, weights=w, minlength=len(counts))
        voxel_m *= 2


def oriented_box(points: np.ndarray, step_deg: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Oriented bounding box of (N, 3) points: (T_world_box (4, 4), size (3,)).

    PCA gives the axes; since PCA is ambiguous for near-round sections (a cube's
    axes can come out at 45 degrees), the box is then turned about each principal
    axis in ``step_deg`` steps and the smallest volume kept.  Right-handed axes; the
    centre is the middle of the points' extent."""
    p = np.asarray(points, np.float64)
    if len(p) == 0:
        raise ValueError("oriented_box needs at least one point")
    c = p.mean(axis=0)
    R = np.eye(3)
    if len(p) >= 3:
        _, _, Vt = np.linalg.svd(p - c, full_matrices=False)
        if Vt.shape == (3, 3):
            R = Vt.T
    if np.linalg.det(R) < 0:
        R[:, 2] *= -1
    q0 = p - c
    best, best_vol = R, np.inf
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        for t in np.radians(np.arange(0.0, 90.0, step_deg)):
            Rk = R.copy()
            Rk[:, i] = np.cos(t) * R[:, i] + np.sin(t) * R[:, j]
            Rk[:, j] = -np.sin(t) * R[:, i] + np.cos(t) * R[:, j]
            q = q0 @ Rk
            vol = float(np.prod(q.max(axis=0) - q.min(axis=0) + 1e-9))
            if vol < best_vol - 1e-15:
                best, best_vol = Rk, vol
    q = q0 @ best
    lo, hi = q.min(axis=0), q.max(axis=0)
    T = np.eye(4)
    T[:3, :3] = best
    T[:3, 3] = c + best @ ((lo + hi) / 2)
    return T, hi - lo


def convex_hull(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of (N, 3) points: (vertices (V, 3), faces (F, 3) int64, outward).

    Flat or collinear sets get Qhull's joggle ('QJ'); fewer than 4 points give no faces."""
    p = np.asarray(points, np.float64)
    if len(p) < 4:
        return p.copy(), np.zeros((0, 3), np.int64)
    try:
        hull = ConvexHull(p)
    except QhullError:
        hull = ConvexHull(p, qhull_options="QJ")
    used = np.unique(hull.simplices)
    remap = np.full(len(p), -1, np.int64)
    remap[used] = np.arange(len(used))
    verts, faces = p[used], remap[hull.simplices].astype(np.int64)
    centre = verts.mean(axis=0)
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3 - centre) < 0
    faces[flip] = faces[flip][:, ::-1]
    return verts, faces


@dataclass
class _Entry:
    id: int
    points: np.ndarray
    support: np.ndarray
    """(M,) frames whose points fell in each kept voxel (``min_support``)."""
    frames: set[int] = field(default_factory=set)
    signs: set[str] = field(default_factory=set)
    anchor: np.ndarray | None = None
    """(K, 3) its reference view: an observation that joined it, voxel-downsampled, at
    the pose its points are in (``follow``: the first, then the one of its latest
    motion)."""
    anchor_frame: int = -1
    """The frame of ``anchor``."""


class ObstacleMap:
    """The obstacles seen so far, in the world frame."""

    def __init__(self, cfg: ObstacleMapConfig = ObstacleMapConfig(),
                 ids: itertools.count | None = None):
        self.cfg = cfg
        self.entries: list[_Entry] = []
        self._ids = ids if ids is not None else itertools.count(1)
        self._part_ids: dict[tuple[int, int], int] = {}

    def _hits(self, points: np.ndarray) -> list[_Entry]:
        """The map obstacles that (N, 3) observed points are on (``merge_fraction``)."""
        return [e for e in self.entries
                if _overlap(e.points, points, self.cfg.merge_m) >= self.cfg.merge_fraction]

    def carve(self, T_world_cam: np.ndarray, K: np.ndarray, dist: np.ndarray,
              depth: np.ndarray) -> int:
        """Drop the kept points that this frame's camera sees through; returns how many.

        depth: (H, W) left-camera z, NaN where invalid.  A point is seen through when
        every pixel within ``carve_window_px`` of its projection has depth, and all of
        it lies more than the margin beyond the point.  Obstacles left without points
        leave the map."""
        if not self.entries:
            return 0
        h, w = depth.shape
        r = self.cfg.carve_window_px
        # the window's minimum depth; a pixel without depth counts as 0, so any hole in
        # the window stops the carving there
        z = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
        zmin = cv2.erode(z, np.ones((2 * r + 1, 2 * r + 1), np.uint8),
                         borderType=cv2.BORDER_CONSTANT, borderValue=0.0)
        T_cam_world = invert_transform(T_world_cam)
        removed = 0
        for e in list(self.entries):
            pc = transform_points(T_cam_world, e.points)
            uv = project(K, dist, pc)
            ok = np.isfinite(uv).all(axis=1)
            ok[ok] = ((uv[ok] >= -0.5) & (uv[ok] < np.array([w, h]) - 0.5)).all(axis=1)
            u, v = np.rint(uv[ok]).astype(np.int64).T
            margin = self.cfg.carve_margin_m + self.cfg.carve_margin_z2 * pc[ok, 2] ** 2
            gone = np.zeros(len(pc), bool)
            gone[ok] = zmin[v, u] > pc[ok, 2] + margin
            removed += self._remove(e, gone)
        return removed

    def drop(self, explained: Callable[[np.ndarray], np.ndarray]) -> int:
        """Drop the kept points that ``explained`` ((N, 3) world -> (N,) bool) marks,
        as the background does once it is known (``Background.explains``); returns how
        many.  Obstacles left without points leave the map."""
        return sum(self._remove(e, explained(e.points)) for e in list(self.entries))

    def _remove(self, e: _Entry, gone: np.ndarray) -> int:
        """Drop the ``gone`` (M,) points of entry ``e`` (and ``e`` when none is left)."""
        if gone.any():
            e.points, e.support = e.points[~gone], e.support[~gone]
            if len(e.points) == 0:
                self.entries.remove(e)
        return int(gone.sum())

    def follow(self, frame: int, observations: list[ObstacleObservation]) -> int:
        """Move the map obstacles that have moved; returns how many moved.

        An observation that overlaps exactly one map obstacle (as ``update`` joins them)
        is registered to the obstacle's reference view (point-to-point ICP, Open3D);
        a motion within the per-frame limits that clearly improves the fit
        (``follow_*``) moves the obstacle's points, and this frame's observation becomes
        its reference view.  Call before ``carve``: points of where the obstacle was
        that the frame now sees through would otherwise be gone before they moved."""
        if not self.cfg.follow or not self.entries:
            return 0
        moved = 0
        for ob in observations:
            if len(ob.points_world) < self.cfg.min_points:
                continue
            hits = self._hits(ob.points_world)
            if len(hits) != 1 or hits[0].anchor is None:
                continue
            e = hits[0]
            M = _rigid_motion(e.anchor, ob.points_world, frame - e.anchor_frame, self.cfg)
            if M is not None:
                e.points = transform_points(M, e.points)
                moved += 1
            if M is not None or frame - e.anchor_frame >= self.cfg.follow_stale_frames:
                e.anchor = None  # this frame's observation, as it joins
        return moved

    def update(self, frame: int, observations: list[ObstacleObservation],
               support: float = 1.0) -> list[int]:
        """Fuse one frame's obstacle observations; returns the map id each went to.

        support: what this frame adds to each voxel its points fall in (``min_support``
        at output); ``MapBuilder`` gives sensor depth ``min_support`` at once."""
        out = []
        for ob in observations:
            if len(ob.points_world) == 0:
                out.append(-1)
                continue
            hits = self._hits(ob.points_world)
            if hits:
                keep = hits[0]
                for e in hits[1:]:
                    keep.points = np.vstack([keep.points, e.points])
                    keep.support = np.concatenate([keep.support, e.support])
                    keep.frames |= e.frames
                    keep.signs |= e.signs
                    self.entries.remove(e)
            else:
                keep = _Entry(next(self._ids), np.zeros((0, 3)), np.zeros(0))
                self.entries.append(keep)
            # this frame counts once in each voxel its points fall in
            new = voxel_downsample(ob.points_world, self.cfg.voxel_m, np.inf)
            weights = np.concatenate([keep.support, np.full(len(new), float(support))])
            keep.points, keep.support = voxel_support(np.vstack([keep.points, new]), weights,
                                                      self.cfg.voxel_m, self.cfg.max_points)
            keep.frames.add(frame)
            keep.signs.add(ob.sign)
            if keep.anchor is None or len(hits) > 1:
                keep.anchor, keep.anchor_frame = new, frame
            out.append(keep.id)
        return out

    def obstacles(self, targets: list[MapObject] = ()) -> list[MapObstacle]:
        """The map's obstacles, without points on the ``targets``' surfaces; touching
        ones are reported as one (under the smallest id; the map's entries stay apart),
        and one whose points fall apart as its parts (the largest under its id, the
        others under new ids, the same on every call), each with the frames of the
        whole."""
        kept = []
        for e in self.entries:
            if len(e.frames) < self.cfg.min_observations:
                continue
            pts = e.points[e.support >= self.cfg.min_support]
            if targets:
                pts = pts[~explained_by_models(pts, list(targets), self.cfg.target_margin_m)]
            if len(pts):
                kept.append((e, pts))
        out = []
        for group in _touching(kept, self.cfg.merge_m, self.cfg.touch_points):
            entries = [kept[i][0] for i in group]
            pts = np.vstack([kept[i][1] for i in group])
            if len(group) > 1:
                pts = voxel_downsample(pts, self.cfg.voxel_m, self.cfg.max_points)
            frames = set().union(*(e.frames for e in entries))
            first = min(e.id for e in entries)
            for k, part in enumerate(_parts(pts, self.cfg.merge_m)):
                if len(part) < self.cfg.min_points:
                    break  # the parts come largest first
                q = pts[part]
                T, size = oriented_box(q)
                hv, hf = convex_hull(q)
                out.append(MapObstacle(id=first if k == 0 else self._part_id(first, k),
                                       points=q, T_world_box=T, size=size, hull_vertices=hv,
                                       hull_faces=hf, observations=len(frames),
                                       first_frame=min(frames), last_frame=max(frames)))
        return out

    def _part_id(self, first: int, k: int) -> int:
        """The map id of the ``k``-th part (k >= 1) of the obstacle with id ``first``:
        a new id from the map's sequence, the same on every call."""
        key = (first, k)
        if key not in self._part_ids:
            self._part_ids[key] = next(self._ids)
        return self._part_ids[key]


def _overlap(points: np.ndarray, obs: np.ndarray, dist_m: float) -> float:
    """The share of ``obs`` (N, 3) within ``dist_m`` of ``points`` (M, 3)."""
    d, _ = cKDTree(points).query(obs, k=1, distance_upper_bound=dist_m)
    return float(np.isfinite(d).mean())


def _rigid_motion(anchor: np.ndarray, obs: np.ndarray, frames: int,
                  cfg: ObstacleMapConfig) -> np.ndarray | None:
    """(4, 4) world-frame motion that carries an obstacle's reference view ``anchor``
    (K, 3), ``frames`` frames old, onto an observation ``obs`` (N, 3) of it, or None
    when there is no clear motion within the limits (``ObstacleMapConfig.follow_*``)."""
    import open3d as o3d

    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(obs))
    src = src.voxel_down_sample(cfg.voxel_m)
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(anchor))
    est = o3d.pipelines.registration.TransformationEstimationPointToPoint()
    crit = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=30)
    T = np.eye(4)
    for r in (cfg.merge_m, cfg.merge_m / 2, cfg.merge_m / 4):  # coarse to fine
        T = o3d.pipelines.registration.registration_icp(src, dst, r, T, est, crit).transformation
    q = np.asarray(src.points)
    moved = transform_points(T, q)
    shift = float(np.median(np.linalg.norm(moved - q, axis=1)))
    turn = np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1.0, 1.0)))
    n = max(frames, 1)
    if not cfg.follow_min_m <= shift <= cfg.follow_max_m * n or turn > cfg.follow_max_deg * n:
        return None
    before, after = (_overlap(anchor, x, cfg.follow_inlier_m) for x in (q, moved))
    if after < cfg.follow_fraction or after - before < cfg.follow_gain:
        return None
    return invert_transform(np.asarray(T))


def _parts(points: np.ndarray, dist_m: float) -> list[np.ndarray]:
    """Index arrays of the parts of (N, 3) ``points`` that lie more than ``dist_m`` apart
    (single linkage), largest first."""
    tree = cKDTree(points)
    pairs = tree.query_pairs(dist_m, output_type="ndarray")
    n = len(points)
    _, label = connected_components(
        coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)),
        directed=False)
    parts = [np.flatnonzero(label == c) for c in np.unique(label)]
    return sorted(parts, key=len, reverse=True)


def _touching(kept: list, dist_m: float, min_pairs: int) -> list[list[int]]:
    """Groups (indices into ``kept``, in order) of the obstacles linked by at least
    ``min_pairs`` points within ``dist_m`` of the other's points."""
    n = len(kept)
    trees = [cKDTree(p) for _, p in kept]
    links = [(i, j) for i in range(n) for j in range(i + 1, n)
             if np.isfinite(trees[i].query(kept[j][1], k=1,
                                           distance_upper_bound=dist_m)[0]).sum() >= min_pairs]
    i, j = np.array(links, np.int64).reshape(-1, 2).T
    _, label = connected_components(coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)),
                                    directed=False)
    return [np.flatnonzero(label == c).tolist() for c in np.unique(label)]
