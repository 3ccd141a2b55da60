"""Synthetic orbital scenes: what is where, lit how, seen from which camera path.

A ``Scene`` is plain data (picklable, so frames render in parallel processes):
meshes in object frames, poses, lighting, sky and the camera trajectory.
``sample_scene`` draws one from a seed; ``Scene.from_objects`` builds one by hand.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from orbitsight.synth.background import HULL_MATERIALS, Sky, hull_panels, random_stars
from orbitsight.synth.materials import MATERIAL_INDEX
from orbitsight.synth.trajectory import moved_pose

TARGET_IDS = range(1, 100)
OBSTACLE_IDS = range(101, 200)
STRUCTURE_ID0 = 201

if TYPE_CHECKING:
    import trimesh

    from orbitsight.synth.sampling import SceneConfig, sample_scene


@dataclass(frozen=True)
class CameraEffects:
    """Sensor and optics model applied after shading (linear light, 0..1 full scale)."""

    full_well: float = 2500.0
    """Electrons at full scale: sets the shot noise."""
    read_noise: float = 6.0
    """Read noise in electrons (rms)."""
    blur_sigma: float = 0.6
    """Gaussian optical blur in pixels."""
    exposure_jitter: float = 0.04
    """Relative per-frame exposure change (auto-exposure flicker)."""


@dataclass(frozen=True)
class SceneObject:
    """One rigid mesh in the scene: a catalog target, an obstacle or background structure."""

    id: int
    """Instance id: targets 1..99, obstacles 101..199, structure 201+."""
    kind: str
    """'target', 'obstacle' or 'structure'."""
    name: str
    """Catalog class name, obstacle kind ('cable', 'tool', ...) or 'hull'."""
    vertices_obj: np.ndarray
    """(V, 3) float32 mesh vertices, object frame, metres."""
    faces: np.ndarray
    """(F, 3) uint32 triangle vertex indices."""
    face_material: np.ndarray
    """(F,) int16 index into materials.MATERIAL_NAMES."""
    T_world_obj: np.ndarray
    """(4, 4) pose at time 0."""
    category_id: int = 0
    """Catalog class number for targets, 0 otherwise."""
    params: dict = field(default_factory=dict)
    """Template parameters (targets)."""
    lod: int = 2
    """Level of detail the target mesh was built at."""
    face_part: np.ndarray | None = None
    """(F,) int32 index into the model's parts (targets)."""
    part_shapes: np.ndarray | None = None
    """(P, 9) float32 per part: kind (0 flat, 1 cylinder, 2 sphere, 3 cone), centre or
    apex (3), axis (3), cone side normal weights (h/slant, r/slant); see analytic_normals."""
    vertex_normals_obj: np.ndarray | None = None
    """(V, 3) float32 smooth-shading normals (obstacles), or None for flat faces."""
    keypoints_obj: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """(K, 3) float64 keypoints, object frame, catalog order (targets)."""
    keypoint_names: tuple[str, ...] = ()
    """Catalog keypoint names."""
    velocity_world: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """(3,) m/s constant linear velocity, world frame."""
    omega_world: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """(3,) rad/s constant spin about the object origin, world frame."""
    mounted: bool = False
    """True when fixed on the hull through the template's mount face."""

    def pose(self, t: float) -> np.ndarray:
        """T_world_obj (4, 4) at time ``t`` seconds."""
        return moved_pose(self.T_world_obj, self.velocity_world, self.omega_world, t)

    def mesh(self) -> trimesh.Trimesh:
        """The mesh in the object frame."""
        import trimesh  # not at module level: render workers never need it

        return trimesh.Trimesh(self.vertices_obj.astype(np.float64), self.faces, process=False)

    def model(self):
        """The catalog Model (targets only; rebuilt and cached per process)."""
        if self.kind != "target":
            return None
        return _model(self.name, tuple(sorted(self.params.items())), self.lod)

    @staticmethod
    def target(
        id: int,
        class_name: str,
        params: dict,
        T_world_obj: np.ndarray,
        lod: int = 2,
        rng: np.random.Generator | None = None,
        materials: dict[str, str] | None = None,
        mounted: bool = False,
    ) -> SceneObject:
        """A catalog target; ``materials`` maps part group -> material, others drawn by ``rng``."""
        from orbitsight.catalog import get_template

        tpl = get_template(class_name)
        m = _model(tpl.name, tuple(sorted((k, float(v)) for k, v in params.items())), lod)
        mesh, face_part = m.render_mesh()
        rng = rng if rng is not None else np.random.default_rng(id)
        face_material = _pick_materials(m, mesh, face_part, rng, materials or {})
        return SceneObject(
            id=id, kind="target", name=tpl.name,
            vertices_obj=np.asarray(mesh.vertices, np.float32),
            faces=np.asarray(mesh.faces, np.uint32), face_material=face_material,
            T_world_obj=np.asarray(T_world_obj, np.float64), category_id=int(tpl.category_id),
            params={k: float(v) for k, v in m.params.items()}, lod=lod,
            face_part=np.asarray(face_part, np.int32), part_shapes=part_shapes(m),
            keypoints_obj=np.asarray(m.keypoints, np.float64),
            keypoint_names=tuple(tpl.keypoint_names), mounted=mounted,
        )

    @staticmethod
    def from_mesh(
        id: int,
        kind: str,
        name: str,
        mesh: trimesh.Trimesh,
        T_world_obj: np.ndarray,
        material: str | np.ndarray = "grey_paint",
        smooth: bool = False,
    ) -> SceneObject:
        """An obstacle or structure from a mesh; ``material`` a name or (F,) int16 ids."""
        if isinstance(material, str):
            fm = np.full(len(mesh.faces), MATERIAL_INDEX[material], np.int16)
        else:
            fm = np.asarray(material, np.int16)
        vn = np.asarray(mesh.vertex_normals, np.float32) if smooth else None
        return SceneObject(
            id=id, kind=kind, name=name, vertices_obj=np.asarray(mesh.vertices, np.float32),
            faces=np.asarray(mesh.faces, np.uint32), face_material=fm,
            T_world_obj=np.asarray(T_world_obj, np.float64), vertex_normals_obj=vn,
        )


