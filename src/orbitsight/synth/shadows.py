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

import numpy as np
import open3d.core as o3c

SHADOW_EPS_M = 1e-3
"""Shadow-ray start offset along the surface normal (plus 5e-4 per metre of range)."""
LATTICE = True
"""Cast shadow rays on the lattice of every other pixel and refine; False casts one
ray per sun-facing pixel (the reference)."""
CONTINUITY_REL = 0.005
"""A pixel trusts its cell's corners only if its range is within this fraction of
their mean (a step or another part of the object in between casts its own ray)."""


def unoccluded(rc, p_w: np.ndarray, g: np.ndarray, t: np.ndarray, sun: np.ndarray,
               nthreads: int) -> np.ndarray:
    """(N,) bool: the sun is visible from surface points (N, 3) with face normals g (N, 3).

    t: (N,) range from the camera in metres (sets the start offset); sun: (3,) unit
    direction towards the sun; all float32, world frame.
    """
    if len(p_w) == 0:
        return np.zeros(0, bool)
    off = SHADOW_EPS_M + np.float32(5e-4) * t  # start above the surface, range-scaled
    rays = np.empty((len(p_w), 6), np.float32)
    for c in range(3):
        rays[:, c] = p_w[:, c] + g[:, c] * off
        rays[:, 3 + c] = sun[c]
    occ = rc.test_occlusions(o3c.Tensor.from_numpy(rays), nthreads=nthreads).numpy()
    return occ == 0


_LAYOUT: dict[tuple[int, int], tuple] = {}


def _padded_layout(size: tuple[int, int]) -> tuple[tuple[int, int], np.ndarray, np.ndarray]:
    """(hp, wp), each pixel's index (H*W,) int64 in the padded image and in its lattice
    (-1 off the lattice), for images of ``size`` = (W, H); cached.

    Padded images have odd sides 2 m + 1, lattice pixels at even (y, x), and their
    last lattice row and column in the padding (-1: cells at the border cast).
    """
    if size not in _LAYOUT:
        w, h = size
        hp, wp = 2 * (-(-h // 2)) + 1, 2 * (-(-w // 2)) + 1
        y, x = np.divmod(np.arange(w * h), w)
        lattice = np.where(((y | x) & 1) == 0, (y // 2) * (wp // 2 + 1) + x // 2, -1)
        _LAYOUT[size] = ((hp, wp), y * wp + x, lattice)
    return _LAYOUT[size]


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
        return unoccluded(rc, np.take(p_w, idx, axis=0), np.take(g, idx, axis=0),
                          np.take(t, idx), sun, nthreads)

    out = np.zeros(len(pix), bool)
    if not LATTICE:
        fi = np.flatnonzero(facing)
        out[fi] = cast(fi)
        return out
    (hp, wp), pp, lat_index = _padded_layout(size)
    li = np.take(lat_index, pix)
    pp = np.take(pp, pix)
    key = np.full(hp * wp, -1, np.int32)  # object index where the pixel faces the sun
    np.put(key, pp, np.where(facing, gid.astype(np.int32), np.int32(-1)))
    rng = np.zeros(hp * wp, np.float32)
    np.put(rng, pp, t)
    key, rng = key.reshape(hp, wp), rng.reshape(hp, wp)

    kl, rl = key[::2, ::2], rng[::2, ::2]
    on = np.flatnonzero(facing & (li >= 0))
    vis = cast(on)
    lit_l = np.zeros(kl.size, np.int32)
    np.put(lit_l, np.take(li, on), vis)
    lit_l = lit_l.reshape(kl.shape)
    cls = np.where(kl >= 0, 2 * kl + lit_l, -1)  # object and answer in one key: 2 gid + lit
    known = np.full((hp, wp), -1, np.int8)
    known[::2, ::2] = np.where(kl >= 0, lit_l, -1)
    # Off-lattice pixels by their corners: (even, odd), (odd, even) and (odd, odd).
    for ys, xs, corners in (
        (slice(0, None, 2), slice(1, None, 2), ((0, 0), (0, 1))),
        (slice(1, None, 2), slice(0, None, 2), ((0, 0), (1, 0))),
        (slice(1, None, 2), slice(1, None, 2), ((0, 0), (0, 1), (1, 0), (1, 1))),
    ):
        k, r = key[ys, xs], rng[ys, xs]
        sh = k.shape
        c = [cls[dy:dy + sh[0], dx:dx + sh[1]] for dy, dx in corners]
        ok = (c[0] >> 1) == k
        mean = rl[:sh[0], :sh[1]].copy()
        for (dy, dx), ci in zip(corners[1:], c[1:], strict=True):
            ok &= ci == c[0]
            mean += rl[dy:dy + sh[0], dx:dx + sh[1]]
        # Range continuity: the corners' mean is the bilinear value at the cell midpoints.
        mean *= np.float32(1 / len(corners))
        mean -= r
        np.abs(mean, out=mean)
        ok &= mean <= np.float32(CONTINUITY_REL) * r
        known[ys, xs] = np.where(ok, (c[0] & 1).astype(np.int8), np.int8(-1))
    ans = np.take(known.ravel(), pp)
    out[:] = ans == 1
    todo = np.flatnonzero(facing & (ans < 0))
    out[todo] = cast(todo)
    out &= facing
    return out
