"""Parametric templates: parameters, parts, keypoints, symmetries and mount face."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from orbitsight.catalog.expr import Expr
from orbitsight.catalog.model import Model, Part
from orbitsight.catalog.primitives import PRIMITIVE_TYPES
from orbitsight.errors import TemplateError

PARAM_TOL = 1e-9
"""Values this far outside a parameter range are still accepted."""

AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
"""Symmetry axis names -> unit vector, object frame."""


@dataclass(frozen=True)
class ParamSpec:
    """One template parameter: a length in metres drawn from [lo, hi]."""

    name: str
    lo: float
    hi: float
    doc: str = ""


@dataclass(frozen=True)
class PartSpec:
    """One part as written in the template; ``build`` evaluates it."""

    name: str
    group: str
    lod: int
    primitive: str
    """'box', 'cylinder', 'sphere' or 'cone'."""
    fields: Mapping[str, object]
    """Primitive field -> Expr, tuple of 3 Expr, or (3,) unit axis array."""
    materials: tuple[str, ...]
    face_materials: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    when: Expr | None = None

    def active(self, params: Mapping[str, float]) -> bool:
        """True where the part exists at these parameters."""
        return True if self.when is None else bool(self.when(params))

    def evaluate(self, params: Mapping[str, float]) -> dict[str, object]:
        """Primitive constructor arguments at these parameters."""
        out: dict[str, object] = {}
        for key, val in self.fields.items():
            if isinstance(val, Expr):
                out[key] = val(params)
            elif isinstance(val, tuple):
                out[key] = np.array([e(params) for e in val])
            else:
                out[key] = val
        return out

    def build(self, params: Mapping[str, float]):
        """The primitive (object frame) at these parameters."""
        return PRIMITIVE_TYPES[self.primitive](**self.evaluate(params))


@dataclass(frozen=True)
class KeypointSpec:
    """A named keypoint whose position is a function of the parameters."""

    name: str
    function: str
    position: tuple[Expr, Expr, Expr]


@dataclass(frozen=True)
class Symmetry:
    """A rotation about an object axis through the origin that leaves the shape unchanged."""

    kind: str
    """'discrete' or 'continuous'."""
    axis: str
    """'x', 'y' or 'z' (object frame, through the origin)."""
    angle_deg: float | None
    """Smallest rotation angle of a discrete symmetry (360 / order); None if continuous."""
    applies_to: tuple[str, ...]
    """('pose',) or ('pose', 'keypoints'): what is scored with the symmetry."""
    keypoint_swap: tuple[tuple[str, str], ...] = ()
    """Keypoint name pairs exchanged by the rotation (for 'keypoints')."""

    @property
    def axis_vector(self) -> np.ndarray:
        """(3,) float64 unit axis, object frame."""
        return np.array(AXES[self.axis])

    @property
    def order(self) -> int | None:
        """Number of distinct rotations of a discrete symmetry (identity included)."""
        return None if self.angle_deg is None else int(round(360.0 / self.angle_deg))

    def rotation(self, angle_rad: float | None = None) -> np.ndarray:
        """(3, 3) R_obj_obj for ``angle_rad`` (default: the discrete step)."""
        if angle_rad is None:
            if self.angle_deg is None:
                raise ValueError("a continuous symmetry needs an explicit angle")
            angle_rad = math.radians(self.angle_deg)
        k = self.axis_vector
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return np.eye(3) + math.sin(angle_rad) * K + (1 - math.cos(angle_rad)) * K @ K

    def keypoint_permutation(self, keypoint_names: tuple[str, ...]) -> np.ndarray:
        """(K,) int64 perm with kp_rotated[i] landing on kp[perm[i]] (identity if no swap)."""
        perm = np.arange(len(keypoint_names))
        index = {n: i for i, n in enumerate(keypoint_names)}
        for a, b in self.keypoint_swap:
            perm[index[a]], perm[index[b]] = index[b], index[a]
        return perm


@dataclass(frozen=True)
class Mount:
    """The face that sits on a structure: a point and an outward normal, object frame."""

    point: tuple[Expr, Expr, Expr]
    """Expressions of the point's x, y, z in the parameters."""
    normal: np.ndarray
    """(3,) float64 outward unit normal, object frame (points into the structure)."""

    def at(self, params: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """(point (3,), normal (3,)) at these parameters."""
        return np.array([e(params) for e in self.point]), self.normal.copy()


@dataclass(frozen=True, eq=False)
class Template:
    """A catalog class as a parametric replacing model (loaded from a template file)."""

    name: str
    """Class name, e.g. 'oru_box'."""
    category_id: int
    """COCO-style 1-based class number."""
    path: str
    """File the template was loaded from."""
    params: tuple[ParamSpec, ...]
    part_specs: tuple[PartSpec, ...]
    keypoint_specs: tuple[KeypointSpec, ...]
    symmetries: tuple[Symmetry, ...] = ()
    mount: Mount | None = None
    doc: str = ""

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    @property
    def param_ranges(self) -> dict[str, tuple[float, float]]:
        """name -> (lo, hi), metres."""
        return {p.name: (p.lo, p.hi) for p in self.params}

    @property
    def keypoint_names(self) -> tuple[str, ...]:
        return tuple(k.name for k in self.keypoint_specs)

    @property
    def keypoint_functions(self) -> tuple[str, ...]:
        return tuple(k.function for k in self.keypoint_specs)

    @property
    def part_names(self) -> tuple[str, ...]:
        """Every part name, any lod, in template order."""
        return tuple(p.name for p in self.part_specs)

    def sample_params(self, rng: np.random.Generator) -> dict[str, float]:
        """Parameters drawn uniformly in their ranges."""
        return {p.name: float(rng.uniform(p.lo, p.hi)) for p in self.params}

    def default_params(self) -> dict[str, float]:
        """Mid-range parameters."""
        return {p.name: 0.5 * (p.lo + p.hi) for p in self.params}

    def check_params(self, params: Mapping[str, float]) -> dict[str, float]:
        """Validated copy of ``params`` as floats; TemplateError on any problem."""
        if not isinstance(params, Mapping):
            raise TemplateError(f"{self.name}: parameters must be a mapping, got "
                                f"{type(params).__name__}")
        names = self.param_names
        unknown = [k for k in params if k not in names]
        if unknown:
            raise TemplateError(f"{self.name}: unknown parameter {unknown[0]!r} "
                                f"(parameters: {', '.join(names)})")
        out = {}
        for p in self.params:
            if p.name not in params:
                raise TemplateError(f"{self.name}: missing parameter {p.name!r} "
                                    f"(allowed range [{p.lo:g}, {p.hi:g}])")
            try:
                v = float(params[p.name])
            except (TypeError, ValueError):
                raise TemplateError(f"{self.name}: parameter {p.name} = {params[p.name]!r} is "
                                    f"not a number (allowed range [{p.lo:g}, {p.hi:g}])") from None
            if not math.isfinite(v) or not (p.lo - PARAM_TOL <= v <= p.hi + PARAM_TOL):
                raise TemplateError(f"{self.name}: parameter {p.name} = {v!r} outside the "
                                    f"allowed range [{p.lo:g}, {p.hi:g}]")
            out[p.name] = v
        return out

    def keypoints_at(self, params: Mapping[str, float]) -> np.ndarray:
        """(K, 3) float64 keypoints, object frame, catalog order."""
        p = self.check_params(params)
        return np.array([[e(p) for e in k.position] for k in self.keypoint_specs],
                        dtype=np.float64).reshape(-1, 3)

    def mount_at(self, params: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray] | None:
        """(point (3,), outward normal (3,)) of the mount face, object frame; None if none."""
        if self.mount is None:
            return None
        return self.mount.at(self.check_params(params))

    def instantiate(self, params: Mapping[str, float], lod: int = 2) -> Model:
        """The model at these parameters with every part of lod <= ``lod``."""
        if isinstance(lod, bool) or lod not in (0, 1, 2):
            raise TemplateError(f"{self.name}: lod must be 0, 1 or 2, got {lod!r}")
        p = self.check_params(params)
        parts = []
        for spec in self.part_specs:
            if spec.lod > lod or not spec.active(p):
                continue
            try:
                prim = spec.build(p)
            except ValueError as exc:
                raise TemplateError(f"{self.path}: part {spec.name!r} at "
                                    f"{p}: {exc}") from None
            parts.append(Part(spec.name, spec.group, spec.lod, prim, spec.materials,
                              MappingProxyType(dict(spec.face_materials))))
        kp = self.keypoints_at(p)
        kp.setflags(write=False)
        return Model(self, dict(p), lod, tuple(parts), kp)
