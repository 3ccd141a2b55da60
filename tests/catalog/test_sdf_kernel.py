"""The compiled ``PrimitiveStack`` against the NumPy form it replaced, to the bit.

Exact on this machine's NumPy (2.4): the kernel repeats the NumPy form's summation
orders, ``np.einsum``'s included, so a NumPy whose einsum adds in another order would
fail here first, and a fit would then differ from the NumPy form's in the last bits."""

import numpy as np
import pytest

from orbitsight.catalog import CLASS_NAMES
from orbitsight.catalog.primitives import (
    _EPS,
    Box,
    Cone,
    Cylinder,
    PrimitiveStack,
    Sphere,
    _perps,
    primitive_attributes,
)
from orbitsight.fit.fastsdf import parametric_sdf

# The NumPy form of PrimitiveStack's evaluation as it was before the compiled kernel
# (orbitsight.catalog._sdf_kernel) replaced it, kept verbatim as the reference.

def _safe_unit(v, n, fallback):
    ok = n > _EPS
    return np.where(ok[..., None], v / np.where(ok, n, 1.0)[..., None], fallback)


class NumpyStack:
    """(kinds, attributes) as ``PrimitiveStack`` takes them, evaluated with NumPy."""

    def __init__(self, kinds, attributes, perps):
        self._order = np.array([i for k in ("box", "sphere", "cylinder", "cone")
                                for i, kk in enumerate(kinds) if kk == k], np.int64)
        by = {k: [a for kk, a in zip(kinds, attributes, strict=True) if kk == k]
              for k in ("box", "sphere", "cylinder", "cone")}
        b = np.array(by["box"], np.float64).reshape(-1, 6)
        self._box = (b[:, 3:6], 0.5 * b[:, 0:3])
        s = np.array(by["sphere"], np.float64).reshape(-1, 4)
        self._sph = (s[:, 1:4], s[:, 0])
        c = np.array(by["cylinder"], np.float64).reshape(-1, 8)
        self._cyl = (c[:, 5:8], c[:, 2:5], c[:, 0], 0.5 * c[:, 1], perps(c[:, 2:5]))
        k = np.array(by["cone"], np.float64).reshape(-1, 8)
        self._cone = (k[:, 2:5], k[:, 5:8], k[:, 0], k[:, 1], perps(k[:, 5:8]))

    def _eval(self, q: np.ndarray, grad: bool):
        vals, grads = [], []
        for fn, args in ((self._box_eval, self._box), (self._sph_eval, self._sph),
                         (self._cyl_eval, self._cyl), (self._cone_eval, self._cone)):
            if len(args[0]):
                v, g = fn(q, *args, grad)
                vals.append(v)
                grads.append(g)
        v = np.concatenate(vals, axis=1) if len(vals) > 1 else vals[0]
        i = np.argmin(v, axis=1)
        rows = np.arange(len(q))
        s = v[rows, i]
        if not grad:
            return s, None
        g = np.concatenate([gg[0] for gg in grads], axis=1) if len(grads) > 1 else grads[0][0]
        dA = np.concatenate([gg[1] for gg in grads], axis=1) if len(grads) > 1 else grads[0][1]
        return s, g[rows, i], dA[rows, i], self._order[i]

    @staticmethod
    def _box_eval(q, c, hs, grad):
        d = q[:, None, :] - c[None]
        qq = np.abs(d) - hs[None]
        mq = np.maximum(qq, 0.0)
        out = np.sqrt(np.sum(mq * mq, axis=2))
        inq = qq.max(axis=2)
        v = out + np.minimum(inq, 0.0)
        if not grad:
            return v, None
        sgn = np.where(d < 0.0, -1.0, 1.0)
        face = np.zeros_like(d)
        np.put_along_axis(face, np.argmax(qq, axis=2)[..., None], 1.0, axis=2)
        pos = out > _EPS
        g = sgn * np.where(pos[..., None], mq / np.where(pos, out, 1.0)[..., None], face)
        dA = np.concatenate([-0.5 * np.abs(g), -g, np.zeros(g.shape[:2] + (2,))], axis=2)
        return v, (g, dA)

    @staticmethod
    def _sph_eval(q, c, r, grad):
        d = q[:, None, :] - c[None]
        n = np.sqrt(np.sum(d * d, axis=2))
        v = n - r[None]
        if not grad:
            return v, None
        g = _safe_unit(d, n, np.array([0.0, 0.0, 1.0]))
        z = np.zeros(g.shape[:2] + (1,))
        return v, (g, np.concatenate([z - 1.0, -g, z, z, z, z], axis=2))

    @staticmethod
    def _revolve(q, o, a):
        d = q[:, None, :] - o[None]
        z = np.einsum("nkj,kj->nk", d, a)
        radial = d - z[..., None] * a[None]
        rho = np.sqrt(np.sum(radial * radial, axis=2))
        return z, radial, rho

    @classmethod
    def _cyl_eval(cls, q, c, a, r, hh, perp, grad):
        z, radial, rho = cls._revolve(q, c, a)
        dr = rho - r[None]
        dz = np.abs(z) - hh[None]
        mr, mz = np.maximum(dr, 0.0), np.maximum(dz, 0.0)
        out = np.sqrt(mr * mr + mz * mz)
        v = np.minimum(np.maximum(dr, dz), 0.0) + out
        if not grad:
            return v, None
        pos = out > _EPS
        den = np.where(pos, out, 1.0)
        side = dr >= dz
        g_r = np.where(pos, mr / den, side.astype(float))
        g_zu = np.where(pos, mz / den, (~side).astype(float))
        g_z = g_zu * np.where(z < 0.0, -1.0, 1.0)
        ru = _safe_unit(radial, rho, perp)
        g = g_r[..., None] * ru + g_z[..., None] * a[None]
        zero = np.zeros(g.shape[:2] + (3,))
        dA = np.concatenate([-g_r[..., None], -0.5 * g_zu[..., None], zero, -g], axis=2)
        return v, (g, dA)

    @classmethod
    def _cone_eval(cls, q, o, a, r, h, perp, grad):
        z, radial, rho = cls._revolve(q, o, a)
        R, H = r[None], h[None]
        # slant segment (0, 0) -> (r, h)
        L2 = R * R + H * H
        t = np.clip((rho * R + z * H) / L2, 0.0, 1.0)
        er, ez = rho - t * R, z - t * H
        d1 = np.sqrt(er * er + ez * ez)
        # base segment (r, h) -> (0, h)
        cr = np.clip(rho, 0.0, R)
        fr, fz = rho - cr, z - H
        d2 = np.sqrt(fr * fr + fz * fz)
        inside = (z >= 0.0) & (z <= H) & (rho * H <= R * z)
        first = d1 <= d2
        dist = np.where(first, d1, d2)
        v = np.where(inside, -dist, dist)
        if not grad:
            return v, None
        sl = np.sqrt(L2)
        gr = np.where(first, er, fr)
        gz = np.where(first, ez, fz)
        pos = dist > _EPS
        den = np.where(pos, dist, 1.0) * np.where(inside, -1.0, 1.0)
        g_r = np.where(pos, gr / den, np.where(first, H / sl, 0.0))
        g_z = np.where(pos, gz / den, np.where(first, -R / sl, 1.0))
        ru = _safe_unit(radial, rho, perp)
        g = g_r[..., None] * ru + g_z[..., None] * a[None]
        wt = np.where(first, t, 1.0)  # envelope: how the closest point moves with r, h
        dA = np.concatenate([(-g_r * wt)[..., None], (-g_z * wt)[..., None], -g,
                             np.zeros(g.shape[:2] + (3,))], axis=2)
        return v, (g, dA)


