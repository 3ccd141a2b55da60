"""Smooth camera trajectories (the arm moving) and rigid object motion.

Pure functions.  Camera poses are ``T_world_cam`` with OpenCV axes (x right,
y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about ``axis`` (Rodrigues)."""
    axis = np.asarray(axis, np.float64)
    n = np.linalg.norm(axis)
    if n < 1e-12 or angle == 0:
        return np.eye(3)
    k = axis / n
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """T_world_cam (4, 4) of a camera at ``eye`` looking at ``target``, image up ≈ ``up``."""
    z = np.asarray(target, np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, np.float64))  # image right; image down is then -up
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1) @ rotation_about([0, 0, 1], roll)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = eye
    return T


@dataclass(frozen=True)
class OrbitConfig:
    """Where the camera moves: spherical coordinates around the workspace centre."""

    radius: tuple[float, float] = (1.3, 2.1)
    """Range of the mean distance from the camera to the workspace centre, metres."""
    elevation_deg: tuple[float, float] = (28.0, 65.0)
    """Range of the mean elevation above the hull plane (world z = 0)."""
    sweep_deg: float = 25.0
    """Peak azimuth excursion of the arm over the sequence."""
    wobble: float = 0.08
    """Peak radial / elevation excursion (fraction of radius / radians)."""
    gaze_jitter_m: float = 0.04
    """Peak smooth offset of the look-at point from the centre."""
    roll_deg: float = 4.0
    """Peak smooth camera roll."""


def _smooth(rng: np.random.Generator, t: np.ndarray, n_terms: int = 3) -> np.ndarray:
    """Sum of low-frequency sinusoids in [-1, 1] over times ``t`` (seconds)."""
    f = rng.uniform(0.02, 0.15, n_terms)
    ph = rng.uniform(0, 2 * np.pi, n_terms)
    a = rng.uniform(0.5, 1.0, n_terms)
    a /= a.sum()
    return (a[None] * np.sin(2 * np.pi * f[None] * t[:, None] + ph[None])).sum(axis=1)


def camera_trajectory(
    rng: np.random.Generator,
    n_frames: int,
    fps: float,
    center_world: np.ndarray,
    cfg: OrbitConfig = OrbitConfig(),  # noqa: B008 - frozen, immutable default
    up_world: np.ndarray = np.array([0.0, 0.0, 1.0]),  # noqa: B008
) -> np.ndarray:
    """(n_frames, 4, 4) smooth T_world_cam orbiting and looking at ``center_world``."""
    t = np.arange(n_frames) / fps
    r0 = rng.uniform(*cfg.radius)
    el0 = np.radians(rng.uniform(*cfg.elevation_deg))
    az0 = rng.uniform(0, 2 * np.pi)
    az = az0 + np.radians(cfg.sweep_deg) * _smooth(rng, t)
    el = el0 + cfg.wobble * _smooth(rng, t)
    r = r0 * (1 + cfg.wobble * _smooth(rng, t))
    eye = center_world + r[:, None] * np.stack(
        [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1
    )
    gaze = center_world + cfg.gaze_jitter_m * np.stack([_smooth(rng, t) for _ in range(3)], 1)
    roll = np.radians(cfg.roll_deg) * _smooth(rng, t)
    return np.stack([look_at(eye[i], gaze[i], up_world, roll[i]) for i in range(n_frames)])


def moved_pose(
    T_world_obj: np.ndarray, velocity_world: np.ndarray, omega_world: np.ndarray, t: float
) -> np.ndarray:
    """Pose after ``t`` seconds of constant velocity (m/s) and spin (rad/s) about the origin."""
    if t == 0 or (not np.any(velocity_world) and not np.any(omega_world)):
        return T_world_obj
    w = np.asarray(omega_world, np.float64)
    T = T_world_obj.copy()
    T[:3, :3] = rotation_about(w, float(np.linalg.norm(w) * t)) @ T_world_obj[:3, :3]
    T[:3, 3] = T_world_obj[:3, 3] + np.asarray(velocity_world) * t
    return T
