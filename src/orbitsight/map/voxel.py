"""Stage 5c: a sparse log-odds occupancy voxel map, so that free space is known.

Why not a TSDF: a TSDF (Open3D's VoxelBlockGrid or ScalableTSDFVolume, both run
on the CPU here) allocates voxels only within its truncation band around
surfaces, so it cannot tell free space a metre in front of a panel from space
never seen; a planner needs exactly that.  This map casts a ray through every
``pixel_step``-th pixel with depth: the voxels along the ray before the surface
are observed free, the voxel of the surface point occupied (OctoMap's update:
log-odds added and clamped).  Pixels of recognised targets carve free space but
do not mark occupancy (the targets are in the map as replacing models), so the
occupied voxels are the obstacles and the background.  Pixels without depth
(open space, textureless surfaces) leave their rays unknown.

Voxels are stored sparsely: a sorted int64 array of packed voxel keys and their
log-odds (21 bits per axis, so +-10 km at 1 cm).
"""

from __future__ import annotations

import io
import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from orbitsight.camera import transform_points
from orbitsight.errors import OrbitsightError

_BITS = 21
_OFF = 1 << (_BITS - 1)


@dataclass(frozen=True)
class VoxelConfig:
    """Resolution and update of the occupancy voxel map."""

    voxel_m: float = 0.03
    """Voxel edge, metres."""
    pixel_step: int = 10
    """One ray per this many pixels in each image direction (64 x 48 rays at 640x480:
    at 3 m neighbouring rays are 6 cm apart, two voxels)."""
    max_range_m: float = 3.5
    """Depths beyond this are not integrated."""
    min_range_m: float = 0.1
    """Depths nearer than this are not integrated."""
    hit: float = 0.85
    """Log-odds added to the voxel of a surface point."""
    miss: float = -0.4
    """Log-odds added to a voxel a ray passes through."""
    clamp: tuple[float, float] = (-2.0, 3.5)
    """Log-odds bounds (lets the map change its mind about moved things)."""
    free_below: float = -0.7
    """A voxel is free below this log-odds (two misses and more)."""
    occupied_above: float = 0.5
    """A voxel is occupied above this log-odds."""


def pack_keys(ijk: np.ndarray) -> np.ndarray:
    """(N, 3) int voxel indices -> (N,) int64 keys."""
    q = np.asarray(ijk, np.int64) + _OFF
    if (q < 0).any() or (q >= (1 << _BITS)).any():
        raise ValueError("voxel index out of the map's range (21 bits per axis)")
    return (q[:, 0] << (2 * _BITS)) | (q[:, 1] << _BITS) | q[:, 2]


def unpack_keys(keys: np.ndarray) -> np.ndarray:
    """(N,) int64 keys -> (N, 3) int64 voxel indices."""
    m = (1 << _BITS) - 1
    k = np.asarray(keys, np.int64)
    return np.stack([(k >> (2 * _BITS)) & m, (k >> _BITS) & m, k & m], axis=1) - _OFF


