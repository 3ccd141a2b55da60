"""Drawing random scenes: targets on the hull or floating, obstacles, occluders, motion.

Import ``SceneConfig`` and ``sample_scene`` from ``orbitsight.synth.scene``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from orbitsight.io.rig import Rig
from orbitsight.synth import scene as sc
from orbitsight.synth.background import Sky, random_stars
from orbitsight.synth.materials import MATERIAL_INDEX
from orbitsight.synth.obstacles import OBSTACLE_KINDS, make_obstacle
from orbitsight.synth.trajectory import OrbitConfig, camera_trajectory, rotation_about


@dataclass(frozen=True)
class SceneConfig:
    """How random scenes are drawn (``sample_scene``)."""

    n_targets: tuple[int, int] = (1, 6)
    """Inclusive range of the number of catalog targets."""
    n_obstacles: tuple[int, int] = (0, 4)
    """Inclusive range of the number of obstacle objects."""
    distance_m: tuple[float, float] = (0.4, 3.0)
    """Range of target-centre distances from the camera, every frame."""
    p_hull: float = 0.75
    """Chance the background is hull structure (else open space)."""
    p_mounted: float = 0.6
    """Chance a target with a mount face is mounted on the hull (hull scenes)."""
    p_occluder: float = 0.35
    """Chance an obstacle is put on the line of sight to a target."""
    p_earth_limb: float = 0.3
    """Chance the Earth's limb is in view."""
    n_moving: int = 0
    """Number of floating objects given a constant velocity and spin."""
    max_speed: float = 0.04
    """Largest speed of a moving object, m/s."""
    max_spin: float = 0.25
    """Largest spin of a moving object, rad/s."""
    fps: float = 10.0
    """Frame rate of the sequence."""
    lod: int = 2
    """Level of detail of the rendered target meshes."""
    spread_m: float = 0.75
    """Radius of the workspace around its centre in which objects are placed."""
    center_height_m: float = 0.2
    """Height of the workspace centre above the hull plane."""
    exposure: tuple[float, float] = (0.75, 1.35)
    """Range of the base exposure (log-uniform)."""
    orbit: OrbitConfig = OrbitConfig()
    """Camera trajectory around the workspace centre."""
    effects: sc.CameraEffects | None = sc.CameraEffects()
    """Sensor noise and blur; None for clean images."""


def _obb(obj: sc.SceneObject, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Oriented box of a mesh at pose T: centre (3,), axes (3, 3) as columns, half sizes (3,)."""
    lo, hi = obj.vertices_obj.min(0), obj.vertices_obj.max(0)
    c = T[:3, :3] @ ((lo + hi) / 2) + T[:3, 3]
    return c, T[:3, :3], (hi - lo) / 2


def obb_overlap(a, b, margin: float = 0.0) -> bool:
    """Separating-axis test of two oriented boxes (from ``_obb``), grown by ``margin``."""
    ca, Ra, ha = a
    cb, Rb, hb = b
    ha, hb = ha + margin, hb + margin
    # The 15 candidate axes as rows: both boxes' axes and their pairwise cross products.
    axes = np.concatenate([Ra.T, Rb.T, np.cross(Ra.T[:, None], Rb.T[None]).reshape(9, 3)])
    n = np.linalg.norm(axes, axis=1)
    axes = axes[n >= 1e-9] / n[n >= 1e-9, None]
    ra = np.abs(axes @ Ra) @ ha
    rb = np.abs(axes @ Rb) @ hb
    return not np.any(np.abs(axes @ (cb - ca)) > ra + rb)


def _corners(box) -> np.ndarray:
    c, R, h = box
    s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    return c + (s * h) @ R.T


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A rotation taking unit vector a onto unit vector b."""
    v = np.cross(a, b)
    s, c = np.linalg.norm(v), float(a @ b)
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        return rotation_about(perp, np.pi)
    return rotation_about(v, np.arctan2(s, c))


class _Placer:
    """Keeps placed boxes and checks a candidate against them, the hull and the cameras."""

    def __init__(self, cfg: SceneConfig, cam_pos: np.ndarray, hull: bool):
        self.cfg, self.cam_pos, self.hull = cfg, cam_pos, hull
        self.boxes: list = []

    def ok(self, obj: sc.SceneObject, T: np.ndarray, target: bool, mounted: bool) -> bool:
        box = _obb(obj, T)
        # Both the box centre and the object origin stay in range, every frame.
        d = np.linalg.norm(self.cam_pos[:, None] - np.stack([box[0], T[:3, 3]]), axis=2)
        lo, hi = self.cfg.distance_m
        if target and not (np.all(d >= lo) and np.all(d <= hi)):
            return False
        corners = _corners(box)
        near = np.min(np.linalg.norm(corners[None] - self.cam_pos[:, None], axis=2))
        if near < 0.25:
            return False
        if self.hull and not mounted and corners[:, 2].min() < 0.02:
            return False
        return not any(obb_overlap(box, b, 0.01) for b in self.boxes)

    def add(self, obj: sc.SceneObject, T: np.ndarray) -> None:
        self.boxes.append(_obb(obj, T))


def _ball(rng, r) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v) * r * rng.random() ** (1 / 3)