def _reference(kinds, attributes) -> NumpyStack:
    return NumpyStack(kinds, attributes, lambda axes: _perps(axes).reshape(1, -1, 3))


def _points(rng, centres, n=2000):
    """Points around the parts, on their centres and axes' origins, and a NaN row."""
    q = rng.normal(size=(n, 3)) * rng.uniform(0.05, 0.6)
    q[:len(centres)] = centres
    q[-1] = np.nan
    return q


def _assert_same(st, ref, q):
    s, g, dA, win = st.sdf_grad_attributes(q)
    s0, g0, dA0, i0 = ref._eval(q, grad=True)
    np.testing.assert_array_equal(s, s0)
    ok = np.isfinite(q).all(axis=1)  # a NaN point: NaN distance, and no direction (below)
    np.testing.assert_array_equal(g[ok], g0[ok])
    np.testing.assert_array_equal(dA[ok], dA0[ok])
    np.testing.assert_array_equal(win[ok], i0[ok])
    assert np.isnan(g[~ok]).all() and np.isnan(dA[~ok]).all()
    np.testing.assert_array_equal(st.sdf(q), ref._eval(q, grad=False)[0])


@pytest.mark.parametrize("cls", CLASS_NAMES)
@pytest.mark.parametrize("lod", [0, 1, 2])
def test_compiled_stack_is_the_numpy_stack_to_the_bit(cls, lod):
    ps = parametric_sdf(cls, lod)
    lo, hi = np.array([ps.template.param_ranges[n] for n in ps.names]).T
    rng = np.random.default_rng(lod * 100 + CLASS_NAMES.index(cls))
    for _ in range(5):
        x = lo + rng.random(len(lo)) * (hi - lo)
        p = dict(zip(ps.names, x.tolist(), strict=True))
        prims = [part.primitive for part in ps.template.instantiate(p, lod=lod).parts]
        st = PrimitiveStack.from_primitives(prims)
        ref = _reference(st.kinds, [np.asarray(a) for a in _attributes(prims)])
        _assert_same(st, ref, _points(rng, st._packed[:, :3]))


def _attributes(prims):
    return [primitive_attributes(p) for p in prims]


def test_degenerate_points_take_the_numpy_fallbacks():
    """On a cylinder's or cone's axis, at a sphere's centre, inside a box on a tie of
    faces, at a cone's apex and rim: the fallback directions, as before."""
    prims = [Box(size=np.array([0.2, 0.2, 0.4]), center=np.zeros(3)),
             Sphere(r=0.1, center=np.array([1.0, 0.0, 0.0])),
             Cylinder(r=0.05, h=0.3, axis=np.array([0.0, 1.0, 0.0]),
                      center=np.array([0.0, 2.0, 0.0])),
             Cone(r=0.1, h=0.2, apex=np.array([0.0, 0.0, 3.0]),
                  axis=np.array([1.0, 1.0, 0.0]) / np.sqrt(2))]
    st = PrimitiveStack.from_primitives(prims)
    ref = _reference(st.kinds, _attributes(prims))
    a = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    apex = np.array([0.0, 0.0, 3.0])
    q = np.array([[0, 0, 0], [0.1, 0.1, 0.0], [1, 0, 0], [0, 2, 0], [0, 2.15, 0], apex,
                  apex + 0.1 * a, apex + 0.2 * a, apex + 0.2 * a + [0, 0, 0.1]], np.float64)
    _assert_same(st, ref, q)


def test_an_empty_stack_is_refused():
    with pytest.raises(ValueError, match="at least one primitive"):
        PrimitiveStack((), [])
