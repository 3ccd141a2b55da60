"""Geometric primitives of the replacing models: Box, Cylinder, Sphere, Cone.

All coordinates are in the object frame, metres.  Each primitive gives its
analytic volume, axis-aligned bounds, a closed triangle mesh, an exact signed
distance (negative inside), an inside test and outward normals.

Cylinders and cones are solids of revolution: their signed distance is the 2-D
distance, in the (radial, axial) half-plane, to the boundary of the profile
polygon (the axis itself is not a boundary), signed negative inside.

Tessellation (volume of the mesh against the analytic volume): cylinders and
cones use ``SECTIONS = 64`` segments (inscribed, -0.16 %), spheres an icosphere
with ``SPHERE_SUBDIVISIONS = 4`` (5120 faces, -0.22 %).  Boxes are exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

SECTIONS = 64
"""Segments around the axis of cylinder and cone meshes."""

SPHERE_SUBDIVISIONS = 4
"""Icosphere subdivisions of sphere meshes."""

TESSELLATION_REL_ERROR = {"box": 0.0, "cylinder": 1.7e-3, "cone": 1.7e-3, "sphere": 2.3e-3}
"""Relative volume deficit of the default meshes against the analytic volume."""

_EPS = 1e-12


def _points(points) -> np.ndarray:
    """(N, 3) float64 view of ``points``; raises ValueError on another shape."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    return p


