"""The background of an orbital scene: hull panels, as planes in the world frame.

Open space gives no depth; hull panels are large planes.  One frame's planes are
found by Open3D's RANSAC ``segment_plane`` and taken for background when their
inliers cover more than any obstacle could (``large_enough``).  ``Background`` keeps
them across frames with where each was seen (the cells of a grid on the plane that its
inliers fell in), so that depth behind a background plane, where the plane was seen,
is background too: a panel is opaque, and what lies beyond it is the panel's own
stereo error.  A plane beyond which the camera sees much (``sees_through``) is no
panel at all but points of several things that happen to line up, and it explains
nothing, neither what lies on it nor what lies beyond it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from orbitsight.map.obstacles import ObstacleConfig


@dataclass(frozen=True)
class Plane:
    """A background plane n . x + d = 0 in the world frame."""

    normal: np.ndarray
    """(3,) float64 unit normal, world."""
    offset: float

    def distance(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) absolute distance of (N, 3) world points, metres."""
        return np.abs(points_world @ self.normal + self.offset)

    def same(self, other: Plane, cfg: ObstacleConfig) -> bool:
        """Whether ``other`` is this plane (``plane_merge_deg``, ``plane_merge_m``)."""
        c = float(self.normal @ other.normal)
        return (abs(c) > np.cos(np.radians(cfg.plane_merge_deg))
                and abs(self.offset - np.sign(c) * other.offset) < cfg.plane_merge_m)


def plane_band(range_m, cfg: ObstacleConfig):
    """A background plane's inlier distance at camera range ``range_m`` (scalar or
    array), metres: stereo noise grows with the square of the range."""
    return cfg.plane_distance_m + cfg.plane_distance_z2 * np.asarray(range_m) ** 2


def extents(points: np.ndarray) -> tuple[float, float]:
    """A flat point set's (N, 3) extents along its two principal directions, 5th to 95th
    percentile: (smaller, larger)."""
    if len(points) < 3:
        return 0.0, 0.0
    q = points - points.mean(axis=0)
    _, _, Vt = np.linalg.svd(q, full_matrices=False)
    c = q @ Vt[:2].T
    e = np.sort(np.percentile(c, 95, axis=0) - np.percentile(c, 5, axis=0))
    return float(e[0]), float(e[1])


def large_enough(area_m2: float, ext: tuple[float, float], cells: Callable[[], np.ndarray],
                 cfg: ObstacleConfig) -> bool:
    """Whether a plane's inliers, covering ``area_m2`` with these ``extents``, are more
    than any obstacle: ``plane_min_area_m2``; or ``plane_wide_area_m2`` spread
    ``plane_wide_m`` both ways; or one part of them, its cells ((K, 2) int on a
    ``2 * voxel_m`` grid on the plane, from ``cells()``) joined across gaps of up to
    ``plane_gap_m``, covering ``plane_wide_area_m2`` and spreading ``plane_long_m`` one
    way (a part: an obstacle plate and a few coplanar points of something else far
    from it are not long)."""
    if area_m2 >= cfg.plane_min_area_m2:
        return True
    if area_m2 < cfg.plane_wide_area_m2:
        return False
    if ext[0] >= cfg.plane_wide_m:
        return True
    if ext[1] < cfg.plane_long_m:
        return False
    cell_m = 2 * cfg.voxel_m
    part = largest_part(cells(), int(round(cfg.plane_gap_m / cell_m)))
    return (len(part) * cell_m ** 2 >= cfg.plane_wide_area_m2
            and extents(np.c_[part * cell_m, np.zeros(len(part))])[1] >= cfg.plane_long_m)


def largest_part(ij: np.ndarray, gap: int) -> np.ndarray:
    """The cells of (K, 2) int grid cells ``ij`` in their largest group of cells linked
    across gaps of up to ``gap`` cells (8-connected after a dilation by ``gap``)."""
    from scipy import ndimage

    ij = np.unique(np.asarray(ij, np.int64).reshape(-1, 2), axis=0)
    if len(ij) < 2:
        return ij
    lo = ij.min(axis=0)
    grid = np.zeros(tuple(ij.max(axis=0) - lo + 1), bool)
    grid[tuple((ij - lo).T)] = True
    if gap > 0:
        grid = ndimage.binary_dilation(grid, np.ones((2 * gap + 1,) * 2, bool))
    label, _ = ndimage.label(grid, np.ones((3, 3), bool))
    of = label[tuple((ij - lo).T)]
    return ij[of == np.argmax(np.bincount(of))]


