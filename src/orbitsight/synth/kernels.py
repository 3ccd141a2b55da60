"""Compiled per-pixel loops of the renderer (Numba).

The renderer's NumPy form spent more time moving (N, 3) rows between
temporaries than computing: a gather, a dot product, a sign flip and a scatter
each read and wrote every hit pixel once more.  Each kernel here does one
pass over the hit pixels of a view, with the same formulas as the NumPy
functions it stands in for (tests compare each with a NumPy statement of
its formulas).  Work is single-threaded on purpose:
generation runs one process per core.

Kernels compile on first use and are cached on disk beside this module
(``cache=True``), so only the first run after installation pays the compile time
(a few seconds).
"""

from __future__ import annotations

import numba
import numpy as np

_JIT = {"cache": True, "nogil": True, "boundscheck": False}


@numba.njit(**_JIT)
def smooth_normals(faces, vn, prim, uvs_all, hi, g_obj):
    """Interpolated vertex normals (N, 3) of hits on triangles ``prim`` (N,), unit length,
    on the same side as the hit face normals ``g_obj`` (N, 3).

    faces: (F, 3) vertex indices; vn: (V, 3) vertex normals; uvs_all: (P, 2) barycentric
    (u, v) of every pixel of the view, read at pixels ``hi`` (N,).
    """
    n = prim.shape[0]
    out = np.empty((n, 3), np.float32)
    for i in range(n):
        f = prim[i]
        u = uvs_all[hi[i], 0]
        v = uvs_all[hi[i], 1]
        w = np.float32(1.0) - u - v
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        s2 = np.float32(0.0)
        side = np.float32(0.0)
        for k in range(3):
            x = w * vn[a, k] + u * vn[b, k] + v * vn[c, k]
            out[i, k] = x
            s2 += x * x
            side += x * g_obj[i, k]
        scale = np.float32(1.0) / (np.sqrt(s2) + np.float32(1e-12))
        if side < 0:
            scale = -scale
        for k in range(3):
            out[i, k] *= scale
    return out


@numba.njit(**_JIT)
def view_terms(n_w, dh, g, sun, earth):
    """Cosines of the shading: turns normals that face away from the camera, in place.

    n_w, dh, g: (N, 3) unit shading normals, ray directions and face normals (towards
    the camera), world frame; sun, earth: (3,) unit directions.  A shading normal
    within 0.02 of facing away is tilted towards the camera until n.v = 0.02 (bumps and
    smooth normals must not show a surface's back).  Returns n.v, n.sun, facing (the face
    and the shading normal both towards the sun), v.sun (v = -d) and n.earth, each (N,).
    """
    m = n_w.shape[0]
    ndv = np.empty(m, np.float32)
    nds = np.empty(m, np.float32)
    vds = np.empty(m, np.float32)
    nde = np.empty(m, np.float32)
    facing = np.empty(m, np.bool_)
    lim = np.float32(0.02)
    for i in range(m):
        c = -(n_w[i, 0] * dh[i, 0] + n_w[i, 1] * dh[i, 1] + n_w[i, 2] * dh[i, 2])
        if c < lim:
            s2 = np.float32(0.0)
            for k in range(3):
                x = n_w[i, k] - (lim - c) * dh[i, k]
                n_w[i, k] = x
                s2 += x * x
            inv = np.float32(1.0) / (np.sqrt(s2) + np.float32(1e-12))
            for k in range(3):
                n_w[i, k] *= inv
            c = -(n_w[i, 0] * dh[i, 0] + n_w[i, 1] * dh[i, 1] + n_w[i, 2] * dh[i, 2])
        ndv[i] = c
        s = n_w[i, 0] * sun[0] + n_w[i, 1] * sun[1] + n_w[i, 2] * sun[2]
        nds[i] = s
        facing[i] = (g[i, 0] * sun[0] + g[i, 1] * sun[1] + g[i, 2] * sun[2] > 0) and s > 0
        vds[i] = -(dh[i, 0] * sun[0] + dh[i, 1] * sun[1] + dh[i, 2] * sun[2])
        nde[i] = n_w[i, 0] * earth[0] + n_w[i, 1] * earth[1] + n_w[i, 2] * earth[2]
    return ndv, nds, facing, vds, nde


