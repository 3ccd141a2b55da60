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

from orbitsight.catalog import _sdf_kernel as _k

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


_PERP_CACHE: dict[bytes, np.ndarray] = {}


def _perps(axes: np.ndarray) -> np.ndarray:
    """(n, 3) radial direction used on each axis itself (as ``_Revolved.normals``)."""
    if not len(axes):
        return axes.reshape(0, 3)
    key = axes.tobytes()
    out = _PERP_CACHE.get(key)
    if out is None:
        out = np.array([_perpendicular(a) for a in axes]).reshape(-1, 3)
        if len(_PERP_CACHE) > 256:
            _PERP_CACHE.clear()
        _PERP_CACHE[key] = out
    return out


class PrimitiveStack:
    """Every primitive of a model in one compiled signed distance with its gradient.

    ``sdf`` equals the minimum of the primitives' own ``sdf`` (to rounding);
    ``sdf_grad`` also gives the spatial gradient of that minimum (the outward unit
    normal of the nearest surface of the part that attains it), analytic.  Built
    from primitives or from their ``primitive_attributes`` (fast re-instantiation
    when only the numbers change).  The loops are ``catalog._sdf_kernel``'s (Numba).
    """

    def __init__(self, kinds: tuple[str, ...], attributes: list[np.ndarray]):
        self.kinds = tuple(kinds)
        if not self.kinds:
            raise ValueError("a PrimitiveStack needs at least one primitive")
        # original index of each primitive in the evaluation order (by kind)
        self._order = np.array([i for k in ("box", "sphere", "cylinder", "cone")
                                for i, kk in enumerate(kinds) if kk == k], np.int64)
        by = {k: [a for kk, a in zip(kinds, attributes, strict=True) if kk == k]
              for k in ("box", "sphere", "cylinder", "cone")}
        rows = []
        b = np.array(by["box"], np.float64).reshape(-1, 6)
        rows.append(np.hstack([b[:, 3:6], 0.5 * b[:, 0:3], np.zeros((len(b), 5))]))
        s = np.array(by["sphere"], np.float64).reshape(-1, 4)
        rows.append(np.hstack([s[:, 1:4], s[:, :1], np.zeros((len(s), 7))]))
        c = np.array(by["cylinder"], np.float64).reshape(-1, 8)
        rows.append(np.hstack([c[:, 5:8], c[:, 2:5], c[:, :1], 0.5 * c[:, 1:2],
                               _perps(c[:, 2:5])]))
        k = np.array(by["cone"], np.float64).reshape(-1, 8)
        rows.append(np.hstack([k[:, 2:5], k[:, 5:8], k[:, 0:2], _perps(k[:, 5:8])]))
        self._packed = np.ascontiguousarray(np.vstack(rows))
        self._codes = np.repeat(np.array([_k.BOX, _k.SPHERE, _k.CYLINDER, _k.CONE], np.int64),
                                [len(b), len(s), len(c), len(k)])

    @classmethod
    def from_primitives(cls, prims) -> PrimitiveStack:
        prims = list(prims)
        return cls(tuple(p.kind for p in prims), [primitive_attributes(p) for p in prims])

    def sdf(self, points) -> np.ndarray:
        """(N,) float64 signed distance (minimum over the primitives)."""
        return _k.stack_sdf(np.ascontiguousarray(_points(points)), self._codes, self._packed)

    def sdf_grad(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(N,) signed distance and (N, 3) its spatial gradient (unit vectors)."""
        return self.sdf_grad_attributes(points)[:2]

    def sdf_grad_attributes(self, points):
        """Signed distance (N,), gradient (N, 3), the derivative (N, 8) of the signed
        distance with respect to the ``primitive_attributes`` of the primitive that
        attains the minimum (zero-padded; axes held fixed), and that primitive's index
        (N,) in construction order."""
        s, g, dA, win = _k.stack_sdf_grad(np.ascontiguousarray(_points(points)), self._codes,
                                          self._packed)
        return s, g, dA, self._order[win]