def find_planes(points: np.ndarray, range_m: float,
                cfg: ObstacleConfig) -> list[tuple[Plane, np.ndarray]]:
    """Large planes in (N, 3) points of one frame, same frame as the points; ``range_m``
    (typical camera distance) sets the inlier distance.  Returns the planes large
    enough for background (``large_enough``), each with its inliers (voxel centres at
    ``2 * voxel_m``)."""
    import open3d as o3d

    o3d.utility.random.seed(0)  # RANSAC: the same frame gives the same planes
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd = pcd.voxel_down_sample(cfg.voxel_m * 2)
    cell_m2 = (cfg.voxel_m * 2) ** 2
    min_inliers = min(cfg.plane_min_area_m2, cfg.plane_wide_area_m2) / cell_m2
    thr = float(plane_band(range_m, cfg))
    planes = []
    for _ in range(cfg.max_planes):
        if len(pcd.points) < 3:
            break
        # probability 1: no early stop, which depends on thread timing (fit.support)
        model, inl = pcd.segment_plane(thr, 3, cfg.ransac_iterations, probability=1.0)
        n = np.asarray(model[:3], np.float64)
        s = np.linalg.norm(n)
        found = (Plane(n / s, float(model[3]) / s), np.asarray(pcd.points)[inl])
        area = len(inl) * cell_m2

        def cells(q: tuple[Plane, np.ndarray] = found) -> np.ndarray:
            return PlaneTrack.new(q[0]).ij(q[1], 2 * cfg.voxel_m)

        if len(inl) < min_inliers or not large_enough(area, extents(found[1]), cells, cfg):
            break
        planes.append(found)
        pcd = pcd.select_by_index(inl, invert=True)
    return planes


_KEY = np.int64(1) << 31


@dataclass(eq=False)
class PlaneTrack:
    """A plane seen in one frame or more, and where: the cells of a ``2 * voxel_m`` grid
    on it that its inliers fell in."""

    plane: Plane
    origin: np.ndarray
    """(3,) a point on the plane, the grid's origin."""
    basis: np.ndarray
    """(2, 3) orthonormal directions in the plane, the grid's axes."""
    cells: np.ndarray
    """(K,) sorted int64 keys of the cells seen."""
    on: int = 0
    """Depth points seen on the plane where it was seen, over the frames so far ..."""
    beyond: int = 0
    """... and beyond it, as the camera saw them (``Background.count``)."""
    _near_key: tuple[int, int] | None = field(default=None, repr=False)
    _near_cells: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def new(cls, plane: Plane) -> PlaneTrack:
        n = plane.normal
        a = np.eye(3)[int(np.argmin(np.abs(n)))]
        u = np.cross(n, a)
        u /= np.linalg.norm(u)
        return cls(plane, -plane.offset * n, np.stack([u, np.cross(n, u)]),
                   np.zeros(0, np.int64))

    def ij(self, points: np.ndarray, cell_m: float) -> np.ndarray:
        """(N, 2) int64 grid cells of (N, 3) world points projected onto the plane."""
        return np.floor((points - self.origin) @ self.basis.T / cell_m).astype(np.int64)

    def add(self, points: np.ndarray, cell_m: float) -> None:
        if len(points):
            ij = self.ij(points, cell_m)
            self.cells = np.union1d(self.cells, ij[:, 0] * _KEY + ij[:, 1])

    def covers(self, points: np.ndarray, cell_m: float, margin: int) -> np.ndarray:
        """(N,) bool: the world points whose projection lies within ``margin`` cells of
        a cell seen."""
        if not len(self.cells) or not len(points):
            return np.zeros(len(points), bool)
        near = self._near(margin)
        ij = self.ij(points, cell_m)
        keys = ij[:, 0] * _KEY + ij[:, 1]
        at = np.minimum(np.searchsorted(near, keys), len(near) - 1)
        return near[at] == keys

    def _near(self, margin: int) -> np.ndarray:
        """Sorted keys of the cells within ``margin`` cells of a cell seen; kept until
        the cells grow (they only grow: ``add``)."""
        key = (margin, len(self.cells))
        if self._near_key != key:
            d = np.arange(-margin, margin + 1, dtype=np.int64)
            shifts = (d[:, None] * _KEY + d[None, :]).ravel()
            self._near_cells = np.unique(self.cells[:, None] + shifts[None, :])
            self._near_key = key
        return self._near_cells