@numba.njit(**_JIT)
def _half_vector(nds, ndv, vds, lit):
    """Per hit: the sun's cosine (0 in shadow) and n.h, clipped to [1e-6, 1]."""
    n = nds.shape[0]
    cos_sun = np.empty(n, np.float32)
    ndh = np.empty(n, np.float32)
    for i in range(n):
        c = max(nds[i], np.float32(0.0))
        cos_sun[i] = c if lit[i] else np.float32(0.0)
        h = np.sqrt(max(vds[i] * np.float32(2.0) + np.float32(2.0), np.float32(1e-6)))
        ndh[i] = min(max((ndv[i] + nds[i]) / h, np.float32(1e-6)), np.float32(1.0))
    return cos_sun, ndh


@numba.njit(**_JIT)
def _radiance_into(img, hi, diffuse, specular, cos_sun, nde, lobe, sun_rgb, earth_rgb,
                   ambient_rgb):
    for i in range(hi.shape[0]):
        e = max(nde[i], np.float32(0.0))
        j = hi[i]
        for c in range(3):
            d = cos_sun[i] * sun_rgb[c] + e * earth_rgb[c] + ambient_rgb[c]
            img[j, c] = d * diffuse[i, c] + lobe[i] * specular[i, c] * sun_rgb[c]


def shade_into(img, hi, diffuse, specular, shin, nds, ndv, vds, nde, lit, sun_rgb, earth_rgb,
               ambient_rgb) -> None:
    """Linear radiance of the hits written into rows ``hi`` (N,) of ``img`` (P, 3): a hard
    sun (masked by ``lit``) with a Blinn-Phong, energy-normalised lobe, ambient light
    and Earth-shine.

    diffuse, specular: (N, 3) colours; shin: (N,) shininess; nds, ndv, vds, nde: (N,)
    cosines between the unit shading normal, the view, the sun and the Earth; the
    light's colours as (3,) float32 arrays.  The lobe's power goes through NumPy,
    whose SIMD exp and log are twice Numba's scalar ones.
    """
    cos_sun, lobe = _half_vector(nds, ndv, vds, lit)
    np.log(lobe, out=lobe)
    lobe *= shin
    np.exp(lobe, out=lobe)
    lobe *= shin + np.float32(8.0)
    lobe *= cos_sun
    lobe *= np.float32(1 / (8.0 * np.pi))
    _radiance_into(img, hi, diffuse, specular, cos_sun, nde, lobe, sun_rgb, earth_rgb,
                   ambient_rgb)


@numba.njit(**_JIT)
def primary_rays(d_cam, R, o):
    """Rays (P, 6) float32 (origin, direction) of a view and the world directions (P, 3).

    d_cam: (P, 3) unit pixel rays, camera frame; R: (3, 3) camera-to-world rotation;
    o: (3,) camera centre, world frame.
    """
    n = d_cam.shape[0]
    rays = np.empty((n, 6), np.float32)
    d_w = np.empty((n, 3), np.float32)
    for i in range(n):
        x, y, z = d_cam[i, 0], d_cam[i, 1], d_cam[i, 2]
        for k in range(3):
            d = R[k, 0] * x + R[k, 1] * y + R[k, 2] * z
            d_w[i, k] = d
            rays[i, k] = o[k]
            rays[i, 3 + k] = d
    return rays, d_w


@numba.njit(**_JIT)
def shadow_rays(idx, p_w, g, t, sun, eps, per_metre):
    """Shadow rays (M, 6) float32 from hits ``idx`` (M,) towards the sun.

    Each starts above its surface point p_w along the face normal g by ``eps`` plus
    ``per_metre`` times its range t (float32 rounding grows with range).
    """
    m = idx.shape[0]
    rays = np.empty((m, 6), np.float32)
    for r in range(m):
        i = idx[r]
        off = eps + per_metre * t[i]
        for k in range(3):
            rays[r, k] = p_w[i, k] + g[i, k] * off
            rays[r, 3 + k] = sun[k]
    return rays


