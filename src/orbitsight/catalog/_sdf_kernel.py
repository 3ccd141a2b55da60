"""Compiled signed distance of a ``PrimitiveStack`` (Numba).

The NumPy form evaluated every primitive at every point and kept (N, parts, 8)
temporaries for the gradient and the attribute derivatives, though only the part
attaining the minimum is used: at the fit's 200 points a call was mostly NumPy's
per-call overhead.  Here one loop over the points finds the nearest part and
then differentiates that part alone.

Every value is computed with the NumPy form's operations in its order, so the two
agree to the bit (``tests/test_sdf_kernel.py``): a fit is the same fit either way.
Two orders are not the obvious ones: ``np.sum`` over 3 components adds
``(x0 + x1) + x2``, and ``np.einsum("nkj,kj->nk")`` (the axial coordinate of the
revolved parts) adds ``(x0 + x2) + x1``.

Packed layout, one row of 11 floats per primitive, in evaluation order (the
boxes, spheres, cylinders and cones, each kind in construction order):

* box (``BOX``): centre 0:3, half sizes 3:6;
* sphere (``SPHERE``): centre 0:3, radius 3;
* cylinder (``CYLINDER``): centre 0:3, axis 3:6, radius 6, half height 7, radial
  direction used on the axis itself 8:11;
* cone (``CONE``): apex 0:3, axis 3:6, base radius 6, height 7, radial direction
  8:11.

Compiled on first use and cached on disk beside this module.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_JIT = {"cache": True, "nogil": True, "boundscheck": False}

BOX, SPHERE, CYLINDER, CONE = 0, 1, 2, 3
_EPS = 1e-12


@numba.njit(**_JIT)
def _max(a, b):
    return a if a >= b or a != a else b  # np.maximum: a NaN propagates


@numba.njit(**_JIT)
def _min(a, b):
    return a if a <= b or a != a else b  # np.minimum: a NaN propagates


@numba.njit(**_JIT)
def _clip(x, lo, hi):
    return _min(_max(x, lo), hi)


@numba.njit(**_JIT)
def _revolve(q, P, i):
    """Axial coordinate z, radial vector (r0, r1, r2) and its length rho."""
    d0, d1, d2 = q[0] - P[i, 0], q[1] - P[i, 1], q[2] - P[i, 2]
    z = (d0 * P[i, 3] + d2 * P[i, 5]) + d1 * P[i, 4]
    r0, r1, r2 = d0 - z * P[i, 3], d1 - z * P[i, 4], d2 - z * P[i, 5]
    return z, r0, r1, r2, math.sqrt((r0 * r0 + r1 * r1) + r2 * r2)


@numba.njit(**_JIT)
def _box(q, P, i):
    """A box's per-axis excess a (3 values), its positive part m (3) and |m|."""
    a0 = abs(q[0] - P[i, 0]) - P[i, 3]
    a1 = abs(q[1] - P[i, 1]) - P[i, 4]
    a2 = abs(q[2] - P[i, 2]) - P[i, 5]
    m0, m1, m2 = _max(a0, 0.0), _max(a1, 0.0), _max(a2, 0.0)
    return a0, a1, a2, m0, m1, m2, math.sqrt((m0 * m0 + m1 * m1) + m2 * m2)


@numba.njit(**_JIT)
def _sphere(q, P, i):
    """The offset from a sphere's centre (3 values) and its length."""
    d0, d1, d2 = q[0] - P[i, 0], q[1] - P[i, 1], q[2] - P[i, 2]
    return d0, d1, d2, math.sqrt((d0 * d0 + d1 * d1) + d2 * d2)


@numba.njit(**_JIT)
def _cylinder(z, rho, P, i):
    """A cylinder's radial and axial excess, their positive parts and their length."""
    dr, dz = rho - P[i, 6], abs(z) - P[i, 7]
    mr, mz = _max(dr, 0.0), _max(dz, 0.0)
    return dr, dz, mr, mz, math.sqrt(mr * mr + mz * mz)


@numba.njit(**_JIT)
def _cone(z, rho, P, i):
    """A cone's nearest point on the slant (parameter t, offset er, ez, distance d1) and
    on the base (offset fr, fz, distance d2), and whether (rho, z) lies inside."""
    R, H = P[i, 6], P[i, 7]
    t = _clip((rho * R + z * H) / (R * R + H * H), 0.0, 1.0)
    er, ez = rho - t * R, z - t * H
    fr, fz = rho - _clip(rho, 0.0, R), z - H
    inside = (z >= 0.0) and (z <= H) and (rho * H <= R * z)
    return t, er, ez, math.sqrt(er * er + ez * ez), fr, fz, math.sqrt(fr * fr + fz * fz), inside