def sample_scene(seed: int, cfg: SceneConfig, n_frames: int, rig: Rig) -> sc.Scene:
    """A random scene and camera path of ``n_frames``; the same seed gives the same scene."""
    from orbitsight.catalog import CLASS_NAMES, get_template

    _check(cfg, n_frames)
    rng = np.random.default_rng(seed)
    hull = rng.random() < cfg.p_hull
    center = np.array([0.0, 0.0, cfg.center_height_m if hull else 0.0])
    T_wc = camera_trajectory(rng, n_frames, cfg.fps, center, cfg.orbit)
    cam_pos = T_wc[:, :3, 3]
    objects: list[sc.SceneObject] = [sc.hull_object(rng)] if hull else []
    placer = _Placer(cfg, cam_pos, hull)

    n_t = int(rng.integers(cfg.n_targets[0], cfg.n_targets[1] + 1))
    targets: list[sc.SceneObject] = []
    for _ in range(400):
        if len(targets) == n_t:
            break
        tpl = get_template(str(rng.choice(CLASS_NAMES)))
        params = tpl.sample_params(rng)
        mount = tpl.mount_at(params) if hull else None
        mounted = mount is not None and rng.random() < cfg.p_mounted
        obj = sc.SceneObject.target(1 + len(targets), tpl.name, params, np.eye(4), cfg.lod, rng,
                                    mounted=mounted)
        for _ in range(20):
            if mounted:
                p_obj, n_obj = (np.asarray(v, float) for v in mount)
                R = rotation_about([0, 0, 1], rng.uniform(0, 2 * np.pi)) @ _align(
                    n_obj / np.linalg.norm(n_obj), np.array([0.0, 0.0, -1.0]))
                xy = center[:2] + _ball(rng, cfg.spread_m)[:2]
                T = _pose(R, np.array([xy[0], xy[1], 0.0]) - R @ p_obj)
            else:
                R = Rotation.random(random_state=rng).as_matrix()
                T = _pose(R, center + _ball(rng, cfg.spread_m))
            if placer.ok(obj, T, True, mounted):
                placer.add(obj, T)
                targets.append(_with(obj, T_world_obj=T))
                break
    objects += targets

    n_o = int(rng.integers(cfg.n_obstacles[0], cfg.n_obstacles[1] + 1))
    obstacles: list[sc.SceneObject] = []
    for _ in range(200):
        if len(obstacles) == n_o:
            break
        kind = str(rng.choice(OBSTACLE_KINDS))
        mesh, mats = make_obstacle(kind, rng)
        obj = sc.SceneObject.from_mesh(101 + len(obstacles), "obstacle", kind, mesh, np.eye(4),
                                       mats[0], smooth=kind in ("cable", "debris", "blanket"))
        occluder = targets and rng.random() < cfg.p_occluder
        for _ in range(20):
            R = Rotation.random(random_state=rng).as_matrix()
            if occluder:
                tgt = targets[int(rng.integers(len(targets)))]
                c_t = _obb(tgt, tgt.T_world_obj)
                s = rng.uniform(0.35, 0.75)
                lat = rng.normal(size=3)
                lat -= lat @ (c_t[0] - cam_pos[0]) / np.sum((c_t[0] - cam_pos[0]) ** 2) * (
                    c_t[0] - cam_pos[0])
                lat *= rng.uniform(0, 0.6) * np.linalg.norm(c_t[2]) * s / np.linalg.norm(lat)
                t = cam_pos[0] + s * (c_t[0] - cam_pos[0]) + lat
            else:
                t = center + _ball(rng, cfg.spread_m)
            T = _pose(R, t)
            if placer.ok(obj, T, False, False):
                placer.add(obj, T)
                obstacles.append(_with(obj, T_world_obj=T))
                break
    objects += obstacles

    objects = _set_motion(rng, cfg, objects, placer, n_frames)
    sky = _sky(rng, cfg, T_wc[0])
    el, az = np.radians(rng.uniform(12, 75)), rng.uniform(0, 2 * np.pi)
    sun = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    exposure = float(np.exp(rng.uniform(*np.log(cfg.exposure))))
    return sc.Scene(tuple(objects), T_wc, "hull" if hull else "space", sun, sky, seed, cfg.fps,
                    exposure, cfg.effects)