@numba.njit(**_JIT)
def sensor_srgb(e, noise, read_var, lut_scale, lut):
    """Noisy exposure to sRGB bytes: ``lut[e' * lut_scale + 0.5]`` with
    ``e' = e + sqrt(e + read_var) * noise`` and e clamped at 0 first.

    e: (H, W, 3) float32 exposure in electrons; noise: (H, W, 3) float32 standard normal;
    read_var: read noise variance (electrons^2); lut: (L,) uint8 sRGB table; the index is
    clipped into the table.  ``render.to_srgb8`` is the same lookup.
    """
    h, w, c = e.shape
    out = np.empty((h, w, c), np.uint8)
    top = np.float32(lut.shape[0] - 1)
    for y in range(h):
        for x in range(w):
            for k in range(c):
                v = max(e[y, x, k], np.float32(0.0))
                v += np.sqrt(v + read_var) * noise[y, x, k]
                q = v * lut_scale + np.float32(0.5)
                q = min(max(q, np.float32(0.0)), top)
                out[y, x, k] = lut[int(q)]
    return out


def warm_up() -> None:
    """Load (or compile) every kernel for the argument types the renderer passes.

    Called when the renderer is imported, so generation's helper processes, forked
    from a server that imported it, start with the machine code in memory.
    """
    f4, i8 = np.float32, np.int64
    hi = np.zeros(1, i8)
    v3 = np.zeros((1, 3), f4)
    one = np.zeros(1, f4)
    smooth_normals(np.zeros((1, 3), np.uint32), np.ones((1, 3), f4), hi, np.zeros((1, 2), f4),
                   hi, v3)
    analytic_normals(np.zeros((1, 9), f4), np.zeros(1, np.int32), hi, v3, v3, True)
    view_terms(v3.copy(), v3, v3, np.zeros(3, f4), np.zeros(3, f4))
    shade_into(v3.copy(), hi, v3, v3, one, one, one, one, one, np.zeros(1, np.bool_),
               np.zeros(3, f4), np.zeros(3, f4), np.zeros(3, f4))
    primary_rays(v3, np.eye(3, dtype=f4), np.zeros(3, f4))
    shadow_rays(hi, v3, v3, one, np.zeros(3, f4), f4(0), f4(0))
    sensor_srgb(np.zeros((1, 1, 3), f4), np.zeros((1, 1, 3), f4), f4(0), f4(1),
                np.zeros(4, np.uint8))
    sort_hits(one, np.zeros(1, np.uint32), v3, np.ones(1, np.uint16), v3,
              np.zeros(1, np.uint32), v3, np.zeros(3, f4))
    crinkle(v3, v3, one, hi, v3, one, one, v3, f4(0), np.zeros(3, f4), np.zeros(3, f4))
    facing = np.ones(1, np.bool_)
    key, rng, on = lattice_setup(hi, hi, facing, np.zeros(1, np.int32), one, 3, 3)
    lattice_fill(hi, hi, facing, key, rng, on, np.ones(len(on), np.bool_), 3, 3, f4(0.005))
    key, ans, rng = sun_map(hi, facing, np.zeros(1, np.int32), one, facing, 4)
    sun_from_other_view(v3, facing, np.zeros(1, np.int32), key, ans, rng, 2, 2,
                        np.eye(3, dtype=f4), np.zeros(3, f4), f4(1), f4(1), f4(0), f4(0),
                        f4(0.005))