class Background:
    """The background planes of a recording so far, world frame, each with where it was
    seen."""

    count_stride = 4
    """``count`` looks at every 4th point (its cost is the map step's, per frame)."""

    def __init__(self, cfg: ObstacleConfig, planes: list[Plane] = ()):
        self.cfg = cfg
        self.tracks = [PlaneTrack.new(p) for p in planes]

    @property
    def cell_m(self) -> float:
        return 2 * self.cfg.voxel_m

    @property
    def planes(self) -> list[Plane]:
        """The background planes."""
        return [t.plane for t in self.tracks]

    def behind(self, points_world: np.ndarray, camera_world: np.ndarray,
               band: np.ndarray, seen: list[tuple[int, int]] = ()) -> np.ndarray:
        """(N,) bool: points beyond a background plane as the camera at (3,)
        ``camera_world`` sees it, by more than ``band`` (N,), where the plane was seen
        (``plane_behind_margin_m`` around its cells), if it is ``opaque`` (``seen``: this
        frame's ``count``, not yet observed)."""
        out = np.zeros(len(points_world), bool)
        seen = list(seen) + [(0, 0)] * (len(self.tracks) - len(seen))
        for t, (on, beyond) in zip(self.tracks, seen, strict=True):
            if not self.opaque(t, on, beyond):
                continue
            s = self._side(t, points_world, camera_world)
            if s is None:
                continue
            cand = ~out & (s < -band)
            if cand.any():
                out[cand] = t.covers(points_world[cand], self.cell_m, self._margin)
        return out

    @property
    def _margin(self) -> int:
        return int(np.ceil(self.cfg.plane_behind_margin_m / self.cell_m))

    def _side(self, t: PlaneTrack, points_world: np.ndarray,
              camera_world: np.ndarray) -> np.ndarray | None:
        """(N,) signed distance of the points to ``t``'s plane, positive on the camera's
        side; None when the camera lies in the plane and sees neither side."""
        if not len(t.cells):
            return None
        side = float(camera_world @ t.plane.normal + t.plane.offset)
        if abs(side) < self.cfg.plane_merge_m:
            return None
        return (points_world @ t.plane.normal + t.plane.offset) * np.sign(side)

    def opaque(self, t: PlaneTrack, on: int = 0, beyond: int = 0) -> bool:
        """Whether what lies beyond ``t``'s plane is its own error: depth was seen on it
        (over the frames observed, and ``on`` more from ``count``), and the camera does
        not see through it (``sees_through``)."""
        return t.on + on > 0 and not self.sees_through(t, on, beyond)

    def sees_through(self, t: PlaneTrack, on: int = 0, beyond: int = 0) -> bool:
        """Whether the camera sees through ``t``'s plane where it was seen: beyond it more
        than ``plane_behind_max_share`` of the depth points on it (over the frames
        observed, and ``on`` and ``beyond`` more from ``count``).  Such a plane is no
        surface and explains nothing; a plane never counted is taken for one."""
        on, beyond = t.on + on, t.beyond + beyond
        return beyond > self.cfg.plane_behind_max_share * on

    def count(self, points_world: np.ndarray, camera_world: np.ndarray,
              band: np.ndarray) -> list[tuple[int, int]]:
        """Per plane (``planes`` order): how many of one frame's (N, 3) world depth points
        lie within ``band`` (N,) of it and how many beyond it, where it was seen; for
        ``observe``.  Counted on every ``count_stride``-th point: only their ratio is
        used."""
        step = self.count_stride
        points_world, band = points_world[::step], np.asarray(band)[::step]
        out = []
        for t in self.tracks:
            s = self._side(t, points_world, camera_world)
            if s is None:
                out.append((0, 0))
                continue
            on, beyond = np.abs(s) < band, s < -band
            near = on | beyond
            cov = np.zeros(len(s), bool)
            cov[near] = t.covers(points_world[near], self.cell_m, self._margin)
            out.append((int(np.sum(on & cov)), int(np.sum(beyond & cov))))
        return out

    def explains(self, points_world: np.ndarray, camera_world: np.ndarray, band_m: float,
                 behind: bool = True) -> np.ndarray:
        """(N,) bool: world points within ``band_m`` of a background plane the camera
        does not see through or, with ``behind``, beyond one as seen from (3,)
        ``camera_world``, where it was seen."""
        band = np.full(len(points_world), band_m)
        on = np.zeros(len(points_world), bool)
        for t in self.tracks:
            if not self.sees_through(t):
                on |= t.plane.distance(points_world) < band
        if behind:
            on |= self.behind(points_world, camera_world, band)
        return on

    def observe(self, planes: list[tuple[Plane, np.ndarray]],
                seen: list[tuple[int, int]] = ()) -> None:
        """Add one frame's background planes with their inliers ((N, 3) world), then
        what ``count`` found in it of each plane of ``planes`` (property) as it is after
        they were added: the known ones, then those the frame added, in order (the
        order of ``residual_obstacles``' ``plane_seen``)."""
        for p, pts in planes:
            t = next((t for t in self.tracks if t.plane.same(p, self.cfg)), None)
            if t is None:
                t = PlaneTrack.new(p)
                self.tracks.append(t)
            t.add(pts, self.cell_m)
        for t, (on, beyond) in zip(self.tracks, seen, strict=False):
            t.on += on
            t.beyond += beyond
