"""Small exact scenes for the refine and fit tests: one target (and a neighbour)
ray-cast with the synth renderer, depth frames and degraded detections."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from orbitsight.camera import pixel_rays
from orbitsight.catalog import get_template
from orbitsight.io.rig import default_rig
from orbitsight.structures import DepthFrame, Detection
from orbitsight.synth.render import render_frame
from orbitsight.synth.scene import Scene, SceneObject

RIG = default_rig()
RAYS = pixel_rays(RIG.K_left, RIG.dist_left, RIG.image_size)
CLASSES = ("oru_box", "solar_panel", "fuel_tank", "grapple_fixture", "antenna_dish", "handrail")


def look_pose(rng: np.random.Generator, distance: float, cls: str) -> np.ndarray:
    """(4, 4) T_cam_obj: object at ``distance`` on the optical axis, a random
    orientation whose 'front' (+z, or the boresight) faces the camera within ~60 deg."""
    front = np.array([0.0, 0.0, -1.0])  # towards the camera
    axis = rng.normal(size=3)
    axis[2] = 0
    axis /= np.linalg.norm(axis)
    tilt = np.radians(rng.uniform(25, 55))
    R_tilt = Rotation.from_rotvec(axis * tilt).as_matrix()
    R_spin = Rotation.from_rotvec([0, 0, rng.uniform(0, 2 * np.pi)]).as_matrix()
    # object +z -> camera -z (facing the camera), then tilt
    R_face = np.diag([1.0, -1.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = R_tilt @ R_face @ R_spin
    del front
    T[:3, 3] = (rng.uniform(-0.15, 0.15), rng.uniform(-0.1, 0.1), distance)
    return T


def render(cls: str, params: dict, T_cam_obj: np.ndarray, neighbour: bool = False):
    """FrameRender of one target (id 1) and optionally a box (id 2) behind and beside it."""
    objs = [SceneObject.target(1, cls, params, T_cam_obj, lod=2)]
    if neighbour:
        Tn = np.eye(4)
        Tn[:3, :3] = np.diag([1.0, -1.0, -1.0])
        Tn[:3, 3] = T_cam_obj[:3, 3] + np.array([0.35, 0.05, 0.6])
        objs.append(SceneObject.target(2, "oru_box", {"L": 0.6, "W": 0.45, "H": 0.3}, Tn, lod=0))
    scene = Scene.from_objects(objs, np.eye(4), effects=None, stars=False)
    return render_frame(scene, RIG, 0)


def depth_frame(depth_m: np.ndarray, rng=None, noise: float = 0.0, holes: float = 0.0):
    """DepthFrame from a z image (0 = none), stereo-like noise sigma = noise * Z^2, random holes."""
    z = np.where(depth_m > 0, depth_m, np.nan).astype(np.float64)
    if rng is not None and noise > 0:
        z = z + rng.normal(size=z.shape) * noise * z**2
    if rng is not None and holes > 0:
        z[rng.random(z.shape) < holes] = np.nan
    pts = RAYS * (z / RAYS[..., 2])[..., None]
    return DepthFrame(depth=z.astype(np.float32), points_cam=pts.astype(np.float32),
                      source="sensor")


def degrade_mask(mask, mode: str, other=None, px: int = 6):
    """'clean', 'dilate', 'erode', 'shift' or 'bleed' (dilate + the neighbour's pixels
    within 3 px of the dilated mask)."""
    m8 = mask.astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    if mode == "clean":
        return mask.copy()
    if mode == "erode":
        return cv2.erode(m8, k).astype(bool)
    if mode == "shift":
        return np.roll(mask, (px // 2, px // 2), axis=(0, 1))
    out = cv2.dilate(m8, k).astype(bool)
    if mode == "bleed" and other is not None:
        out |= cv2.dilate(out.astype(np.uint8), cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (4 * px + 1, 4 * px + 1))).astype(bool) & other
    return out


def detection(fr, rng, kp_sigma: float = 2.0, mask_mode: str = "dilate",
              drop: int = 0, target: int = 0, hidden_p: float = 0.4) -> Detection:
    """Detection of fr.targets[target]: visible keypoints with pixel noise and p = 0.9,
    hidden ones with p = ``hidden_p`` (0: not predicted), outside ones not predicted,
    ``drop`` visible ones dropped at random."""
    t = fr.targets[target]
    true = fr.instances_left == t.id
    other = (fr.instances_left > 0) & ~true
    kp = np.zeros((len(t.keypoints_image), 3))
    vis = t.keypoints_visibility == 2
    kp[:, :2] = t.keypoints_image + rng.normal(size=(len(kp), 2)) * kp_sigma
    kp[:, 2] = np.where(vis, 0.9, np.where(t.keypoints_visibility == 1, hidden_p, 0.0))
    if drop:
        on = np.flatnonzero(vis)
        kp[rng.choice(on, size=min(drop, len(on)), replace=False), 2] = 0.0
    kp[kp[:, 2] == 0, :2] = 0.0
    return Detection(category_id=t.category_id, class_name=t.class_name, score=1.0,
                     mask=degrade_mask(true, mask_mode, other), keypoints=kp)


def detection_seeing(fr, keep: tuple[str, ...]) -> Detection:
    """Detection of fr.targets[0] with a clean mask and exact keypoints, predicted only
    for the visible ones named in ``keep``."""
    det = detection(fr, np.random.default_rng(0), kp_sigma=0.0, mask_mode="clean",
                    hidden_p=0.0)
    names = get_template(det.class_name).keypoint_names
    kp = det.keypoints.copy()
    kp[[n not in keep for n in names], 2] = 0.0
    return Detection(det.category_id, det.class_name, 1.0, det.mask, kp)


def sample_params(cls: str, rng) -> dict:
    """Parameters drawn in the middle 80 % of each range."""
    tpl = get_template(cls)
    return {n: float(lo + (hi - lo) * rng.uniform(0.1, 0.9))
            for n, (lo, hi) in tpl.param_ranges.items()}


def iou(a, b) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


_CACHE: dict = {}


def scene(cls: str, seed: int, distance: float = 1.8, neighbour: bool = True):
    """(FrameRender, params, T_cam_obj) of a random object of ``cls``; cached."""
    key = (cls, seed, distance, neighbour)
    if key not in _CACHE:
        rng = np.random.default_rng(seed)
        params = sample_params(cls, rng)
        T = look_pose(rng, distance, cls)
        _CACHE[key] = (render(cls, params, T, neighbour=neighbour), params, T)
    return _CACHE[key]


def rotation_error_deg(cls: str, R_est: np.ndarray, R_true: np.ndarray) -> float:
    """Symmetry-aware angle between two (3, 3) R_cam_obj: solar_panel pi about x,
    handrail pi about z, antenna_dish the boresight (+z) only."""
    if cls == "antenna_dish":
        return float(np.degrees(np.arccos(np.clip(R_est[:, 2] @ R_true[:, 2], -1.0, 1.0))))
    cands = [np.eye(3)]
    if cls == "solar_panel":
        cands.append(np.diag([1.0, -1.0, -1.0]))
    if cls == "handrail":
        cands.append(np.diag([-1.0, -1.0, 1.0]))
    return min(float(np.degrees(np.arccos(np.clip((np.trace(R_true.T @ R_est @ C) - 1) / 2,
                                                  -1.0, 1.0)))) for C in cands)