@numba.njit(**_JIT)
def analytic_normals(shapes, face_part, prim, p_obj, g_obj, towards_g):
    """Shading normals (N, 3) of hits on catalog primitives, object frame.

    shapes: (P, 9) per part (``scene.part_shapes``); face_part: (F,) part of each
    triangle; prim: (N,) hit triangles; p_obj, g_obj: (N, 3) hit points and face
    normals.  Cylinder sides radial, sphere radial, cone sides analytic; boxes, caps
    and cone bases keep the face normal; cap or side is decided by the hit face's
    normal (what the ray hit).  ``towards_g``: turn each normal to g's side (sheets,
    back faces).
    """
    n = prim.shape[0]
    out = np.empty((n, 3), np.float32)
    for i in range(n):
        s = face_part[prim[i]]
        kind = int(shapes[s, 0])
        for k in range(3):
            out[i, k] = g_obj[i, k]
        if kind != 0:
            d0 = p_obj[i, 0] - shapes[s, 1]
            d1 = p_obj[i, 1] - shapes[s, 2]
            d2 = p_obj[i, 2] - shapes[s, 3]
            if kind == 2:
                r = max(np.sqrt(d0 * d0 + d1 * d1 + d2 * d2), np.float32(1e-9))
                out[i, 0], out[i, 1], out[i, 2] = d0 / r, d1 / r, d2 / r
            else:
                a0, a1, a2 = shapes[s, 4], shapes[s, 5], shapes[s, 6]
                thr = np.float32(0.5) * (np.float32(1.0) + shapes[s, 8]) if kind == 3 \
                    else np.float32(0.5)
                if abs(g_obj[i, 0] * a0 + g_obj[i, 1] * a1 + g_obj[i, 2] * a2) < thr:
                    along = d0 * a0 + d1 * a1 + d2 * a2
                    r0, r1, r2 = d0 - along * a0, d1 - along * a1, d2 - along * a2
                    rho = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
                    if rho > 1e-9:
                        r0, r1, r2 = r0 / rho, r1 / rho, r2 / rho
                        if kind == 1:
                            out[i, 0], out[i, 1], out[i, 2] = r0, r1, r2
                        else:
                            h, q = shapes[s, 7], shapes[s, 8]
                            out[i, 0] = h * r0 - q * a0
                            out[i, 1] = h * r1 - q * a1
                            out[i, 2] = h * r2 - q * a2
        if towards_g and (out[i, 0] * g_obj[i, 0] + out[i, 1] * g_obj[i, 1]
                          + out[i, 2] * g_obj[i, 2]) < 0:
            for k in range(3):
                out[i, k] = -out[i, k]
    return out


@numba.njit(**_JIT)
def base_reflectance(mat_idx, p_obj, n_obj, footprint, diffuse_of, specular_of, shininess_of,
                     worn_of, metal_of, wear_map, inv_texel, brush, metal_gain):
    """Per-pixel diffuse (N, 3), specular (N, 3) and shininess (N,) of material ids
    ``mat_idx`` (N,), with the wear texture on worn materials (``materials.wear``),
    and the number of pixels of each material (M,).

    The *_of arrays are the material table (per material id); wear_map: (S, S, 2)
    float32 tile (fine detail, coarse offsets), sampled tri-planarly in the object frame
    (p_obj, n_obj: (N, 3)) with bilinear interpolation and wrapping; inv_texel: texels
    per metre; brush: metal's compression of the first axis; metal_gain: metal's
    scaling of the offsets.  The finest octave fades out over pixel footprints
    (N,) of 4 to 8 texels.
    """
    n = mat_idx.shape[0]
    diffuse = np.empty((n, 3), np.float32)
    specular = np.empty((n, 3), np.float32)
    shin = np.empty(n, np.float32)
    counts = np.zeros(shininess_of.shape[0], np.int64)
    size = wear_map.shape[0]
    fsize = np.float32(size)
    inv_size = np.float32(1.0) / fsize
    fade = -inv_texel / np.float32(4.0)
    one = np.float32(1.0)
    for i in range(n):
        m = mat_idx[i]
        counts[m] += 1
        shin[i] = shininess_of[m]
        f = one
        if worn_of[m]:
            ax, ay, az = abs(n_obj[i, 0]), abs(n_obj[i, 1]), abs(n_obj[i, 2])
            if az >= ax and az >= ay:
                k = 0
            elif ax >= ay:
                k = 1
            else:
                k = 2
            u = p_obj[i, k] * inv_texel
            v = p_obj[i, k + 1 if k < 2 else 0] * inv_texel
            if metal_of[m]:
                u *= brush
            u -= np.floor(u * inv_size) * fsize
            v -= np.floor(v * inv_size) * fsize
            x0f, y0f = np.floor(u), np.floor(v)
            fx, fy = u - x0f, v - y0f
            # u, v lie in [0, size] after the wrap (size itself by rounding): no modulo,
            # whose integer division would cost more than the rest of the lookup.
            x0, y0 = int(x0f), int(y0f)
            if x0 >= size:
                x0 -= size
            if y0 >= size:
                y0 -= size
            x1 = x0 + 1 if x0 + 1 < size else 0
            y1 = y0 + 1 if y0 + 1 < size else 0
            w00, w01 = (one - fx) * (one - fy), fx * (one - fy)
            w10, w11 = (one - fx) * fy, fx * fy
            fine = (w00 * wear_map[y0, x0, 0] + w01 * wear_map[y0, x1, 0]
                    + w10 * wear_map[y1, x0, 0] + w11 * wear_map[y1, x1, 0])
            coarse = (w00 * wear_map[y0, x0, 1] + w01 * wear_map[y0, x1, 1]
                      + w10 * wear_map[y1, x0, 1] + w11 * wear_map[y1, x1, 1])
            w = min(max(footprint[i] * fade + np.float32(2.0), np.float32(0.0)), one)
            f = w * fine + coarse + one
            if metal_of[m]:
                f = (f - one) * metal_gain + one
        for c in range(3):
            diffuse[i, c] = diffuse_of[m, c] * f
            s = specular_of[m, c]
            if worn_of[m] and metal_of[m]:
                s *= np.float32(0.6) + np.float32(0.4) * f
            specular[i, c] = s
    return diffuse, specular, shin, counts


