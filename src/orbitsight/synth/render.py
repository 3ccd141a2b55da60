"""Ray-cast stereo rendering of a Scene with exact ground truth (Open3D RaycastingScene).

One RaycastingScene per frame holds every object at its pose at that time.  Each
view casts one ray per pixel centre (``camera.pixel_rays``, so distortion is in
the rays and the images are the distorted images), shades the hits, casts
shadow rays towards the sun, and adds the sky.  Frames are independent: frame i
depends only on the scene and i.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c
import trimesh

from orbitsight.camera import invert_transform, pixel_rays, project, transform_points
from orbitsight.io.rig import Rig
from orbitsight.synth.background import draw_stars, earth_radiance
from orbitsight.synth.materials import (
    LightRig,
    dot,
    matvec,
    normalize,
    shade,
    surface_properties,
)
from orbitsight.synth.scene import CameraEffects, Scene, SceneObject, analytic_normals

NTHREADS = int(os.environ.get("ORBITSIGHT_RAY_THREADS", 0)) or (
    len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 0)
"""Ray-casting threads: $ORBITSIGHT_RAY_THREADS, else the CPUs this process may use
(Open3D's own default oversubscribes).  A second thread gains little: set it to 1
in per-frame worker processes."""
SHADOW_EPS_M = 1e-3
"""Shadow-ray start offset along the surface normal (plus 5e-4 per metre of range)."""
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
    mesh: trimesh.Trimesh
    """Mesh in the object frame."""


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


def _raycasting_scene(objects, poses) -> o3d.t.geometry.RaycastingScene:
    rc = o3d.t.geometry.RaycastingScene()
    for obj, T in zip(objects, poses, strict=True):
        v = transform_points(T, obj.vertices_obj.astype(np.float64)).astype(np.float32)
        rc.add_triangles(o3c.Tensor(v), o3c.Tensor(obj.faces))
    return rc


def _normals_obj(obj: SceneObject, p_obj, prim, uvs, g_obj) -> np.ndarray:
    """Shading normals (N, 3) in the object frame: analytic, interpolated or flat."""
    if obj.part_shapes is not None:
        return analytic_normals(obj.part_shapes, obj.face_part[prim], p_obj, g_obj)
    if obj.vertex_normals_obj is not None:
        tri = np.take(obj.faces, prim, axis=0)
        vn = obj.vertex_normals_obj
        u, v = uvs[:, :1], uvs[:, 1:]
        n = (1 - u - v) * np.take(vn, tri[:, 0], axis=0)
        n += u * np.take(vn, tri[:, 1], axis=0)
        n += v * np.take(vn, tri[:, 2], axis=0)
        return normalize(n)
    return g_obj


def _render_view(rc, scene, objects, poses, T_world_view, K, dist, size, light):
    """Linear radiance (H, W, 3) float32, depth (H, W) float32, instance ids (H, W) uint16."""
    w, h = size
    d_cam = camera_rays(K, dist, size)
    R = T_world_view[:3, :3].astype(np.float32)
    o = T_world_view[:3, 3].astype(np.float32)
    d_w = d_cam @ R.T
    rays = np.empty((len(d_w), 6), np.float32)
    rays[:, :3] = o
    rays[:, 3:] = d_w
    ans = rc.cast_rays(o3c.Tensor.from_numpy(rays), nthreads=NTHREADS)
    t_hit = ans["t_hit"].numpy()
    gid_all = ans["geometry_ids"].numpy()
    # Hit pixels sorted by object, so each object's pixels are one contiguous slice.
    # (np.take, not fancy indexing: several times faster on (N, 3) rows.)
    hi = np.nonzero(np.isfinite(t_hit))[0]
    gid = np.take(gid_all, hi)
    order = np.argsort(gid, kind="stable")
    hi, gid = np.take(hi, order), np.take(gid, order).astype(np.int64)
    bounds = np.searchsorted(gid, np.arange(len(objects) + 1))
    th = np.take(t_hit, hi)
    dh = np.take(d_w, hi, axis=0)
    prim = np.take(ans["primitive_ids"].numpy(), hi).astype(np.int64)
    g = np.take(ans["primitive_normals"].numpy(), hi, axis=0)
    g_dot_d = dot(g, dh)
    g[g_dot_d > 0] *= -1
    p_w = o + th[:, None] * dh

    m = len(hi)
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
        p_o = p_w[a:b] if Rk is None else (p_w[a:b] - poses[k][:3, 3].astype(np.float32)) @ Rk
        g_o = g[a:b] if Rk is None else g[a:b] @ Rk
        uvs = None if obj.vertex_normals_obj is None else np.take(
            ans["primitive_uvs"].numpy(), hi[a:b], axis=0)
        n_o = _normals_obj(obj, p_o, prim[a:b], uvs, g_o)
        if n_o is not g_o:
            # Sheets and back faces: the shading normal faces the same side as the hit face.
            n_o[dot(n_o, g_o) < 0] *= -1
        p_obj[a:b], n_obj[a:b] = p_o, n_o
        mats[a:b] = np.take(obj.face_material, prim[a:b])
    # Pixel footprint on the surface: range over focal length, stretched by obliquity.
    footprint = th * np.float32(1.0 / K[0, 0]) / np.maximum(np.abs(g_dot_d), np.float32(0.25))
    diffuse, specular, shin, n2 = surface_properties(mats, p_obj, n_obj, footprint)
    n_w = n2
    for a, b, Rk in groups:
        if Rk is not None:
            n_w[a:b] = n2[a:b] @ Rk.T
    # Smooth or bumped normals must not turn away from the camera.
    ndv = -dot(n_w, dh)
    bad = np.nonzero(ndv < 0.02)[0]
    if len(bad):
        n_w[bad] = normalize(n_w[bad] - (0.02 - ndv[bad])[:, None] * dh[bad])
        ndv[bad] = -dot(n_w[bad], dh[bad])

    sun = scene.sun_dir_world.astype(np.float32)
    nds = matvec(n_w, sun)
    lit = (matvec(g, sun) > 0) & (nds > 0)
    cand = np.nonzero(lit)[0]
    if len(cand):
        lit[cand] = _unoccluded(rc, np.take(p_w, cand, axis=0), np.take(g, cand, axis=0),
                                np.take(th, cand), sun)
    vds = -matvec(dh, sun)
    nde = matvec(n_w, light.earth_dir_world.astype(np.float32))
    # Channel-first (3, H*W): per-channel 1-D puts are far cheaper than row scatters.
    img = np.zeros((3, h * w), np.float32)
    rad = shade(diffuse, specular, shin, nds, ndv, vds, nde, lit, light)
    for c in range(3):
        np.put(img[c], hi, rad[c])

    free = np.ones(h * w, bool)
    free[hi] = False
    mi = np.nonzero(free)[0]
    rad, on_earth = earth_radiance(np.take(d_w, mi, axis=0), scene.sky, scene.sun_dir_world)
    for c in range(3):
        np.put(img[c], mi, rad[:, c])
    free[mi[on_earth]] = False
    img = np.ascontiguousarray(img.reshape(3, h, w).transpose(1, 2, 0))
    draw_stars(img, free.reshape(h, w), scene.sky, T_world_view[:3, :3], K, dist)

    depth = np.zeros(h * w, np.float32)
    np.put(depth, hi, th * np.take(d_cam[:, 2], hi))
    inst = np.zeros(h * w, np.uint16)
    ids = np.array([ob.id for ob in objects], np.uint16)
    np.put(inst, hi, np.take(ids, gid))
    return img, depth.reshape(h, w), inst.reshape(h, w)


def _unoccluded(rc, p_w, g, t, sun) -> np.ndarray:
    """(N,) bool: the sun is visible from surface points (N, 3) with face normals g (N, 3)."""
    off = SHADOW_EPS_M + np.float32(5e-4) * t  # start above the surface, range-scaled
    rays = np.empty((len(p_w), 6), np.float32)
    for c in range(3):
        rays[:, c] = p_w[:, c] + g[:, c] * off
        rays[:, 3 + c] = sun[c]
    occ = rc.test_occlusions(o3c.Tensor.from_numpy(rays), nthreads=NTHREADS).numpy()
    return occ == 0


_SRGB_LUT = np.clip(
    np.where(
        (x := np.linspace(0, 1, 4096)) <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055
    ) * 255 + 0.5, 0, 255,
).astype(np.uint8)


def to_srgb8(linear: np.ndarray) -> np.ndarray:
    """(H, W, 3) linear [0, 1] float -> sRGB uint8 (clipped) through a 4096-entry table."""
    idx = np.clip(linear * 4095 + 0.5, 0, 4095).astype(np.int32)
    return _SRGB_LUT[idx]


def sensor(img: np.ndarray, gain: float, fx: CameraEffects | None, rng) -> np.ndarray:
    """Exposure, optical blur, shot and read noise, sRGB gamma, 8 bits."""
    img = img * np.float32(gain)
    if fx is not None:
        if fx.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), fx.blur_sigma)
        e = np.maximum(img, 0) * np.float32(fx.full_well)
        noise = rng.standard_normal(img.shape, dtype=np.float32)
        img = (e + noise * np.sqrt(e + np.float32(fx.read_noise**2))) / np.float32(fx.full_well)
    return to_srgb8(img)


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
    rc = _raycasting_scene(objects, poses)
    light = LightRig(scene.sky.earth_dir_world)
    T_wl = scene.T_world_cam[frame]
    T_wr = T_wl @ invert_transform(rig.T_right_left)
    size = rig.image_size
    args_l = (rc, scene, objects, poses, T_wl, rig.K_left, rig.dist_left, size, light)
    args_r = (rc, scene, objects, poses, T_wr, rig.K_right, rig.dist_right, size, light)
    left, depth_l, inst_l = _render_view(*args_l)
    right, depth_r, inst_r = _render_view(*args_r)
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
            obstacles.append(ObstacleState(ob.id, ob.name, T, ob.mesh()))
    return FrameRender(frame, t, left_rgb, right_rgb, depth_l, inst_l, T_wl, targets, obstacles,
                       depth_r, inst_r)