def _check(cfg: SceneConfig, n_frames: int) -> None:
    """Raise ValueError naming the field for a config no scene can satisfy."""
    if n_frames < 1:
        raise ValueError(f"n_frames must be at least 1, got {n_frames}")
    for name in ("n_targets", "n_obstacles", "distance_m", "exposure"):
        lo, hi = getattr(cfg, name)
        if not 0 <= lo <= hi:
            raise ValueError(
                f"SceneConfig.{name} must be (lo, hi) with 0 <= lo <= hi, got {(lo, hi)}")
    if cfg.n_targets[1] > 99 or cfg.n_obstacles[1] > 99:
        raise ValueError("at most 99 targets and 99 obstacles (instance id ranges)")
    if cfg.fps <= 0 or cfg.lod not in (0, 1, 2) or cfg.n_moving < 0:
        raise ValueError(f"SceneConfig needs fps > 0, lod in 0..2, n_moving >= 0; got "
                         f"fps={cfg.fps}, lod={cfg.lod}, n_moving={cfg.n_moving}")


def _with(obj: sc.SceneObject, **changes) -> sc.SceneObject:
    from dataclasses import replace

    return replace(obj, **changes)


def _set_motion(rng, cfg, objects, placer, n_frames):
    """Give ``cfg.n_moving`` floating objects a velocity and spin that keep them apart."""
    movable = [i for i, o in enumerate(objects) if o.kind != "structure" and not o.mounted]
    rng.shuffle(movable)
    t_end = (n_frames - 1) / cfg.fps
    for i in movable[: cfg.n_moving]:
        o = objects[i]
        others = [_obb(p, p.T_world_obj) for j, p in enumerate(objects)
                  if j != i and p.kind != "structure"]
        for _ in range(10):
            v = rng.normal(size=3)
            v *= rng.uniform(0.3, 1.0) * cfg.max_speed / np.linalg.norm(v)
            w = rng.normal(size=3)
            w *= rng.uniform(0.3, 1.0) * cfg.max_spin / np.linalg.norm(w)
            cand = _with(o, velocity_world=v, omega_world=w)
            T_end = cand.pose(t_end)
            box = _obb(cand, T_end)
            ts = np.arange(n_frames) / cfg.fps
            d = np.array([np.linalg.norm(placer.cam_pos[i] - cand.pose(t)[:3, 3])
                          for i, t in enumerate(ts)])
            lo, hi = cfg.distance_m
            in_range = o.kind != "target" or bool(np.all((d >= lo) & (d <= hi)))
            if placer.hull and _corners(box)[:, 2].min() < 0.02:
                continue
            if in_range and not any(obb_overlap(box, b, 0.01) for b in others):
                objects[i] = cand
                break
    return objects


def _sky(rng, cfg: SceneConfig, T_world_cam0: np.ndarray) -> Sky:
    """Stars, and the Earth either with its limb crossing the first view or out of view."""
    stars, flux = random_stars(rng)
    alpha = np.radians(68.0)
    fwd = T_world_cam0[:3, 2]
    axis = np.cross(fwd, rng.normal(size=3))
    visible = rng.random() < cfg.p_earth_limb
    ang = alpha + (rng.uniform(-0.35, 0.3) if visible else rng.uniform(0.8, 1.6))
    earth = rotation_about(axis, ang) @ fwd
    return Sky(stars, flux, earth / np.linalg.norm(earth), bool(visible), float(alpha))


__all__ = ["SceneConfig", "sample_scene", "obb_overlap", "MATERIAL_INDEX"]