def _vec3(value, what: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be 3 finite numbers, got {value!r}")
    v = v.copy()
    v.setflags(write=False)
    return v


def _unit(value, what: str) -> np.ndarray:
    v = np.array(_vec3(value, what))
    n = np.linalg.norm(v)
    if n < 1e-9:
        raise ValueError(f"{what} must be a non-zero vector, got {value!r}")
    v = v / n
    v.setflags(write=False)
    return v


def _positive(value, what: str) -> float:
    x = float(value)
    if not (np.isfinite(x) and x > 0.0):
        raise ValueError(f"{what} must be a positive finite number, got {value!r}")
    return x


def _segment_distances(q: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distances (N, S) from 2-D points q (N, 2) to segments segs (S, 2, 2)."""
    a, b = segs[:, 0], segs[:, 1]
    ab = b - a
    t = np.einsum("nsk,sk->ns", q[:, None, :] - a[None], ab) / np.einsum("sk,sk->s", ab, ab)
    t = np.clip(t, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(q[:, None, :] - closest, axis=-1)


def _perpendicular(axis: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to the unit vector ``axis``."""
    e = np.eye(3)[int(np.argmin(np.abs(axis)))]
    v = np.cross(axis, e)
    return v / np.linalg.norm(v)


class _Revolved:
    """Shared SDF and normals of a solid of revolution (profile in (rho, z))."""

    def _frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(origin (3,), unit axis (3,)) of the (rho, z) coordinates."""
        raise NotImplementedError

    def _profile(self) -> tuple[np.ndarray, np.ndarray]:
        """Boundary segments (S, 2, 2) and their outward unit normals (S, 2)."""
        raise NotImplementedError

    def _inside_rz(self, rho: np.ndarray, z: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _rz(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        origin, axis = self._frame()
        d = _points(points) - origin
        z = d @ axis
        radial = d - z[:, None] * axis
        return np.linalg.norm(radial, axis=1), z, radial

    def contains(self, points) -> np.ndarray:
        """(N,) bool, True where points (N, 3) lie inside or on the solid."""
        rho, z, _ = self._rz(points)
        return self._inside_rz(rho, z)

    def sdf(self, points) -> np.ndarray:
        """(N,) float64 exact signed distance of points (N, 3); negative inside."""
        rho, z, _ = self._rz(points)
        segs, _ = self._profile()
        dist = _segment_distances(np.stack([rho, z], axis=1), segs).min(axis=1)
        return np.where(self._inside_rz(rho, z), -dist, dist)

    def normals(self, points) -> np.ndarray:
        """(N, 3) outward unit normals of the nearest surface piece (side or cap)."""
        _, axis = self._frame()
        rho, z, radial = self._rz(points)
        segs, seg_normals = self._profile()
        idx = np.argmin(_segment_distances(np.stack([rho, z], axis=1), segs), axis=1)
        n2 = seg_normals[idx]
        safe = rho > 1e-12
        ru = np.where(safe[:, None], radial / np.where(safe, rho, 1.0)[:, None],
                      _perpendicular(axis)[None])
        n = n2[:, :1] * ru + n2[:, 1:] * axis[None]
        return n / np.linalg.norm(n, axis=1, keepdims=True)


@dataclass(frozen=True, eq=False)
class Box:
    """Axis-aligned box in the object frame."""

    size: np.ndarray
    """(3,) float64 edge lengths (sx, sy, sz), metres."""
    center: np.ndarray
    """(3,) float64 centre, object frame."""

    kind = "box"

    def __post_init__(self):
        size = _vec3(self.size, "Box.size")
        for s in size:
            _positive(s, "Box.size")
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "center", _vec3(self.center, "Box.center"))

    @property
    def volume(self) -> float:
        return float(np.prod(self.size))

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) min and max corners."""
        return np.stack([self.center - self.size / 2, self.center + self.size / 2])

    def mesh(self, sections: int = SECTIONS) -> trimesh.Trimesh:
        """Closed 12-triangle mesh (``sections`` is ignored)."""
        return trimesh.creation.box(
            extents=self.size, transform=trimesh.transformations.translation_matrix(self.center)
        )

    def contains(self, points) -> np.ndarray:
        """(N,) bool, True inside or on the box."""
        return np.all(np.abs(_points(points) - self.center) <= self.size / 2, axis=1)

    def sdf(self, points) -> np.ndarray:
        """(N,) float64 exact signed distance; negative inside."""
        q = np.abs(_points(points) - self.center) - self.size / 2
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        return outside + np.minimum(q.max(axis=1), 0.0)

    def normals(self, points) -> np.ndarray:
        """(N, 3) outward normal of the face whose plane is nearest to each point."""
        d = _points(points) - self.center
        q = np.abs(d) - self.size / 2
        i = np.argmax(q, axis=1)
        n = np.zeros_like(d)
        rows = np.arange(len(d))
        n[rows, i] = np.where(d[rows, i] < 0.0, -1.0, 1.0)
        return n

    def to_dict(self) -> dict:
        return {"primitive": "box", "size": self.size.tolist(), "center": self.center.tolist()}


@dataclass(frozen=True, eq=False)
class Cylinder(_Revolved):
    """Capped cylinder of radius r and length h along ``axis``, centred at ``center``."""

    r: float
    """Radius, metres."""
    h: float
    """Length along the axis, metres."""
    axis: np.ndarray
    """(3,) float64 unit axis, object frame."""
    center: np.ndarray
    """(3,) float64 centre, object frame."""

    kind = "cylinder"

    def __post_init__(self):
        object.__setattr__(self, "r", _positive(self.r, "Cylinder.r"))
        object.__setattr__(self, "h", _positive(self.h, "Cylinder.h"))
        object.__setattr__(self, "axis", _unit(self.axis, "Cylinder.axis"))
        object.__setattr__(self, "center", _vec3(self.center, "Cylinder.center"))

    @property
    def volume(self) -> float:
        return float(np.pi * self.r**2 * self.h)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) min and max corners of the exact solid."""
        a = self.axis
        ext = np.abs(a) * self.h / 2 + self.r * np.sqrt(np.clip(1.0 - a**2, 0.0, None))
        return np.stack([self.center - ext, self.center + ext])

    def _frame(self):
        return self.center, self.axis

    def _profile(self):
        r, hh = self.r, self.h / 2
        segs = np.array([[[0, -hh], [r, -hh]], [[r, -hh], [r, hh]], [[r, hh], [0, hh]]], float)
        return segs, np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0]])

    def _inside_rz(self, rho, z):
        return (rho <= self.r) & (np.abs(z) <= self.h / 2)

    def mesh(self, sections: int = SECTIONS) -> trimesh.Trimesh:
        """Closed mesh with ``sections`` segments around the axis."""
        T = (trimesh.transformations.translation_matrix(self.center)
             @ trimesh.geometry.align_vectors([0.0, 0.0, 1.0], self.axis))
        return trimesh.creation.cylinder(radius=self.r, height=self.h, sections=sections,
                                         transform=T)

    def to_dict(self) -> dict:
        return {"primitive": "cylinder", "r": self.r, "h": self.h,
                "axis": self.axis.tolist(), "center": self.center.tolist()}


@dataclass(frozen=True, eq=False)
class Sphere:
    """Sphere of radius r centred at ``center``."""

    r: float
    """Radius, metres."""
    center: np.ndarray
    """(3,) float64 centre, object frame."""

    kind = "sphere"

    def __post_init__(self):
        object.__setattr__(self, "r", _positive(self.r, "Sphere.r"))
        object.__setattr__(self, "center", _vec3(self.center, "Sphere.center"))

    @property
    def volume(self) -> float:
        return float(4.0 / 3.0 * np.pi * self.r**3)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) min and max corners."""
        return np.stack([self.center - self.r, self.center + self.r])

    def mesh(self, sections: int = SECTIONS) -> trimesh.Trimesh:
        """Icosphere with ``SPHERE_SUBDIVISIONS`` (``sections`` is ignored)."""
        m = trimesh.creation.icosphere(subdivisions=SPHERE_SUBDIVISIONS, radius=self.r)
        m.apply_translation(self.center)
        return m

    def contains(self, points) -> np.ndarray:
        """(N,) bool, True inside or on the sphere."""
        return np.linalg.norm(_points(points) - self.center, axis=1) <= self.r

    def sdf(self, points) -> np.ndarray:
        """(N,) float64 exact signed distance; negative inside."""
        return np.linalg.norm(_points(points) - self.center, axis=1) - self.r

    def normals(self, points) -> np.ndarray:
        """(N, 3) radial unit normals (+z at the centre itself)."""
        d = _points(points) - self.center
        n = np.linalg.norm(d, axis=1, keepdims=True)
        out = np.where(n > _EPS, d / np.where(n > _EPS, n, 1.0), 0.0)
        out[n[:, 0] <= _EPS] = (0.0, 0.0, 1.0)
        return out

    def to_dict(self) -> dict:
        return {"primitive": "sphere", "r": self.r, "center": self.center.tolist()}


@dataclass(frozen=True, eq=False)
class Cone(_Revolved):
    """Capped cone: apex at ``apex``, base disc of radius r at apex + h * axis."""

    r: float
    """Base radius, metres."""
    h: float
    """Height from apex to base along the axis, metres."""
    apex: np.ndarray
    """(3,) float64 apex, object frame."""
    axis: np.ndarray
    """(3,) float64 unit axis from apex towards the base, object frame."""

    kind = "cone"

    def __post_init__(self):
        object.__setattr__(self, "r", _positive(self.r, "Cone.r"))
        object.__setattr__(self, "h", _positive(self.h, "Cone.h"))
        object.__setattr__(self, "apex", _vec3(self.apex, "Cone.apex"))
        object.__setattr__(self, "axis", _unit(self.axis, "Cone.axis"))

    @property
    def volume(self) -> float:
        return float(np.pi * self.r**2 * self.h / 3.0)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) min and max corners of the exact solid (apex and base disc)."""
        a = self.axis
        base = self.apex + self.h * a
        ext = self.r * np.sqrt(np.clip(1.0 - a**2, 0.0, None))
        return np.stack([np.minimum(self.apex, base - ext), np.maximum(self.apex, base + ext)])

    def _frame(self):
        return self.apex, self.axis

    def _profile(self):
        r, h = self.r, self.h
        slant = np.hypot(r, h)
        segs = np.array([[[0.0, 0.0], [r, h]], [[r, h], [0.0, h]]])
        return segs, np.array([[h / slant, -r / slant], [0.0, 1.0]])

    def _inside_rz(self, rho, z):
        return (z >= 0.0) & (z <= self.h) & (rho * self.h <= self.r * z)

    def mesh(self, sections: int = SECTIONS) -> trimesh.Trimesh:
        """Closed mesh with ``sections`` segments around the axis."""
        # trimesh puts the base at z = 0 and the apex at z = h: turn it over (a rotation)
        flip = np.diag([1.0, -1.0, -1.0, 1.0])
        flip[2, 3] = self.h
        T = (trimesh.transformations.translation_matrix(self.apex)
             @ trimesh.geometry.align_vectors([0.0, 0.0, 1.0], self.axis) @ flip)
        m = trimesh.creation.cone(radius=self.r, height=self.h, sections=sections)
        m.apply_transform(T)
        return m

    def to_dict(self) -> dict:
        return {"primitive": "cone", "r": self.r, "h": self.h,
                "apex": self.apex.tolist(), "axis": self.axis.tolist()}


Primitive = Box | Cylinder | Sphere | Cone
"""Any of the four primitive types."""

PRIMITIVE_TYPES: dict[str, type] = {"box": Box, "cylinder": Cylinder, "sphere": Sphere,
                                    "cone": Cone}
"""Primitive name in template files -> class."""


def primitive_attributes(prim: Primitive) -> np.ndarray:
    """Flat float64 attribute vector of a primitive, the layout ``PrimitiveStack`` reads:
    box (sx, sy, sz, cx, cy, cz); sphere (r, cx, cy, cz); cylinder (r, h, ax, ay, az,
    cx, cy, cz); cone (r, h, apex xyz, axis xyz)."""
    if prim.kind == "box":
        return np.concatenate([prim.size, prim.center])
    if prim.kind == "sphere":
        return np.concatenate([[prim.r], prim.center])
    if prim.kind == "cylinder":
        return np.concatenate([[prim.r, prim.h], prim.axis, prim.center])
    return np.concatenate([[prim.r, prim.h], prim.apex, prim.axis])


def _safe_unit(v: np.ndarray, n: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    ok = n > _EPS
    return np.where(ok[..., None], v / np.where(ok, n, 1.0)[..., None], fallback)


_PERP_CACHE: dict[bytes, np.ndarray] = {}


class PrimitiveStack:
    """Every primitive of a model in one vectorised signed distance with its gradient.

    ``sdf`` equals the minimum of the primitives' own ``sdf`` (to rounding);
    ``sdf_grad`` also gives the spatial gradient of that minimum (the outward unit
    normal of the nearest surface of the part that attains it), analytic.  Built
    from primitives or from their ``primitive_attributes`` (fast re-instantiation
    when only the numbers change).
    """

    def __init__(self, kinds: tuple[str, ...], attributes: list[np.ndarray]):
        self.kinds = tuple(kinds)
        # original index of each primitive in the evaluation order (by kind)
        self._order = np.array([i for k in ("box", "sphere", "cylinder", "cone")
                                for i, kk in enumerate(kinds) if kk == k], np.int64)
        by = {k: [a for kk, a in zip(kinds, attributes, strict=True) if kk == k]
              for k in ("box", "sphere", "cylinder", "cone")}
        b = np.array(by["box"], np.float64).reshape(-1, 6)
        self._box = (b[:, 3:6], 0.5 * b[:, 0:3])
        s = np.array(by["sphere"], np.float64).reshape(-1, 4)
        self._sph = (s[:, 1:4], s[:, 0])
        c = np.array(by["cylinder"], np.float64).reshape(-1, 8)
        self._cyl = (c[:, 5:8], c[:, 2:5], c[:, 0], 0.5 * c[:, 1], self._perps(c[:, 2:5]))
        k = np.array(by["cone"], np.float64).reshape(-1, 8)
        self._cone = (k[:, 2:5], k[:, 5:8], k[:, 0], k[:, 1], self._perps(k[:, 5:8]))

    @staticmethod
    def _perps(axes: np.ndarray) -> np.ndarray:
        """(1, n, 3) radial direction used on the axis itself (as ``_Revolved.normals``)."""
        if not len(axes):
            return axes.reshape(1, 0, 3)
        key = axes.tobytes()
        out = _PERP_CACHE.get(key)
        if out is None:
            out = np.array([_perpendicular(a) for a in axes]).reshape(1, -1, 3)
            if len(_PERP_CACHE) > 256:
                _PERP_CACHE.clear()
            _PERP_CACHE[key] = out
        return out

    @classmethod
    def from_primitives(cls, prims) -> PrimitiveStack:
        prims = list(prims)
        return cls(tuple(p.kind for p in prims), [primitive_attributes(p) for p in prims])

    def sdf(self, points) -> np.ndarray:
        """(N,) float64 signed distance (minimum over the primitives)."""
        return self._eval(_points(points), grad=False)[0]

    def sdf_grad(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(N,) signed distance and (N, 3) its spatial gradient (unit vectors)."""
        return self._eval(_points(points), grad=True)[:2]

    def sdf_grad_attributes(self, points):
        """Signed distance (N,), gradient (N, 3), the derivative (N, 8) of the signed
        distance with respect to the ``primitive_attributes`` of the primitive that
        attains the minimum (zero-padded; axes held fixed), and that primitive's index
        (N,) in construction order."""
        return self._eval(_points(points), grad=True)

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
