"""Stage 4a: orientation and position from lifted keypoints (paper, 2.8).

Observed keypoints (left camera) are matched to the template's keypoints
(object frame) in catalog order: weighted least squares without scale
(Kabsch / Umeyama) inside RANSAC over minimal 3-point sets, every set tried
when there are few keypoints.  A symmetry that applies to keypoints (the
handrail's pi about z swaps the feet and the ends) adds its keypoint order as a
second hypothesis; a pose-only symmetry (the solar panel's pi about x, the
antenna's rotation about its boresight) needs no change here.

When the template keypoints that were observed are collinear (the antenna's
three keypoints lie on the boresight; a handrail seen without its feet), the
points fix an axis only: ``align_axis`` returns poses about that axis at
``roll_samples`` angles and the joint fit chooses among them on the cloud.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from orbitsight.catalog.template import Template


@dataclass(frozen=True)
class PoseConfig:
    """RANSAC over keypoint triplets."""

    inlier_m: float = 0.03
    """Inlier threshold on the 3-D keypoint residual at zero range, metres."""
    inlier_per_m: float = 0.02
    """Added to the threshold per metre of range (lifting and stereo errors grow with Z)."""
    max_hypotheses: int = 200
    """Triplets tried; all of them when there are fewer."""
    collinear_m: float = 0.01
    """Points whose second principal extent is below this are collinear, metres."""
    roll_samples: int = 8
    """Rolls about the axis tried when the keypoints fix only an axis."""
    seed: int = 0
    """RNG seed for the triplet sample (deterministic results)."""


@dataclass(frozen=True)
class PoseHypothesis:
    """A pose of the template in the camera frame and the keypoints that agree."""

    R_cam_obj: np.ndarray
    """(3, 3) float64 rotation, object to left camera."""
    t_cam_obj: np.ndarray
    """(3,) float64 translation, left camera frame, metres."""
    inliers: np.ndarray
    """(k,) bool keypoints within the inlier threshold."""
    order: np.ndarray
    """(k,) int64: observed keypoint i matched to template keypoint order[i]."""
    rms_m: float
    """Weighted RMS residual of the inliers, metres."""


def kabsch(a_obj: np.ndarray, b_cam: np.ndarray, w: np.ndarray | None = None):
    """R (3, 3), t (3,) minimising sum w |R a + t - b|^2 for (n, 3) a, b (n >= 3)."""
    w = np.ones(len(a_obj)) if w is None else np.asarray(w, np.float64)
    w = w / w.sum()
    ca, cb = w @ a_obj, w @ b_cam
    H = ((a_obj - ca) * w[:, None]).T @ (b_cam - cb)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cb - R @ ca


def second_extent(points: np.ndarray) -> float:
    """Second singular value of centred (n, 3) points over sqrt(n): 0 when collinear."""
    if len(points) < 2:
        return 0.0
    s = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return float(s[1] / np.sqrt(len(points))) if len(s) > 1 else 0.0


def keypoint_orders(tpl: Template) -> list[np.ndarray]:
    """Keypoint orders to try: identity plus one per keypoint-swapping symmetry step."""
    orders = [np.arange(len(tpl.keypoint_names))]
    for sym in tpl.symmetries:
        if "keypoints" in sym.applies_to and sym.keypoint_swap:
            perm = sym.keypoint_permutation(tpl.keypoint_names)
            if not any(np.array_equal(perm, o) for o in orders):
                orders.append(perm)
    return orders


def _score(R, t, model, obs, w, ok, cfg: PoseConfig):
    r = np.linalg.norm(model @ R.T + t - obs, axis=1)
    thr = cfg.inlier_m + cfg.inlier_per_m * np.abs(obs[:, 2])
    inl = ok & (r < thr)
    rms = float(np.sqrt(np.sum(w[inl] * r[inl] ** 2) / max(w[inl].sum(), 1e-12)))
    return inl, float(w[inl].sum()), rms


def _kabsch_batch(a: np.ndarray, b: np.ndarray, w: np.ndarray):
    """Batched weighted Kabsch: a, b (T, n, 3), w (T, n) -> R (T, 3, 3), t (T, 3)."""
    w = w / w.sum(axis=1, keepdims=True)
    ca, cb = np.einsum("tn,tnc->tc", w, a), np.einsum("tn,tnc->tc", w, b)
    H = np.einsum("tn,tni,tnj->tij", w, a - ca[:, None], b - cb[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("tji,tkj->tik", Vt, U)))
    d[d == 0] = 1.0
    D = np.zeros((len(a), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.einsum("tji,tjk,tlk->til", Vt, D, U)
    return R, cb - np.einsum("tij,tj->ti", R, ca)


def ransac_pose(
    tpl: Template,
    model_kp: np.ndarray,
    obs_cam: np.ndarray,
    valid: np.ndarray,
    weight: np.ndarray,
    cfg: PoseConfig = PoseConfig(),
) -> PoseHypothesis | None:
    """Best pose from (k, 3) template keypoints and (k, 3) observed ones.

    Every triplet (or ``max_hypotheses`` random ones) and keypoint order is solved
    at once (batched Kabsch); the best by inlier weight, then RMS, is refitted on
    its inliers.  None when fewer than 3 keypoints are valid or every triplet is
    degenerate.
    """
    idx = np.flatnonzero(valid)
    if len(idx) < 3:
        return None
    trip = np.array(list(combinations(idx, 3)))
    if len(trip) > cfg.max_hypotheses:
        rng = np.random.default_rng(cfg.seed)
        trip = trip[rng.choice(len(trip), cfg.max_hypotheses, replace=False)]
    w = np.where(valid, weight, 0.0)
    thr = cfg.inlier_m + cfg.inlier_per_m * np.abs(obs_cam[:, 2])
    best = None
    for order in keypoint_orders(tpl):
        model = model_kp[order]
        a, b = model[trip], obs_cam[trip]
        ok = (_extent2(a) >= cfg.collinear_m) & (_extent2(b) >= cfg.collinear_m)
        if not ok.any():
            continue
        a, b, tr = a[ok], b[ok], trip[ok]
        R, t = _kabsch_batch(a, b, w[tr] + 1e-9)
        r = np.linalg.norm(np.einsum("tij,kj->tki", R, model) + t[:, None] - obs_cam, axis=2)
        inl = valid & (r < thr)
        score = (inl * w).sum(axis=1)
        rms = np.sqrt((inl * w * r**2).sum(axis=1) / np.maximum(score, 1e-12))
        for i in np.lexsort((rms, -score))[:3]:
            if inl[i].sum() < 3:
                continue
            R1, t1 = kabsch(model[inl[i]], obs_cam[inl[i]], w[inl[i]] + 1e-9)
            in1, s1, rms1 = _score(R1, t1, model, obs_cam, w, valid, cfg)
            if in1.sum() < 3:
                in1, s1, rms1, R1, t1 = inl[i], score[i], rms[i], R[i], t[i]
            key = (round(float(s1), 6), -float(rms1))
            if best is None or key > best[0]:
                best = (key, PoseHypothesis(R1, t1, in1, order.copy(), float(rms1)))
    return None if best is None else best[1]


def _extent2(tri: np.ndarray) -> np.ndarray:
    """(T,) second extent (as ``second_extent``) of (T, n, 3) point sets."""
    c = tri - tri.mean(axis=1, keepdims=True)
    return np.linalg.svd(c, compute_uv=False)[:, 1] / np.sqrt(tri.shape[1])


def _rot_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking unit a to unit b (the shortest arc)."""
    v = np.cross(a, b)
    c = float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        p = np.eye(3)[np.argmin(np.abs(a))]
        p = p - (p @ a) * a
        p /= np.linalg.norm(p)
        return 2 * np.outer(p, p) - np.eye(3)
    V = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + V + V @ V / (1 + c)