_SHAPE_KIND = {"box": 0, "cylinder": 1, "sphere": 2, "cone": 3}


def part_shapes(model) -> np.ndarray:
    """(P, 9) float32 analytic-normal data of a catalog Model's parts (see SceneObject)."""
    out = np.zeros((len(model.parts), 9), np.float32)
    for k, part in enumerate(model.parts):
        pr = part.primitive
        kind = _SHAPE_KIND[pr.kind]
        out[k, 0] = kind
        if kind in (1, 2):
            out[k, 1:4] = pr.center
        if kind in (1, 3):
            out[k, 4:7] = pr.axis
        if kind == 3:
            out[k, 1:4] = pr.apex
            slant = float(np.hypot(pr.r, pr.h))
            out[k, 7:9] = (pr.h / slant, pr.r / slant)
    return out


def analytic_normals(
    shapes: np.ndarray, part: np.ndarray, p_obj: np.ndarray, g_obj: np.ndarray
) -> np.ndarray:
    """Smooth outward normals (N, 3) float32 of catalog primitives, object frame.

    The formulas of the catalog's ``Model.shading_normals`` (cylinder side radial,
    sphere radial, cone side analytic; boxes, caps and cone bases flat), in float32
    and deciding cap-or-side from the hit face's normal ``g_obj`` (N, 3) rather than
    by nearest surface, which is what the ray actually hit.  ``part``: (N,) part index
    of each point.  One compiled pass (``kernels.analytic_normals``).
    """
    from orbitsight.synth import kernels  # compiled code: only rendering needs it

    part = np.asarray(part)
    return kernels.analytic_normals(
        np.ascontiguousarray(shapes, np.float32), part.astype(np.int32, copy=False),
        np.arange(len(part), dtype=np.int64), np.ascontiguousarray(p_obj, np.float32),
        np.ascontiguousarray(g_obj, np.float32), False)


@lru_cache(maxsize=256)
def _model(class_name: str, params_items: tuple, lod: int):
    from orbitsight.catalog import get_template

    return get_template(class_name).instantiate(dict(params_items), lod=lod)