@numba.njit(**_JIT)
def _agree(key, answer, rng, qs, nc, k, r, rel):
    """(ok, answer): the pixels ``qs[:nc]`` all see object ``k`` and give one answer, and
    their mean range is within ``rel`` of ``r``."""
    first = answer[qs[0]]
    mean = np.float32(0.0)
    for c in range(nc):
        if key[qs[c]] != k or answer[qs[c]] != first:
            return False, first
        mean += rng[qs[c]]
    mean /= np.float32(nc)
    return abs(mean - r) <= rel * r, first


@numba.njit(**_JIT)
def lattice_setup(py, px, facing, gid, t, hp, wp):
    """First half of ``shadows.sun_visible``: the padded key and range images and the
    hits on the lattice that face the sun (the shadow rays to cast first).

    py, px: (N,) row and column of each hit's pixel; facing, gid, t: (N,)
    whether it faces the sun, its object index and its range.  Returns key (hp * wp,)
    int32 (object index where the pixel faces the sun, else -1), rng (hp * wp,) float32
    and the indices (M,) int64 of the facing hits at even (row, column).
    """
    key = np.full(hp * wp, -1, np.int32)
    rng = np.zeros(hp * wp, np.float32)
    m = 0
    for i in range(py.shape[0]):
        y, x = py[i], px[i]
        q = y * wp + x
        rng[q] = t[i]
        if facing[i]:
            key[q] = gid[i]
            if ((y | x) & 1) == 0:
                m += 1
    on = np.empty(m, np.int64)
    m = 0
    for i in range(py.shape[0]):
        y, x = py[i], px[i]
        if facing[i] and ((y | x) & 1) == 0:
            on[m] = i
            m += 1
    return key, rng, on


@numba.njit(**_JIT)
def lattice_fill(py, px, facing, key, rng, on, vis, hp, wp, rel):
    """Second half of ``shadows.sun_visible``: answers from the lattice.

    on, vis: the lattice hits cast and their answers.  A facing hit off the lattice
    takes its cell's answer when its 2 or 4 corners lie on its own object, all agree,
    and their mean range is within ``rel`` of its own.  Returns (N,) int8 answers: 1 lit,
    0 shadowed or not facing, -1 left to cast.
    """
    lit = np.full(hp * wp, -1, np.int8)
    for r in range(on.shape[0]):
        lit[py[on[r]] * wp + px[on[r]]] = 1 if vis[r] else 0
    n = py.shape[0]
    out = np.zeros(n, np.int8)
    qs = np.empty(4, np.int64)
    for i in range(n):
        if not facing[i]:
            continue
        y, x = py[i], px[i]
        q = y * wp + x
        oy, ox = y & 1, x & 1
        if oy == 0 and ox == 0:
            out[i] = lit[q]
            continue
        # The cell's corners: left and right, above and below, or all four.
        if oy and ox:
            nc = 4
            qs[0], qs[1] = q - wp - 1, q - wp + 1
            qs[2], qs[3] = q + wp - 1, q + wp + 1
        elif oy:
            nc = 2
            qs[0], qs[1] = q - wp, q + wp
        else:
            nc = 2
            qs[0], qs[1] = q - 1, q + 1
        ok, first = _agree(key, lit, rng, qs, nc, key[q], rng[q], rel)
        out[i] = first if ok else -1
    return out


