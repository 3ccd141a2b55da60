"""Hard sun shadows by ray casting, sampled on a pixel lattice and refined where it matters.

Every pixel that faces the sun needs to know whether the sun is visible from its
surface point.  Casting one shadow ray per such pixel was the renderer's largest
cost, and most of those rays only confirm what their neighbours already said.
So (per view):

1. the pixels of a lattice, every other pixel in both directions (a quarter of
   them), get their answers first: themselves by the same three steps one level
   coarser (a lattice of every fourth pixel, cast; the rest of the first lattice
   filled from it or cast), as ``LEVELS`` = 2 says;
2. every other sun-facing pixel looks at the 2 or 4 lattice pixels around it
   (its cell's corners).  When they all lie on its own object, at a range that
   continues its own (their bilinear interpolation within ``CONTINUITY_REL``),
   and all agree (all lit or all shadowed), the pixel takes their answer;
3. every remaining pixel (shadow edges, object edges, depth steps, corners that
   do not face the sun, the image border) casts its own ray.

A straight shadow edge through a cell always separates its corners, so the
pixels next to it are always cast: edges stay exactly as sharp as per-pixel
rays make them.  What sampling can miss is a shadow (or a lit gap) narrower
than the coarsest lattice that falls wholly between its pixels: features under
about four pixels across.  ``LATTICE = False`` casts every pixel (the reference
the tests compare against).  The result depends only on the inputs, so the same
frame renders to the same bytes.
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
LEVELS = 2
"""Lattice levels: 1 casts the rays of every other pixel's lattice; 2 answers that
lattice from one of every fourth row and column first, the same way.  Measured on
seven sampled scenes (``docs/ground_truth.md``): the shadow rays of a stereo frame
fall from 15-19 % of one per sun-facing pixel to 5-8 %, and the pixels that differ
from one ray per pixel by more than 8 grey levels from 0.003-0.11 % to 0.003-0.19 %;
a third level saves another 2-3 % of the rays for up to 0.23 %."""
MIN_COARSE = 64
"""A lattice with fewer hits than this is cast rather than sampled again."""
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
    py, px = np.divmod(np.asarray(pix, np.int64), w)
    return _lattice(py, px, facing, gid.astype(np.int32, copy=False), t, h, w, cast, LEVELS)


def _lattice(py, px, facing, gid, t, h, w, cast, levels):
    """Answers of the hits at rows py, columns px of an h x w grid: the lattice of every
    other row and column first (itself answered by a coarser lattice while ``levels``
    allow), then the cells' fill, then rays for what stays unknown."""
    hp, wp = 2 * (-(-h // 2)) + 1, 2 * (-(-w // 2)) + 1
    key, rng, on = kernels.lattice_setup(py, px, facing, gid, t, hp, wp)
    if levels > 1 and len(on) >= MIN_COARSE:
        vis = _lattice(py[on] // 2, px[on] // 2, np.ones(len(on), bool), gid[on], t[on],
                       -(-h // 2), -(-w // 2), lambda idx: cast(on[idx]), levels - 1)
    else:
        vis = cast(on)
    return _cast_unknown(kernels.lattice_fill(py, px, facing, key, rng, on, vis, hp, wp,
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


def sun_visible_from(rc, other: SunMap, pix: np.ndarray, facing: np.ndarray, gid: np.ndarray,
                     t: np.ndarray, p_w: np.ndarray, g: np.ndarray, sun: np.ndarray,
                     size: tuple[int, int], nthreads: int) -> np.ndarray:
    """``sun_visible`` for the second view of a stereo pair, from the first view's answers.

    Sun visibility belongs to the surface point, not to the view.  Each facing hit is
    projected into the other view and takes the answer of the four pixels around it
    when they see its own object at its distance (``CONTINUITY_REL``) and agree.  The
    rest go through this view's own lattice (``sun_visible`` on them alone): the band
    of the image that the other view does not see is a wide region (about the
    disparity of its nearest surfaces, up to a third of the image), which the lattice
    samples like a first view; occlusion and shadow edges, scattered pixels, find no
    lattice corners around them and cast their own rays.  So a shadow edge is as sharp
    as in the first view, and what can be missed is what the first view's lattice can
    miss: a feature narrower than the coarsest lattice.
    """
    R_cw = np.ascontiguousarray(other.T_world_cam[:3, :3].T, np.float32)
    o = other.T_world_cam[:3, 3].astype(np.float32)
    K = other.K
    w, h = other.size
    answer = kernels.sun_from_other_view(
        p_w, facing, gid.astype(np.int32, copy=False), other.key, other.answer, other.range,
        w, h, R_cw, o, np.float32(K[0, 0]), np.float32(K[1, 1]), np.float32(K[0, 2]),
        np.float32(K[1, 2]), np.float32(CONTINUITY_REL))
    out = answer == 1
    todo = np.flatnonzero(answer < 0)
    if len(todo):
        out[todo] = sun_visible(rc, np.asarray(pix)[todo], np.ones(len(todo), bool), gid[todo],
                                t[todo], p_w[todo], g[todo], sun, size, nthreads)
    return out
