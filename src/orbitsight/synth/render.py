"""Ray-cast stereo rendering of a Scene with exact ground truth (Open3D RaycastingScene).

One RaycastingScene holds every object at its pose at the frame's time (reused
by the next frame while nothing moves; see ``_cached_scene``).  Each
view casts one ray per pixel centre (``camera.pixel_rays``, so distortion is in
the rays and the images are the distorted images), shades the hits, casts
shadow rays towards the sun (on a pixel lattice, refined at edges: ``shadows``),
and adds the sky.  Frames are independent: frame i depends only on the scene and i.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c

from orbitsight.camera import invert_transform, pixel_rays, project, transform_points
from orbitsight.io.rig import Rig
from orbitsight.synth import kernels
from orbitsight.synth.background import draw_stars, earth_radiance
from orbitsight.synth.materials import LightRig, rows_times, surface_properties
from orbitsight.synth.scene import CameraEffects, Scene, SceneObject
from orbitsight.synth.shadows import sun_map, sun_visible, sun_visible_from

if TYPE_CHECKING:
    import trimesh

NTHREADS = int(os.environ.get("ORBITSIGHT_RAY_THREADS", 0)) or (
    len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 0)
"""Ray-casting threads: $ORBITSIGHT_RAY_THREADS, else the CPUs this process may use
(Open3D's own default oversubscribes).  A second thread gains little: set it to 1
in per-frame worker processes."""
kernels.warm_up()
REUSE_SHADOWS = True
"""The right view takes the left view's shadow answers where they apply
(``shadows.sun_visible_from``); False casts its own (the reference of the tests)."""
KEYPOINT_EPS_M = 2e-3
"""A keypoint is hidden when a surface lies this far in front of it on its camera ray."""


@dataclass(frozen=True)
class TargetState:
    """Ground truth of one catalog target in one frame."""

    id: int
    """Instance id (1..99), as in ``instances_left``."""
    class_name: str
    category_id: int
    params: dict
    """Template parameters, metres."""
    T_world_obj: np.ndarray
    """(4, 4) float64 pose at this frame."""
    T_cam_obj: np.ndarray
    """(4, 4) float64 pose in the left camera frame."""
    keypoints_cam: np.ndarray
    """(K, 3) float64 keypoints, left camera frame, catalog order."""
    keypoints_image: np.ndarray
    """(K, 2) float64 left-image pixels (OpenCV projection with the rig's distortion)."""
    keypoints_visibility: np.ndarray
    """(K,) int64: 0 behind the camera or outside the image (pixel areas, u in
    [-0.5, W - 0.5), v in [-0.5, H - 0.5)); 1 inside but hidden: the ray from the
    left camera centre hits a surface more than KEYPOINT_EPS_M before it; 2 visible."""
    keypoint_names: tuple[str, ...] = ()
    mounted: bool = False


@dataclass(frozen=True)
class ObstacleState:
    """Ground truth of one obstacle in one frame."""

    id: int
    """Instance id (101..199)."""
    kind: str
    """'cable', 'tool', 'bracket', 'debris' or 'blanket'."""
    T_world_obj: np.ndarray
    """(4, 4) float64 pose at this frame."""
    source: SceneObject
    """The scene's object (its mesh data)."""

    @property
    def mesh(self) -> trimesh.Trimesh:
        """Mesh in the object frame (built on access: rendering needs no trimesh)."""
        return self.source.mesh()


@dataclass(frozen=True)
class FrameRender:
    """One rendered stereo frame and its ground truth."""

    frame: int
    time: float
    """Seconds since frame 0."""
    left_rgb: np.ndarray
    """(H, W, 3) uint8 RGB, left camera."""
    right_rgb: np.ndarray
    """(H, W, 3) uint8 RGB, right camera."""
    depth_left: np.ndarray
    """(H, W) float32 z in the left camera frame, metres; 0 where nothing is hit."""
    instances_left: np.ndarray
    """(H, W) uint16: 0 sky, targets 1..99, obstacles 101..199, structure 201+."""
    T_world_cam: np.ndarray
    """(4, 4) float64 left camera pose."""
    targets: list[TargetState]
    obstacles: list[ObstacleState]
    depth_right: np.ndarray
    """(H, W) float32 z in the right camera frame, metres; 0 where nothing is hit."""
    instances_right: np.ndarray
    """(H, W) uint16 instance ids of the right view."""


_RAYS: dict[bytes, np.ndarray] = {}
_BORDER: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}


def camera_rays(K: np.ndarray, dist: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H*W, 3) float32 unit rays of the pixel centres, camera frame; cached per camera."""
    key = np.asarray(K, np.float64).tobytes() + np.asarray(dist, np.float64).tobytes() + bytes(
        str(size), "ascii")
    if key not in _RAYS:
        _RAYS[key] = pixel_rays(K, dist, size).reshape(-1, 3).astype(np.float32)
        xn = _RAYS[key][:, :2] / _RAYS[key][:, 2:3]
        _BORDER[key] = (xn.min(axis=0), xn.max(axis=0))
    return _RAYS[key]


def _image_bounds(K, dist, size) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of x/z, y/z over the pixel rays: the image's extent on the z = 1 plane."""
    camera_rays(K, dist, size)
    key = np.asarray(K, np.float64).tobytes() + np.asarray(dist, np.float64).tobytes() + bytes(
        str(size), "ascii")
    return _BORDER[key]


_SCENE_CACHE: list = []
"""[(objects, poses, RaycastingScene)]: the last scene built in this process."""


def _cached_scene(objects, poses) -> o3d.t.geometry.RaycastingScene:
    """The RaycastingScene of ``objects`` at ``poses``, reused while neither changes.

    Frames of one scene are rendered in turn by a worker; when nothing moves, every
    frame shares one BVH (Open3D builds it lazily on the first cast).  The cache holds
    the objects tuple itself, so its identity cannot be recycled while cached.
    """
    if _SCENE_CACHE:
        objs, ps, rc = _SCENE_CACHE[0]
        if objs is objects and all(np.array_equal(a, b) for a, b in zip(ps, poses, strict=True)):
            return rc
    rc = _raycasting_scene(objects, poses)
    _SCENE_CACHE[:] = [(objects, [np.array(T, copy=True) for T in poses], rc)]
    return rc


def _raycasting_scene(objects, poses) -> o3d.t.geometry.RaycastingScene:
    rc = o3d.t.geometry.RaycastingScene()
    for obj, T in zip(objects, poses, strict=True):
        v = transform_points(T, obj.vertices_obj.astype(np.float64)).astype(np.float32)
        rc.add_triangles(o3c.Tensor(v), o3c.Tensor(obj.faces))
    return rc


_ROW = np.dtype((np.void, 12))


def _put_rows(dst: np.ndarray, idx: np.ndarray, rows: np.ndarray) -> None:
    """``dst[idx] = rows`` for C-contiguous (N, 3) and (M, 3) float32, each row moved as one
    12-byte item: twice as fast as three per-channel puts, and no transpose after."""
    np.put(dst.view(_ROW).ravel(), idx, np.ascontiguousarray(rows, np.float32).view(_ROW).ravel())


def _render_view(rc, scene, objects, poses, T_world_view, K, dist, size, light, sun_from=None):
    """Linear radiance (H, W, 3) float32, depth (H, W) float32, instance ids (H, W) uint16
    and, for a first view (``sun_from`` None) through a pinhole camera, its SunMap.

    ``sun_from``: the other stereo view's SunMap, whose shadow answers this view reuses
    (``shadows.sun_visible_from``); None casts this view's own lattice.
    """
    w, h = size
    d_cam = camera_rays(K, dist, size)
    R = T_world_view[:3, :3].astype(np.float32)
    o = T_world_view[:3, 3].astype(np.float32)
    rays, d_w = kernels.primary_rays(d_cam, R, o)
    ans = rc.cast_rays(o3c.Tensor.from_numpy(rays), nthreads=NTHREADS)
    t_hit = ans["t_hit"].numpy()
    gid_all = ans["geometry_ids"].numpy()
    # Hit pixels sorted by object, so each object's pixels are one contiguous slice;
    # the depth and instance images in the same pass.
    ids = np.array([ob.id for ob in objects], np.uint16)
    hi, gid, bounds, miss, depth, inst, th, dh, prim, g, g_dot_d, p_w = kernels.sort_hits(
        t_hit, gid_all, d_cam, ids, d_w, ans["primitive_ids"].numpy(),
        ans["primitive_normals"].numpy(), o)

    m = len(hi)
    uvs_all = ans["primitive_uvs"].numpy()
    p_obj = np.empty((m, 3), np.float32)
    n_obj = np.empty((m, 3), np.float32)
    mats = np.empty(m, np.int16)
    groups = []
    for k, obj in enumerate(objects):
        a, b = bounds[k], bounds[k + 1]
        if a == b:
            continue
        Rk = None if np.array_equal(poses[k], np.eye(4)) else poses[k][:3, :3].astype(np.float32)
        groups.append((a, b, Rk))
        p_o = p_obj[a:b]
        if Rk is None:
            p_o[:] = p_w[a:b]
            g_o = g[a:b]
        else:
            to_obj = invert_transform(poses[k])[:3].astype(np.float32)
            rows_times(p_w[a:b], to_obj, out=p_o)
            g_o = rows_times(g[a:b], to_obj[:, :3])
        if obj.vertex_normals_obj is not None:
            n_o = kernels.smooth_normals(obj.faces, obj.vertex_normals_obj, prim[a:b], uvs_all,
                                         hi[a:b], g_o)
        elif obj.part_shapes is not None:
            # Sheets and back faces: the shading normal faces the same side as the hit face.
            n_o = kernels.analytic_normals(obj.part_shapes, obj.face_part, prim[a:b], p_o, g_o,
                                           True)
        else:
            n_o = g_o
        n_obj[a:b] = n_o
        mats[a:b] = np.take(obj.face_material, prim[a:b])
    # Pixel footprint on the surface: range over focal length, stretched by obliquity.
    footprint = th * np.float32(1.0 / K[0, 0]) / np.maximum(np.abs(g_dot_d), np.float32(0.25))
    diffuse, specular, shin, n2 = surface_properties(mats, p_obj, n_obj, footprint)
    n_w = n2
    for a, b, Rk in groups:
        if Rk is not None:
            n_w[a:b] = rows_times(n2[a:b], Rk)
    # Smooth or bumped normals must not turn away from the camera (view_terms turns them).
    sun = scene.sun_dir_world.astype(np.float32)
    ndv, nds, facing, vds, nde = kernels.view_terms(
        n_w, dh, g, sun, light.earth_dir_world.astype(np.float32))
    if sun_from is not None:
        lit = sun_visible_from(rc, sun_from, hi, facing, gid, th, p_w, g, sun, size, NTHREADS)
    else:
        lit = sun_visible(rc, hi, facing, gid, th, p_w, g, sun, size, NTHREADS)
    # A map for the other view: only from a first view, and only for a pinhole camera.
    pinhole = not np.any(np.asarray(dist) != 0)
    smap = None
    if sun_from is None and pinhole:
        smap = sun_map(hi, facing, gid, th, lit, size, T_world_view, K)
    img = np.zeros((h * w, 3), np.float32)
    kernels.shade_into(img, hi, diffuse, specular, shin, nds, ndv, vds, nde, lit,
                       *light.colours())

    free = miss  # sky pixels; the Earth's are taken out below, then the stars drawn
    mi = np.flatnonzero(free)
    rad, on_earth = earth_radiance(np.take(d_w, mi, axis=0), scene.sky, scene.sun_dir_world)
    _put_rows(img, mi, rad)
    free[mi[on_earth]] = False
    img = img.reshape(h, w, 3)
    draw_stars(img, free.reshape(h, w), scene.sky, T_world_view[:3, :3], K, dist)

    return img, depth.reshape(h, w), inst.reshape(h, w), smap


_SRGB_LUT = np.clip(
    np.where(
        (x := np.linspace(0, 1, 4096)) <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055
    ) * 255 + 0.5, 0, 255,
).astype(np.uint8)


def to_srgb8(linear: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(H, W, 3) linear [0, 1] float (times ``scale``) -> sRGB uint8 (clipped) through a
    4096-entry table."""
    idx = linear * np.float32(4095 * scale)
    idx += np.float32(0.5)
    np.clip(idx, 0, 4095, out=idx)
    # mode="clip" skips take's bounds check (idx is already in range): twice as fast.
    return np.take(_SRGB_LUT, idx.astype(np.int32), mode="clip")


def sensor(img: np.ndarray, gain: float, fx: CameraEffects | None, rng) -> np.ndarray:
    """Exposure, optical blur, shot and read noise, sRGB gamma, 8 bits.

    The noise is OpenCV's Gaussian generator (about four times numpy's speed), seeded
    from ``rng`` so the image stays a function of the frame's seed.
    """
    if fx is None:
        return to_srgb8(img, gain)
    if fx.blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), fx.blur_sigma)
    # Blur is linear, so exposure and full-well scaling fold into one multiply after it.
    e = img * np.float32(gain * fx.full_well)
    noise = np.empty_like(e)
    cv2.setRNGSeed(int(rng.integers(1, 2**31)))
    cv2.randn(noise.reshape(e.shape[0], -1), 0.0, 1.0)
    # Shot noise sqrt(e + read^2) times the normal draw, then to_srgb8's table, in one pass.
    return kernels.sensor_srgb(e, noise, np.float32(fx.read_noise**2),
                               np.float32(4095 / fx.full_well), _SRGB_LUT)


def _keypoint_visibility(rc, kp_cam, kp_img, T_world_cam, size, d_cam_border) -> np.ndarray:
    w, h = size
    inside = (
        (kp_cam[:, 2] > 1e-6)
        & (kp_img[:, 0] >= -0.5) & (kp_img[:, 0] < w - 0.5)
        & (kp_img[:, 1] >= -0.5) & (kp_img[:, 1] < h - 0.5)
    )
    # Guard against distortion folding far-off points back into the image.
    xn = kp_cam[:, :2] / np.maximum(kp_cam[:, 2:3], 1e-9)
    lo, hi = d_cam_border
    inside &= np.all((xn >= lo * 1.02 - 1e-3) & (xn <= hi * 1.02 + 1e-3), axis=1)
    vis = inside.astype(np.int64)
    if np.any(inside):
        p_w = transform_points(T_world_cam, kp_cam[inside])
        o = T_world_cam[:3, 3]
        d = p_w - o
        dist = np.linalg.norm(d, axis=1)
        rays = np.concatenate([np.broadcast_to(o, d.shape), d / dist[:, None]], 1)
        t = rc.cast_rays(o3c.Tensor(rays.astype(np.float32)), nthreads=NTHREADS)["t_hit"].numpy()
        vis[inside] = np.where(t < dist - KEYPOINT_EPS_M, 1, 2)
    return vis


def render_frame(scene: Scene, rig: Rig, frame: int) -> FrameRender:
    """Render frame ``frame`` of ``scene`` through ``rig``: both views and ground truth."""
    if not 0 <= frame < scene.n_frames:
        raise IndexError(f"frame {frame} outside the scene's {scene.n_frames} frames")
    t = scene.time(frame)
    objects = scene.objects
    poses = [ob.pose(t) for ob in objects]
    rc = _cached_scene(objects, poses)
    light = LightRig(scene.sky.earth_dir_world)
    T_wl = scene.T_world_cam[frame]
    T_wr = T_wl @ invert_transform(rig.T_right_left)
    size = rig.image_size
    args_l = (rc, scene, objects, poses, T_wl, rig.K_left, rig.dist_left, size, light)
    args_r = (rc, scene, objects, poses, T_wr, rig.K_right, rig.dist_right, size, light)
    left, depth_l, inst_l, sun_l = _render_view(*args_l)
    # The right view reuses the left's shadow answers (both see the same surfaces).
    right, depth_r, inst_r, _ = _render_view(*args_r, sun_from=sun_l if REUSE_SHADOWS else None)
    rng = np.random.default_rng([scene.seed, frame])
    fx = scene.effects
    gain = scene.exposure * (1 + (fx.exposure_jitter if fx else 0.0) * rng.standard_normal())
    left_rgb = sensor(left, gain, fx, rng)
    right_rgb = sensor(right, gain, fx, rng)

    T_cw = invert_transform(T_wl)
    border = _image_bounds(rig.K_left, rig.dist_left, size)
    targets, obstacles = [], []
    for ob, T in zip(objects, poses, strict=True):
        if ob.kind == "target":
            T_co = T_cw @ T
            kc = transform_points(T_co, ob.keypoints_obj)
            ki = project(rig.K_left, rig.dist_left, kc)
            vis = _keypoint_visibility(rc, kc, ki, T_wl, size, border)
            targets.append(TargetState(ob.id, ob.name, ob.category_id, dict(ob.params), T, T_co,
                                       kc, ki, vis, ob.keypoint_names, ob.mounted))
        elif ob.kind == "obstacle":
            obstacles.append(ObstacleState(ob.id, ob.name, T, ob))
    return FrameRender(frame, t, left_rgb, right_rgb, depth_l, inst_l, T_wl, targets, obstacles,
                       depth_r, inst_r)