@numba.njit(**_JIT)
def sun_map(pix, facing, gid, t, lit, size_px):
    """The sun state of one view as images (P,): object index where the hit faces the sun
    (else -1), its answer (1 lit, 0 shadowed, -1 none) and its range."""
    key = np.full(size_px, -1, np.int32)
    ans = np.full(size_px, -1, np.int8)
    rng = np.zeros(size_px, np.float32)
    for i in range(pix.shape[0]):
        q = pix[i]
        rng[q] = t[i]
        if facing[i]:
            key[q] = gid[i]
            ans[q] = 1 if lit[i] else 0
    return key, ans, rng


@numba.njit(**_JIT)
def sun_from_other_view(p_w, facing, gid, key, ans, rng, w, h, R_cw, o, fx, fy, cx, cy, rel):
    """Sun visibility of a view's hits (N,) from another view's answers (``sun_map``).

    Each facing hit p_w (N, 3), world frame, is projected into the other (pinhole)
    camera: rotation R_cw (3, 3) world to camera, centre o (3,), focal lengths and
    principal point in pixels.  It takes the answer of the four pixels around its
    projection when they all see its own object, all agree, and their mean range is
    within ``rel`` of its distance from that camera.  Returns (N,) int8 answers: 1 lit,
    0 shadowed or not facing, -1 left to cast.
    """
    n = p_w.shape[0]
    out = np.zeros(n, np.int8)
    qs = np.empty(4, np.int64)
    for i in range(n):
        if not facing[i]:
            continue
        d0, d1, d2 = p_w[i, 0] - o[0], p_w[i, 1] - o[1], p_w[i, 2] - o[2]
        z = R_cw[2, 0] * d0 + R_cw[2, 1] * d1 + R_cw[2, 2] * d2
        ok = z > 1e-6
        if ok:
            x = R_cw[0, 0] * d0 + R_cw[0, 1] * d1 + R_cw[0, 2] * d2
            y = R_cw[1, 0] * d0 + R_cw[1, 1] * d1 + R_cw[1, 2] * d2
            iz = np.float32(1.0) / z
            u = fx * x * iz + cx
            v = fy * y * iz + cy
            ok = u >= 0 and v >= 0 and u < w - 1 and v < h - 1
        first = np.int8(-1)
        if ok:
            q = int(v) * w + int(u)
            qs[0], qs[1], qs[2], qs[3] = q, q + 1, q + w, q + w + 1
            dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            ok, first = _agree(key, ans, rng, qs, 4, gid[i], dist, rel)
        out[i] = first if ok else -1
    return out