def align_axis(
    model_kp: np.ndarray,
    obs_cam: np.ndarray,
    valid: np.ndarray,
    weight: np.ndarray,
    cfg: PoseConfig = PoseConfig(),
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses (R (3, 3), t (3,)) that put collinear template keypoints on the line of
    the observed ones, at ``cfg.roll_samples`` rolls about it; [] if < 2 points.

    The axis sign is the one that orders the points as the template does; the
    position is the weighted least-squares shift along the line.
    """
    idx = np.flatnonzero(valid)
    if len(idx) < 2:
        return []
    m, o, w = model_kp[idx], obs_cam[idx], weight[idx] + 1e-9
    cm, co = np.average(m, 0, w), np.average(o, 0, w)
    am = np.linalg.svd(m - cm)[2][0]
    ao = np.linalg.svd(o - co)[2][0]
    if np.sum(((m - cm) @ am) * ((o - co) @ ao) * w) < 0:
        ao = -ao
    R0 = _rot_between(am, ao)
    out = []
    for k in range(cfg.roll_samples):
        ang = 2 * np.pi * k / cfg.roll_samples
        A = np.array([[0, -ao[2], ao[1]], [ao[2], 0, -ao[0]], [-ao[1], ao[0], 0]])
        Rr = np.eye(3) + np.sin(ang) * A + (1 - np.cos(ang)) * A @ A
        R = Rr @ R0
        out.append((R, co - R @ cm))
    return out
