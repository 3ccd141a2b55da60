"""Hard sun shadows by ray casting, sampled on a pixel lattice and refined where it matters.

Every pixel that faces the sun needs to know whether the sun is visible from its
surface point.  Casting one shadow ray per such pixel was the renderer's largest
cost, and most of those rays only confirm what their neighbours already said.
So (per view):

1. shadow rays are cast from the pixels of a lattice, every other pixel in both
   directions (a quarter of them);
2. every other sun-facing pixel looks at the 2 or 4 lattice pixels around it
   (its cell's corners).  When they all lie on its own object, at a range that
   continues its own (their bilinear interpolation within ``CONTINUITY_REL``),
   and all agree (all lit or all shadowed), the pixel takes their answer;
3. every remaining pixel (shadow edges, object edges, depth steps, corners that
   do not face the sun, the image border) casts its own ray.

A straight shadow edge through a cell always separates its corners, so the
pixels next to it are always cast: edges stay exactly as sharp as per-pixel
rays make them.  What sampling can miss is a shadow (or a lit gap) narrower
than the lattice that falls wholly between lattice pixels: features under about
two pixels across.  ``LATTICE = False`` casts every pixel (the reference the
tests compare against).  The result depends only on the inputs, so the same frame
renders to the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d.core as o3c

from orbitsight.synth import kernels

SHADOW_EPS_M = 1e-3
"""Shadow-ray start offset along the surface normal (plus 5e-4 per metre of range)."""
LATTICE = True
"""Cast shadow rays on the lattice of every other pixel and refine; False casts one
ray per sun-facing pixel (the reference)."""
CONTINUITY_REL = 0.005
"""A pixel trusts its cell's corners only if its range is within this fraction of
their mean (a step or another part of the object in between casts its own ray)."""


def _unoccluded_at(rc, idx, p_w, g, t, sun, nthreads) -> np.ndarray:
    """(M,) bool: the sun is visible from the hits ``idx`` (M,) of the surface points
    p_w (N, 3) with face normals g (N, 3) (gathered as the rays are built).

    t: (N,) range from the camera in metres (sets the start offset); sun: (3,) unit
    direction towards the sun; all float32, world frame.
    """
    if len(idx) == 0:
        return np.zeros(0, bool)
    # Start above the surface, range-scaled.
    rays = kernels.shadow_rays(np.asarray(idx, np.int64), p_w, g, t, np.asarray(sun, np.float32),
                               np.float32(SHADOW_EPS_M), np.float32(5e-4))
    occ = rc.test_occlusions(o3c.Tensor.from_numpy(rays), nthreads=nthreads).numpy()
    return occ == 0


def sun_visible(rc, pix: np.ndarray, facing: np.ndarray, gid: np.ndarray, t: np.ndarray,
                p_w: np.ndarray, g: np.ndarray, sun: np.ndarray, size: tuple[int, int],
                nthreads: int) -> np.ndarray:
    """(N,) bool sun visibility of the N hit pixels of one view (False where not ``facing``).

    pix: (N,) int flat pixel indices (row-major in an image of ``size`` = (W, H));
    facing: (N,) bool, the surface faces the sun (only these are answered); gid: (N,)
    int object index of each hit; t: (N,) float32 range along the camera ray, metres;
    p_w, g: (N, 3) float32 hit points and face normals (towards the camera), world frame.
    """
    def cast(idx):
        return _unoccluded_at(rc, idx, p_w, g, t, sun, nthreads)

    out = np.zeros(len(pix), bool)
    if not LATTICE:
        fi = np.flatnonzero(facing)
        out[fi] = cast(fi)
        return out
    w, h = size
    hp, wp = 2 * (-(-h // 2)) + 1, 2 * (-(-w // 2)) + 1
    py, px = np.divmod(np.asarray(pix, np.int64), w)
    key, rng, on = kernels.lattice_setup(py, px, facing, gid.astype(np.int32, copy=False), t,
                                         hp, wp)
    return _cast_unknown(kernels.lattice_fill(py, px, facing, key, rng, on, cast(on), hp, wp,
                                              np.float32(CONTINUITY_REL)), cast)


def _cast_unknown(answer: np.ndarray, cast) -> np.ndarray:
    """(N,) bool visibility from kernel answers (1 lit, 0 not, -1 unknown): the unknown
    ones cast their own rays."""
    out = answer == 1
    todo = np.flatnonzero(answer < 0)
    out[todo] = cast(todo)
    return out


@dataclass(frozen=True)
class SunMap:
    """One view's sun answers as images, for the other view of the stereo pair to reuse."""

    key: np.ndarray
    """(H*W,) int32 object index where the pixel faces the sun, else -1."""
    answer: np.ndarray
    """(H*W,) int8: 1 lit, 0 shadowed, -1 not facing the sun (or sky)."""
    range: np.ndarray
    """(H*W,) float32 range along the pixel's ray, metres."""
    size: tuple[int, int]
    """(W, H)."""
    T_world_cam: np.ndarray
    """(4, 4) the view's camera pose."""
    K: np.ndarray
    """(3, 3) its intrinsics (a pinhole camera: maps are only made without distortion)."""


def sun_map(pix, facing, gid, t, lit, size, T_world_cam, K) -> SunMap:
    """The SunMap of one view's hits (the arguments of ``sun_visible`` and its answer)."""
    key, ans, rng = kernels.sun_map(np.asarray(pix, np.int64), facing,
                                    gid.astype(np.int32, copy=False), t, lit,
                                    size[0] * size[1])
    return SunMap(key, ans, rng, size, np.asarray(T_world_cam, np.float64), np.asarray(K))


def sun_visible_from(rc, other: SunMap, facing: np.ndarray, gid: np.ndarray, t: np.ndarray,
                     p_w: np.ndarray, g: np.ndarray, sun: np.ndarray,
                     nthreads: int) -> np.ndarray:
    """``sun_visible`` for the second view of a stereo pair, from the first view's answers.

    Sun visibility belongs to the surface point, not to the view.  Each facing hit is
    projected into the other view and takes the answer of the four pixels around it
    when they see its own object at its distance (``CONTINUITY_REL``) and agree; the
    rest (occlusion edges, shadow edges, the image border) cast their own rays.  So a
    shadow edge is as sharp as in the first view; what can differ is a feature under a
    pixel wide there.
    """
    R_cw = np.ascontiguousarray(other.T_world_cam[:3, :3].T, np.float32)
    o = other.T_world_cam[:3, 3].astype(np.float32)
    K = other.K
    w, h = other.size
    answer = kernels.sun_from_other_view(
        p_w, facing, gid.astype(np.int32, copy=False), other.key, other.answer, other.range,
        w, h, R_cw, o, np.float32(K[0, 0]), np.float32(K[1, 1]), np.float32(K[0, 2]),
        np.float32(K[1, 2]), np.float32(CONTINUITY_REL))
    return _cast_unknown(answer, lambda idx: _unoccluded_at(rc, idx, p_w, g, t, sun, nthreads))