@numba.njit(**_JIT)
def _value(q, kind, P, i):
    """Signed distance of the point q (3,) to packed primitive i."""
    if kind == BOX:
        a0, a1, a2, _, _, _, out = _box(q, P, i)
        return out + _min(_max(_max(a0, a1), a2), 0.0)
    if kind == SPHERE:
        return _sphere(q, P, i)[3] - P[i, 3]
    z, _, _, _, rho = _revolve(q, P, i)
    if kind == CYLINDER:
        dr, dz, _, _, out = _cylinder(z, rho, P, i)
        return _min(_max(dr, dz), 0.0) + out
    _, _, _, d1, _, _, d2, inside = _cone(z, rho, P, i)
    dist = d1 if d1 <= d2 else d2
    return -dist if inside else dist


@numba.njit(**_JIT)
def _derivatives(q, kind, P, i, g, dA, k):
    """Spatial gradient g[k] (3,) and attribute derivatives dA[k] (8,) of packed
    primitive i at q."""
    for j in range(8):
        dA[k, j] = 0.0
    if kind == BOX:
        a0, a1, a2, m0, m1, m2, out = _box(q, P, i)
        face = 0 if a0 >= a1 and a0 >= a2 else (1 if a1 >= a2 else 2)  # np.argmax
        for j in range(3):
            m = m0 if j == 0 else (m1 if j == 1 else m2)
            sgn = -1.0 if q[j] - P[i, j] < 0.0 else 1.0
            g[k, j] = sgn * (m / out) if out > _EPS else sgn * (1.0 if j == face else 0.0)
            dA[k, j] = -0.5 * abs(g[k, j])
            dA[k, 3 + j] = -g[k, j]
        return
    if kind == SPHERE:
        d0, d1, d2, n = _sphere(q, P, i)
        if n > _EPS:
            g[k, 0], g[k, 1], g[k, 2] = d0 / n, d1 / n, d2 / n
        else:
            g[k, 0], g[k, 1], g[k, 2] = 0.0, 0.0, 1.0
        dA[k, 0] = -1.0
        for j in range(3):
            dA[k, 1 + j] = -g[k, j]
        return
    z, r0, r1, r2, rho = _revolve(q, P, i)
    if kind == CYLINDER:
        dr, dz, mr, mz, out = _cylinder(z, rho, P, i)
        if out > _EPS:
            g_r, g_zu = mr / out, mz / out
        else:
            g_r, g_zu = (1.0, 0.0) if dr >= dz else (0.0, 1.0)
        g_z = g_zu * (-1.0 if z < 0.0 else 1.0)
        wt = 1.0
    else:
        R, H = P[i, 6], P[i, 7]
        t, er, ez, d1, fr, fz, d2, inside = _cone(z, rho, P, i)
        first = d1 <= d2
        dist = d1 if first else d2
        if dist > _EPS:
            den = dist * (-1.0 if inside else 1.0)
            g_r, g_z = (er if first else fr) / den, (ez if first else fz) / den
        else:
            sl = math.sqrt(R * R + H * H)
            g_r, g_z = (H / sl, -R / sl) if first else (0.0, 1.0)
        g_zu = 0.0
        wt = t if first else 1.0
    for j in range(3):
        rj = r0 if j == 0 else (r1 if j == 1 else r2)
        ru = rj / rho if rho > _EPS else P[i, 8 + j]
        g[k, j] = g_r * ru + g_z * P[i, 3 + j]
    if kind == CYLINDER:
        dA[k, 0], dA[k, 1] = -g_r, -0.5 * g_zu
        for j in range(3):
            dA[k, 5 + j] = -g[k, j]
    else:
        dA[k, 0], dA[k, 1] = -g_r * wt, -g_z * wt
        for j in range(3):
            dA[k, 2 + j] = -g[k, j]


@numba.njit(**_JIT)
def _nearest(q, kinds, P):
    best, win = np.nan, 0
    for i in range(len(kinds)):
        v = _value(q, kinds[i], P, i)
        if i == 0 or (best == best and (v != v or v < best)):
            best, win = v, i  # np.argmin: the first minimum, or the first NaN
    return best, win


@numba.njit(**_JIT)
def stack_sdf(points, kinds, P):
    """(N,) signed distance of (N, 3) points: the minimum over the packed primitives."""
    n = len(points)
    s = np.empty(n)
    for k in range(n):
        s[k] = _nearest(points[k], kinds, P)[0]
    return s


@numba.njit(**_JIT)
def stack_sdf_grad(points, kinds, P):
    """Signed distance (N,), its spatial gradient (N, 3), the attribute derivatives
    (N, 8) of the nearest primitive and that primitive's index (N,) in evaluation
    order.  Where the distance is NaN the gradient and derivatives are NaN too."""
    n = len(points)
    s, g, dA = np.empty(n), np.empty((n, 3)), np.empty((n, 8))
    win = np.empty(n, np.int64)
    for k in range(n):
        s[k], win[k] = _nearest(points[k], kinds, P)
        if s[k] != s[k]:  # a NaN point (or part): no direction
            g[k], dA[k] = np.nan, np.nan
            continue
        _derivatives(points[k], kinds[win[k]], P, win[k], g, dA, k)
    return s, g, dA, win