class VoxelMap:
    """Free, occupied and unknown space in the world frame."""

    def __init__(self, cfg: VoxelConfig = VoxelConfig()):
        if cfg.voxel_m <= 0 or cfg.pixel_step < 1:
            raise ValueError(f"voxel_m must be > 0 and pixel_step >= 1, got {cfg.voxel_m}, "
                             f"{cfg.pixel_step}")
        self.cfg = cfg
        self.keys = np.zeros(0, np.int64)
        """(M,) sorted packed voxel keys."""
        self.log_odds = np.zeros(0, np.float32)
        """(M,) log-odds of occupancy of each stored voxel."""

    def _keys_of(self, points_world: np.ndarray) -> np.ndarray:
        return pack_keys(np.floor(np.asarray(points_world) / self.cfg.voxel_m))

    def integrate(self, points_cam: np.ndarray, T_world_cam: np.ndarray,
                  no_hit: np.ndarray | None = None) -> int:
        """Add one frame: (H, W, 3) organised camera-frame points (NaN = no depth).

        ``no_hit`` (H, W) bool marks pixels whose rays carve free space but whose
        surface is not marked occupied (recognised targets).  Returns the number
        of rays cast."""
        c = self.cfg
        if points_cam.ndim != 3 or points_cam.shape[2] != 3:
            raise ValueError(f"points_cam must be (H, W, 3), got shape {points_cam.shape}")
        if np.shape(T_world_cam) != (4, 4):
            raise ValueError(f"T_world_cam must be (4, 4), got shape {np.shape(T_world_cam)}")
        s = c.pixel_step
        P = points_cam[s // 2::s, s // 2::s].reshape(-1, 3).astype(np.float64)
        nh = (np.zeros(len(P), bool) if no_hit is None
              else np.asarray(no_hit, bool)[s // 2::s, s // 2::s].ravel())
        rng = np.linalg.norm(P, axis=1)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(rng) & (P[:, 2] >= c.min_range_m) & (P[:, 2] <= c.max_range_m)
        P, rng, nh = P[ok], rng[ok], nh[ok]
        if not len(P):
            return 0
        steps = (np.arange(0.5, np.ceil(rng.max() / c.voxel_m), 1.0) * c.voxel_m
                 ).astype(np.float32)
        free = steps[None, :] < (rng[:, None] - c.voxel_m)
        T = np.asarray(T_world_cam, np.float64)
        # samples in voxel units straight in the world: origin + t * (R d) / voxel
        dirs = ((P / rng[:, None]) @ T[:3, :3].T / c.voxel_m).astype(np.float32)
        o = (T[:3, 3] / c.voxel_m).astype(np.float32)
        ray, step = np.nonzero(free)
        ijk = np.floor(o + dirs[ray] * steps[step][:, None])
        free_keys = np.unique(pack_keys(ijk)) if len(ijk) else np.zeros(0, np.int64)
        hit_keys = np.unique(self._keys_of(transform_points(T, P[~nh])))
        free_keys = np.setdiff1d(free_keys, hit_keys, assume_unique=True)
        self._add(free_keys, c.miss)
        self._add(hit_keys, c.hit)
        return len(P)

    def _add(self, keys: np.ndarray, value: float) -> None:
        if not len(keys):
            return
        idx = np.searchsorted(self.keys, keys)
        idx_c = np.minimum(idx, max(len(self.keys) - 1, 0))
        known = (len(self.keys) > 0) & (self.keys[idx_c] == keys) if len(self.keys) else \
            np.zeros(len(keys), bool)
        lo, hi = self.cfg.clamp
        self.log_odds[idx_c[known]] = np.clip(self.log_odds[idx_c[known]] + value, lo, hi)
        new = keys[~known]
        if len(new):
            keys_all = np.concatenate([self.keys, new])
            vals = np.concatenate([self.log_odds, np.full(len(new), np.clip(value, lo, hi),
                                                          np.float32)])
            order = np.argsort(keys_all, kind="stable")
            self.keys, self.log_odds = keys_all[order], vals[order]

    def log_odds_at(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) float32 log-odds at (N, 3) world points; NaN where never observed."""
        p = np.asarray(points_world, np.float64).reshape(-1, 3)
        out = np.full(len(p), np.nan, np.float32)
        if not len(self.keys) or not len(p):
            return out
        k = self._keys_of(p)
        idx = np.minimum(np.searchsorted(self.keys, k), len(self.keys) - 1)
        hit = self.keys[idx] == k
        out[hit] = self.log_odds[idx[hit]]
        return out

    def is_free(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) bool: (N, 3) world points in voxels observed free."""
        with np.errstate(invalid="ignore"):
            return self.log_odds_at(points_world) < self.cfg.free_below

    def is_occupied(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) bool: (N, 3) world points in voxels observed occupied."""
        with np.errstate(invalid="ignore"):
            return self.log_odds_at(points_world) > self.cfg.occupied_above

    def occupied_points(self) -> np.ndarray:
        """(M, 3) float64 centres of the occupied voxels, world."""
        sel = self.keys[self.log_odds > self.cfg.occupied_above]
        return (unpack_keys(sel) + 0.5) * self.cfg.voxel_m

    @property
    def n_voxels(self) -> int:
        return len(self.keys)

    def npz_bytes(self) -> bytes:
        """The map as .npz bytes: ``keys``, ``log_odds`` and the config as JSON."""
        buf = io.BytesIO()
        np.savez_compressed(buf, keys=self.keys, log_odds=self.log_odds,
                            config=np.array(json.dumps(asdict(self.cfg))))
        return buf.getvalue()

    @classmethod
    def load(cls, path: str | Path) -> VoxelMap:
        """Read ``npz_bytes`` from a file; OrbitsightError naming the file and the problem."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                keys, log_odds, config = z["keys"], z["log_odds"], str(z["config"])
        except FileNotFoundError:
            raise OrbitsightError(f"{path}: no such voxel map file") from None
        except (OSError, ValueError, KeyError) as exc:
            raise OrbitsightError(f"{path}: not a voxel map written by orbitsight "
                                  f"({exc})") from None
        try:
            raw = json.loads(config)
            known = {f.name for f in fields(VoxelConfig)}
            cfg = VoxelConfig(**{k: tuple(v) if isinstance(v, list) else v
                                 for k, v in raw.items() if k in known})
        except (ValueError, TypeError) as exc:
            raise OrbitsightError(f"{path}: bad voxel map config ({exc})") from None
        if (keys.ndim != 1 or keys.dtype != np.int64 or log_odds.shape != keys.shape
                or np.any(np.diff(keys) <= 0) or not np.all(np.isfinite(log_odds))):
            raise OrbitsightError(f"{path}: keys must be sorted unique int64 with one finite "
                                  f"log-odds each")
        vm = cls(cfg)
        vm.keys, vm.log_odds = keys, log_odds.astype(np.float32)
        return vm
