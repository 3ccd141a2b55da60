"""A replacing model: a template instantiated at given parameters and level of detail."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from orbitsight.catalog.primitives import Primitive

if TYPE_CHECKING:
    from orbitsight.catalog.template import Template


MIN_FEATURE_M = 1e-4
"""Parts thinner than this may be dropped from the union mesh when degenerate, metres."""


def _thinnest(prim: Primitive) -> float:
    """Smallest extent of a primitive, metres."""
    if prim.kind == "box":
        return float(np.min(prim.size))
    if prim.kind == "sphere":
        return 2.0 * prim.r
    return min(2.0 * prim.r, prim.h)


@dataclass(frozen=True, eq=False)
class Part:
    """One primitive of a model with its level of detail and candidate materials."""

    name: str
    """Unique part name within the template."""
    group: str
    """Catalog part this primitive belongs to (fuel_tank 'shell' has three); else ``name``."""
    lod: int
    """Level of detail, 0, 1 or 2."""
    primitive: Primitive
    """Box, Cylinder, Sphere or Cone, object frame."""
    materials: tuple[str, ...]
    """Candidate material names; a renderer picks one per object instance."""
    face_materials: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    """Box faces ('+x', '-x', '+y', '-y', '+z', '-z') whose candidates replace ``materials``."""

    def materials_for_normals(self, normals_obj: np.ndarray) -> list[tuple[str, ...]]:
        """Candidate materials at each of N shading normals (N, 3), object frame."""
        n = np.asarray(normals_obj, dtype=np.float64).reshape(-1, 3)
        if not self.face_materials:
            return [self.materials] * len(n)
        i = np.argmax(np.abs(n), axis=1)
        labels = [("-" if n[k, i[k]] < 0 else "+") + "xyz"[i[k]] for k in range(len(n))]
        return [self.face_materials.get(lab, self.materials) for lab in labels]


@dataclass(frozen=True, eq=False)
class Model:
    """A template at fixed parameters and lod; geometry in the object frame, metres."""

    template: Template
    """The template this model instantiates."""
    params: Mapping[str, float]
    """Parameter values (a plain dict; do not modify), validated against the ranges."""
    lod: int
    """Level of detail: holds every part with part.lod <= lod."""
    parts: tuple[Part, ...]
    """Parts at this lod whose ``when`` holds, in template order."""
    keypoints: np.ndarray
    """(K, 3) float64 keypoints, object frame, catalog order; independent of lod."""
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def keypoint_names(self) -> tuple[str, ...]:
        return self.template.keypoint_names

    @property
    def keypoint_functions(self) -> tuple[str, ...]:
        return self.template.keypoint_functions

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parts)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) min and max corners over the parts' exact bounds."""
        b = np.stack([p.primitive.bounds for p in self.parts])
        return np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])

    def mesh(self) -> trimesh.Trimesh:
        """Watertight union of the part meshes (manifold engine); cached, do not modify.

        Parts thinner than ``MIN_FEATURE_M`` whose mesh is no closed volume (fuel_tank's
        cylinder at C -> 0) are left out of the union.
        """
        if "mesh" not in self._cache:
            meshes = []
            for p in self.parts:
                pm = p.primitive.mesh()
                if not pm.is_volume and _thinnest(p.primitive) < MIN_FEATURE_M:
                    continue
                meshes.append(pm)
            if len(meshes) == 1:
                union = meshes[0]
            else:
                union = trimesh.boolean.union(meshes, engine="manifold")
            self._cache["mesh"] = union
        return self._cache["mesh"]

    def render_mesh(self) -> tuple[trimesh.Trimesh, np.ndarray]:
        """Concatenated part meshes (no boolean) and face_part (F,) int32 index into parts.

        Interior faces where parts overlap are kept; ray casting sees the first hit.
        Cached, do not modify.
        """
        if "render" not in self._cache:
            meshes = [p.primitive.mesh() for p in self.parts]
            counts = [len(m.faces) for m in meshes]
            mesh = trimesh.util.concatenate(meshes)
            face_part = np.repeat(np.arange(len(meshes), dtype=np.int32), counts)
            self._cache["render"] = (mesh, face_part)
        return self._cache["render"]

    def shading_normals(self, points_obj: np.ndarray, face_part: np.ndarray) -> np.ndarray:
        """(N, 3) analytic outward unit normals of part ``face_part[i]`` at points_obj (N, 3).

        Cylinder side radial, caps axial; sphere radial; cone side analytic, base
        axial; box: normal of the nearest face.
        """
        p = np.asarray(points_obj, dtype=np.float64)
        idx = np.asarray(face_part).reshape(-1)
        if p.ndim != 2 or p.shape[1] != 3 or len(idx) != len(p):
            raise ValueError(f"points_obj (N, 3) and face_part (N,) expected, got {p.shape} "
                             f"and {idx.shape}")
        if len(idx) and (idx.min() < 0 or idx.max() >= len(self.parts)):
            raise ValueError(f"face_part values must lie in [0, {len(self.parts)})")
        out = np.zeros_like(p)
        for k in np.unique(idx):
            sel = idx == k
            out[sel] = self.parts[k].primitive.normals(p[sel])
        return out

    def sdf(self, points_obj: np.ndarray) -> np.ndarray:
        """(N,) float64 signed distance of points_obj (N, 3) to the model; negative inside.

        The minimum over the parts' exact SDFs: exact outside the model; inside it
        is a bound (|true distance| >= |value|) where parts overlap.
        """
        return np.min(np.stack([p.primitive.sdf(points_obj) for p in self.parts]), axis=0)

    def contains(self, points_obj: np.ndarray) -> np.ndarray:
        """(N,) bool, True where points_obj (N, 3) lie inside any part (analytic)."""
        return np.any(np.stack([p.primitive.contains(points_obj) for p in self.parts]), axis=0)

    def volume_analytic_parts(self) -> float:
        """Sum of the parts' analytic volumes, m^3 (overlaps counted twice)."""
        return float(sum(p.primitive.volume for p in self.parts))
