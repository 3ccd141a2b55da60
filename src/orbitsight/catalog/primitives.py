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