def _pick_materials(model, mesh, face_part, rng, fixed: dict[str, str]) -> np.ndarray:
    """(F,) material ids: one draw per candidate tuple, so a handle's parts match."""
    choice: dict[tuple[str, ...], str] = {}
    out = np.empty(len(face_part), np.int16)
    normals = np.asarray(mesh.face_normals)
    for k, part in enumerate(model.parts):
        sel = np.nonzero(face_part == k)[0]
        if len(sel) == 0:
            continue
        cands = part.materials_for_normals(normals[sel]) if part.face_materials else None
        groups = [part.materials] if cands is None else sorted(set(cands))
        for g in groups:
            if g not in choice:
                key = part.group if part.group in fixed else part.name
                choice[g] = fixed[key] if key in fixed and fixed[key] in g else str(rng.choice(g))
            idx = sel if cands is None else sel[[c == g for c in cands]]
            out[idx] = MATERIAL_INDEX[choice[g]]
    return out


@dataclass(frozen=True)
class Scene:
    """Everything ``render_frame`` needs; picklable plain data."""

    objects: tuple[SceneObject, ...]
    """Targets, obstacles and structure."""
    T_world_cam: np.ndarray
    """(N, 4, 4) left-camera pose per frame."""
    background: str
    """'space' (open sky) or 'hull' (panels in the world plane z = 0)."""
    sun_dir_world: np.ndarray
    """(3,) unit vector towards the sun."""
    sky: Sky
    """Stars and the Earth (directions in the world frame)."""
    seed: int = 0
    """Seed the scene was drawn from; with the frame number it seeds the sensor noise."""
    fps: float = 10.0
    """Frame rate: frame i is at time i / fps."""
    exposure: float = 1.0
    """Base exposure (linear gain)."""
    effects: CameraEffects | None = field(default_factory=CameraEffects)
    """Sensor noise and blur; None renders clean images (tests)."""

    @property
    def n_frames(self) -> int:
        return len(self.T_world_cam)

    @property
    def targets(self) -> tuple[SceneObject, ...]:
        return tuple(o for o in self.objects if o.kind == "target")

    @property
    def obstacles(self) -> tuple[SceneObject, ...]:
        return tuple(o for o in self.objects if o.kind == "obstacle")

    def time(self, frame: int) -> float:
        return frame / self.fps

    @staticmethod
    def from_objects(
        objects,
        T_world_cam: np.ndarray,
        background: str = "space",
        sun_dir_world=(0.4, -0.3, -0.866),
        earth_dir_world=(0.0, 1.0, 0.0),
        earth_visible: bool = False,
        stars: bool = True,
        seed: int = 0,
        fps: float = 10.0,
        exposure: float = 1.0,
        effects: CameraEffects | None = None,
    ) -> Scene:
        """Build a scene by hand.  ``T_world_cam`` is (4, 4) (one still frame) or (N, 4, 4).

        background 'hull' adds default hull panels (id 201) when ``objects`` has no structure.
        The defaults put the sun behind a camera at the origin looking along +z (world).
        """
        if background not in ("space", "hull"):
            raise ValueError(f"background must be 'space' or 'hull', got {background!r}")
        T = np.asarray(T_world_cam, np.float64)
        T = T[None] if T.ndim == 2 else T
        if T.ndim != 3 or T.shape[1:] != (4, 4):
            raise ValueError(f"T_world_cam must be (4, 4) or (N, 4, 4), got {T.shape}")
        objects = tuple(objects)
        rng = np.random.default_rng(seed)
        if background == "hull" and not any(o.kind == "structure" for o in objects):
            objects += (hull_object(rng),)
        sd, sf = random_stars(rng) if stars else (np.zeros((0, 3)), np.zeros(0, np.float32))
        sky = Sky(sd, sf, _unit(earth_dir_world), earth_visible)
        return Scene(objects, T, background, _unit(sun_dir_world), sky, seed, fps, exposure,
                     effects)


def hull_object(rng: np.random.Generator, id: int = STRUCTURE_ID0) -> SceneObject:
    """Hull panels as a structure object (object frame = world frame)."""
    hull = hull_panels(rng)
    ids = np.array([MATERIAL_INDEX[n] for n in HULL_MATERIALS], np.int16)
    return SceneObject.from_mesh(id, "structure", "hull", hull.mesh, np.eye(4),
                                 ids[hull.face_material])


def _unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def __getattr__(name: str):
    # The sampler lives in sampling.py (which imports this module); resolved lazily so
    # ``from orbitsight.synth.scene import SceneConfig, sample_scene`` works either way round.
    if name in ("SceneConfig", "sample_scene"):
        from orbitsight.synth import sampling

        return getattr(sampling, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["CameraEffects", "Scene", "SceneConfig", "SceneObject", "hull_object", "sample_scene"]