@numba.njit(**_JIT)
def sort_hits(t_hit, gid_all, d_cam, ids, d_w, prim_all, gn_all, o):
    """A view's ray hits grouped by object, their ray data, and the view's depth and
    instance images, in two passes over the pixels.

    t_hit: (P,) ranges (inf: no hit); gid_all: (P,) uint32 object index of each hit;
    d_cam: (P, 3) the unit pixel rays, camera frame; ids: (n,) uint16 instance id of
    each object; d_w (P, 3), prim_all (P,) and gn_all (P, 3): the unit ray directions
    (world frame), primitive ids and face normals; o: (3,) camera centre.

    Returns hi (N,) hit pixels, object by object and in pixel order within each (a
    stable counting sort), gid (N,) their objects, bounds (n + 1,) each object's slice
    of hi, miss (P,) bool, depth (P,) float32 z (0 where no hit), inst (P,) uint16 ids,
    and in the order of hi: th (N,) ranges, dh (N, 3) ray directions, prim (N,) int64,
    g (N, 3) face normals turned towards the camera, g_dot_d (N,) (their cosine with
    the ray, before turning) and p_w (N, 3) hit points, world frame.
    """
    p = t_hit.shape[0]
    n_obj = ids.shape[0]
    counts = np.zeros(n_obj + 1, np.int64)
    miss = np.empty(p, np.bool_)
    depth = np.zeros(p, np.float32)
    inst = np.zeros(p, np.uint16)
    for q in range(p):
        if np.isfinite(t_hit[q]):
            k = gid_all[q]
            miss[q] = False
            depth[q] = t_hit[q] * d_cam[q, 2]
            inst[q] = ids[k]
            counts[k + 1] += 1
        else:
            miss[q] = True
    bounds = np.cumsum(counts)
    n = bounds[n_obj]
    hi = np.empty(n, np.int64)
    gid = np.empty(n, np.int64)
    th = np.empty(n, np.float32)
    dh = np.empty((n, 3), np.float32)
    g = np.empty((n, 3), np.float32)
    p_w = np.empty((n, 3), np.float32)
    g_dot_d = np.empty(n, np.float32)
    prim = np.empty(n, np.int64)
    pos = bounds[:n_obj].copy()
    for q in range(p):
        if miss[q]:
            continue
        k = gid_all[q]
        i = pos[k]
        pos[k] += 1
        hi[i] = q
        gid[i] = k
        t = t_hit[q]
        th[i] = t
        prim[i] = prim_all[q]
        c = np.float32(0.0)
        for a in range(3):
            da = d_w[q, a]
            dh[i, a] = da
            c += gn_all[q, a] * da
            p_w[i, a] = da * t + o[a]
        g_dot_d[i] = c
        sgn = np.float32(-1.0) if c > 0 else np.float32(1.0)
        for a in range(3):
            g[i, a] = gn_all[q, a] * sgn
    return hi, gid, bounds, miss, depth, inst, th, dh, prim, g, g_dot_d, p_w


@numba.njit(**_JIT)
def crinkle(n_obj, p_obj, footprint, sel, wave_k, wave_phase, wave_kn, wave_dirs, amp,
            sinpow, fade):
    """Foil normals (M, 3) of the hits ``sel`` (M,): unit normals n_obj perturbed by W
    creased waves (wave vectors (W, 3), phases, wave numbers, unit directions (W, 3),
    amplitude), through two tables: ``sinpow`` (S + 1,) holds sign(sin)|sin|^0.4 over
    one period, ``fade`` (F + 1,) holds exp(-0.8 x) for x = (footprint * k)^2 in
    [0, F / 256] (0 beyond): waves finer than about two pixels fade out."""
    m = sel.shape[0]
    out = np.empty((m, 3), np.float32)
    nw = wave_k.shape[0]
    ns = sinpow.shape[0] - 1
    nf = fade.shape[0] - 1
    to_index = np.float32(ns / (2 * np.pi))
    for r in range(m):
        i = sel[r]
        g0 = g1 = g2 = np.float32(0.0)
        for j in range(nw):
            ph = (p_obj[i, 0] * wave_k[j, 0] + p_obj[i, 1] * wave_k[j, 1]
                  + p_obj[i, 2] * wave_k[j, 2] + wave_phase[j]) * to_index
            ph -= np.floor(ph / ns) * ns
            a = min(int(ph), ns - 1)
            w = sinpow[a] + (sinpow[a + 1] - sinpow[a]) * (ph - a)
            kf = footprint[i] * wave_kn[j]
            x = kf * kf * np.float32(256.0)
            if x >= nf:
                continue
            b = int(x)
            w *= fade[b] + (fade[b + 1] - fade[b]) * (x - b)
            g0 += w * wave_dirs[j, 0]
            g1 += w * wave_dirs[j, 1]
            g2 += w * wave_dirs[j, 2]
        g0, g1, g2 = g0 * amp, g1 * amp, g2 * amp
        n0, n1, n2 = n_obj[i, 0], n_obj[i, 1], n_obj[i, 2]
        gn = g0 * n0 + g1 * n1 + g2 * n2
        x0, x1, x2 = n0 + g0 - gn * n0, n1 + g1 - gn * n1, n2 + g2 - gn * n2
        inv = np.float32(1.0) / (np.sqrt(x0 * x0 + x1 * x1 + x2 * x2) + np.float32(1e-12))
        out[r, 0], out[r, 1], out[r, 2] = x0 * inv, x1 * inv, x2 * inv
    return out
