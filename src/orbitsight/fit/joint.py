"""Stage 4c: joint refinement of pose (6 DoF) and parameters.

Robust least squares over x = (rotation vector of a correction R = exp(w) R0,
translation, free parameters), bounded by the catalog ranges, with three groups
of residuals:

* refined points: the template's signed distance at the current parameters
  (``Model.sdf``, object frame), at most ``max_points`` of them;
* lifted keypoints, split along each keypoint's ray: the part across the ray is
  as good as the 2-D keypoint, the part along it carries the lifting bias of
  silhouette and hidden keypoints (``refine.lift``) and is weighted down; a
  keypoint seen in 2-D without depth (``kp_ray_only``) keeps only the part across;
* a prior tying the parameters measured on the cloud (``fit.size``: the dish
  diameter from its rim) to that measure, as the signed distance of visible points
  cannot tell a dish larger than its rim; keypoint-measured parameters get none.

Each residual goes through a soft-L1 (pseudo-Huber) map with its own scale
before the group weights, so ``least_squares`` runs with a linear loss.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from orbitsight.catalog import get_template
from orbitsight.fit.fastsdf import parametric_sdf
from orbitsight.fit.size import keypoint_basis, keypoints_fast


@dataclass(frozen=True)
class JointConfig:
    """Joint pose and size refinement."""

    max_points: int = 200
    """Refined points used (a deterministic random subset)."""
    lod: int = 1
    """Template level of detail fitted (lod 2 details are left to the robust loss)."""
    sdf_scale_m: float = 0.01
    """Soft-L1 scale of the signed distances in the final stage, metres."""
    coarse_sdf_scales_m: tuple[float, ...] = ()
    """Wider soft-L1 scales run first (a graduated basin for a rough start), metres."""
    keypoint_scale_m: float = 0.02
    """Soft-L1 scale of the keypoint residuals, metres."""
    sdf_weight: float = 1.0
    """Weight of the point group (per point over sqrt(N))."""
    keypoint_weight: float = 1.0
    """Weight of the keypoint group across the rays (per keypoint over sqrt(k))."""
    along_ray_weight: float = 0.2
    """Extra factor on the keypoint residual along the ray (lifting bias)."""
    two_sided_min_weight: float = 0.5
    """Keypoints below this weight (hidden ones, predicted with low p) only bound
    their depth from the front."""
    prior_scale_m: float = 0.05
    """Parameter prior: a deviation of this much costs as much as one keypoint."""
    prior_weight: float = 0.3
    """Weight of the parameter prior."""
    max_nfev: int = 30
    """Residual evaluations allowed to least_squares (each a model instance)."""
    tol: float = 1e-5
    """ftol, xtol and gtol of least_squares (relative cost / step / gradient)."""
    seed: int = 0
    """Seed of the point subset."""
    analytic_pose_jacobian: bool = True
    """Analytic Jacobian (pose and parameter columns, fast); False: 2-point differences."""



@dataclass(frozen=True)
class JointResult:
    """Outcome of ``refine_joint``."""

    T_cam_obj: np.ndarray
    """(4, 4) float64 template frame to left camera."""
    params: dict[str, float]
    """Fitted parameters, inside the catalog ranges."""
    cost: float
    """Final robust cost (half the sum of squared mapped residuals)."""
    rms_sdf_m: float
    """RMS signed distance of the points used, metres."""
    median_abs_sdf_m: float
    """Median absolute signed distance of the points used (robust to outliers), metres."""
    nfev: int
    """Residual evaluations used."""
    success: bool
    """least_squares reported convergence or ran its budget without a NaN."""


def _robust(r: np.ndarray, f: float) -> np.ndarray:
    """Map residuals so that their square is 2 f^2 (sqrt(1 + (r/f)^2) - 1) (soft-L1)."""
    return np.sign(r) * f * np.sqrt(2.0 * (np.sqrt(1.0 + (r / f) ** 2) - 1.0))


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    """(3, 3) left Jacobian of SO(3) at rotation vector w: d exp(w) = [J dw] exp(w)."""
    th = float(np.linalg.norm(w))
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-8:
        return np.eye(3) + 0.5 * W
    return (np.eye(3) + (1 - np.cos(th)) / th**2 * W
            + (th - np.sin(th)) / th**3 * W @ W)


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of rotation vector w (Rodrigues)."""
    th = float(np.sqrt(w @ w))
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-8:
        return np.eye(3) + W + 0.5 * W @ W
    return np.eye(3) + np.sin(th) / th * W + (1 - np.cos(th)) / th**2 * W @ W


def _robust_slope(r: np.ndarray, f: float) -> np.ndarray:
    """Derivative of ``_robust`` at r."""
    a = np.abs(r)
    phi = np.sqrt(2.0 * (np.sqrt(1.0 + (r / f) ** 2) - 1.0)) * f
    with np.errstate(invalid="ignore", divide="ignore"):
        d = a / (np.sqrt(1.0 + (r / f) ** 2) * phi)
    # below 1e-4 f the slope is 1 to 1e-8, and sqrt(1 + (r/f)^2) - 1 rounds to 0 near
    # 1e-8 f (an infinite slope): the limit is used there
    return np.where(a < 1e-4 * f, 1.0, d)


def finite_rows(points: np.ndarray) -> np.ndarray:
    """The rows of (N, 3) points without NaN or inf (the array itself when all are)."""
    ok = np.isfinite(points[:, 0] + points[:, 1] + points[:, 2])  # 10x faster than all()
    return points if ok.all() else points[ok]


def subsample(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """At most n rows of (N, 3) points, a deterministic random subset."""
    points = finite_rows(points)
    if len(points) <= n:
        return points
    return points[np.random.default_rng(seed).choice(len(points), n, replace=False)]


def refine_joint(
    class_name: str,
    R0: np.ndarray,
    t0: np.ndarray,
    params0: dict[str, float],
    points_cam: np.ndarray,
    kp_cam: np.ndarray,
    kp_valid: np.ndarray,
    kp_weight: np.ndarray,
    order: np.ndarray | None = None,
    kp_inlier: np.ndarray | None = None,
    prior: dict[str, float] | None = None,
    prior_mask: np.ndarray | None = None,
    cfg: JointConfig = JointConfig(),
    kp_ray_only: np.ndarray | None = None,
    _probe: list | None = None,
) -> JointResult:
    """Refine pose R0 (3, 3), t0 (3,) and ``params0`` against (N, 3) camera-frame
    points and (k, 3) lifted keypoints (observed i matched to template order[i]).

    Keypoints outside ``kp_inlier`` (RANSAC outliers: mostly hidden keypoints whose
    lifted depth is the visible surface in front of them) keep their ray and bound
    the depth from one side only: the model keypoint may lie behind, not in front.
    The parameter prior applies where ``prior_mask`` (P,) is True (default: none).
    Keypoints where ``kp_ray_only`` (k,) is True are rays (any point of kp_cam's
    row on the ray will do): only their distance across the ray counts.
    """
    tpl = get_template(class_name)
    names = tpl.param_names
    lo = np.array([tpl.param_ranges[n][0] for n in names])
    hi = np.array([tpl.param_ranges[n][1] for n in names])
    p0 = np.clip([params0[n] for n in names], lo, hi)
    pr = np.clip([(prior or params0)[n] for n in names], lo, hi)
    pts = subsample(np.asarray(points_cam, np.float64), cfg.max_points, cfg.seed)
    order = np.arange(len(kp_cam)) if order is None else np.asarray(order)
    kv = np.flatnonzero(kp_valid)
    obs = kp_cam[kv]
    u = obs / np.linalg.norm(obs, axis=1, keepdims=True) if len(kv) else obs
    wk = np.sqrt(np.asarray(kp_weight, np.float64)[kv])
    inl = np.ones(len(kp_cam), bool) if kp_inlier is None else np.asarray(kp_inlier, bool)
    # along the ray only confident inliers are two-sided; the rest (likely hidden: the
    # visible surface lies in front of them) only bound the depth from the front
    inl = inl[kv] & (np.asarray(kp_weight, np.float64)[kv] >= cfg.two_sided_min_weight)
    # along the ray: a_w for two-sided keypoints, one-sided (1) for the rest, none for rays
    ray_only = (np.zeros(len(kv), bool) if kp_ray_only is None
                else np.asarray(kp_ray_only, bool)[kv])
    a_w = np.where(ray_only, 0.0, np.where(inl, cfg.along_ray_weight, 1.0))
    n_pts, n_kp = max(len(pts), 1), max(len(kv), 1)
    g_sdf = cfg.sdf_weight / np.sqrt(n_pts)
    g_kp = cfg.keypoint_weight / np.sqrt(n_kp)
    pm = np.zeros(len(names), bool) if prior_mask is None else np.asarray(prior_mask, bool)
    g_pr = pm * cfg.prior_weight * cfg.keypoint_scale_m / cfg.prior_scale_m

    psdf = parametric_sdf(tpl.name, cfg.lod)
    basis = keypoint_basis(tpl.name)
    sel = order[kv]
    # per keypoint projector across its ray
    proj = np.eye(3)[None] - u[:, :, None] * u[:, None, :] if len(kv) else np.zeros((0, 3, 3))

    def unpack(x):
        R = _exp_so3(x[:3]) @ R0
        return R, t0 + x[3:6], np.clip(x[6:], lo, hi)

    s_kp, h = cfg.keypoint_scale_m, 1e-5
    scale = [cfg.sdf_scale_m]

    def kp_res(R, t, kp_obj):
        if not len(kv):
            return np.zeros(0)
        e = kp_obj[sel] @ R.T + t - obs
        along = np.sum(e * u, axis=1)
        perp = e - along[:, None] * u
        along = a_w * np.where(inl, along, np.minimum(along, 0.0))
        return np.concatenate([(g_kp * wk[:, None] * _robust(perp, s_kp)).ravel(),
                               g_kp * wk * _robust(along, s_kp)])

    last: dict = {}  # the SDF and its derivatives at the latest residual point

    def sdf_terms(x, R, t, p):
        """(q, s, spatial gradient, parameter derivatives or None) at x, cached: the
        accepted point's residuals and Jacobian share one evaluation."""
        key = x.tobytes()
        if last.get("key") != key:
            q = (pts - t) @ R
            if psdf.analytic_params:
                s0, g, dp = psdf.sdf_grad_params(p, q)
            else:
                (s0, g), dp = psdf.stack(p).sdf_grad(q), None
            last.update(key=key, val=(q, s0, g, dp))
        return last["val"]

    def residuals(x):
        R, t, p = unpack(x)
        r_sdf = (g_sdf * _robust(sdf_terms(x, R, t, p)[1], scale[0]) if len(pts) else [])
        return np.concatenate([r_sdf, kp_res(R, t, keypoints_fast(tpl, p)), g_pr * (p - pr)])

    def kp_jacobian(x, R, t, p):
        """(4k, 6 + P) analytic Jacobian of the keypoint block."""
        kp_obj = keypoints_fast(tpl, p)
        v = kp_obj[sel] @ R.T  # rotated model keypoints
        e = v + t - obs
        along = np.sum(e * u, axis=1)
        perp = e - along[:, None] * u
        de = np.zeros((len(kv), 3, len(x)))
        Vx = np.zeros((len(kv), 3, 3))
        Vx[:, 0, 1], Vx[:, 0, 2], Vx[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
        Vx -= np.transpose(Vx, (0, 2, 1))
        de[:, :, 0:3] = -Vx @ _left_jacobian(x[:3])
        de[:, :, 3:6] = np.eye(3)[None]
        if basis is not None:
            de[:, :, 6:] = np.einsum("ij,qkj->kiq", R, basis[1][:, sel])
        else:  # not affine: numerical keypoint slopes
            for j in range(len(names)):
                pj = p.copy()
                step = h if p[j] + h <= hi[j] else -h
                pj[j] += step
                de[:, :, 6 + j] = (keypoints_fast(tpl, pj)[sel] - kp_obj[sel]) @ R.T / step
        a_eff = a_w * np.where(inl, along, np.minimum(along, 0.0))
        da = a_w * np.where(inl, 1.0, (along < 0.0).astype(float))
        J_perp = (g_kp * wk[:, None, None] * _robust_slope(perp, s_kp)[:, :, None]
                  * (proj @ de))
        J_along = (g_kp * wk * _robust_slope(a_eff, s_kp) * da)[:, None] * np.einsum(
            "ki,kij->kj", u, de)
        return np.concatenate([J_perp.reshape(-1, len(x)), J_along])

    def jacobian(x):
        # point block: pose columns from the SDF's analytic gradient (the nearest
        # part's outward normal) and SO(3)'s left Jacobian, parameter columns from the
        # nearest part's analytic attribute derivatives; keypoint block analytic
        R, t, p = unpack(x)
        n_r = len(pts) + 4 * len(kv) + len(names)
        J = np.zeros((n_r, len(x)))
        if len(pts):
            q, s0, g, dp = sdf_terms(x, R, t, p)
            g_cam = g @ R.T
            d = g_sdf * _robust_slope(s0, scale[0])
            J[: len(pts), 0:3] = (np.cross(g_cam, pts - t) * d[:, None]) @ _left_jacobian(x[:3])
            J[: len(pts), 3:6] = -g_cam * d[:, None]
            if dp is not None:
                J[: len(pts), 6:] = dp * d[:, None]
            else:  # forward differences of the stacked SDF
                r0 = _robust(s0, scale[0])
                for j in range(len(names)):
                    pj = p.copy()
                    step = h if p[j] + h <= hi[j] else -h
                    pj[j] += step
                    J[: len(pts), 6 + j] = g_sdf * (
                        _robust(psdf.stack(pj).sdf(q), scale[0]) - r0) / step
        if len(kv):
            J[len(pts): len(pts) + 4 * len(kv)] = kp_jacobian(x, R, t, p)
        J[len(pts) + 4 * len(kv):, 6:] = np.diag(g_pr)
        return J

    x0 = np.concatenate([np.zeros(6), p0])
    lb = np.concatenate([np.full(6, -np.inf), lo])
    ub = np.concatenate([np.full(6, np.inf), hi])
    x0[6:] = np.clip(x0[6:], lo + 1e-9, hi - 1e-9)
    if _probe is not None:  # tests: the residual and Jacobian functions at the final scale
        scale[0] = cfg.sdf_scale_m
        _probe.extend([residuals, jacobian, x0])
    x, ok, nfev, cost = x0, True, 0, float("inf")
    for sc in (*cfg.coarse_sdf_scales_m, cfg.sdf_scale_m):  # graduated: wide basin first
        scale[0] = sc
        try:
            sol = least_squares(residuals, x, jac=jacobian if cfg.analytic_pose_jacobian else
                                "2-point", bounds=(lb, ub), method="trf", x_scale="jac",
                                max_nfev=cfg.max_nfev, diff_step=1e-4, ftol=cfg.tol,
                                xtol=cfg.tol, gtol=cfg.tol)
        except ValueError:
            x, ok, cost = x0, False, float("inf")
            break
        x, nfev, cost = sol.x, nfev + int(sol.nfev), float(sol.cost)
        ok = ok and bool(np.all(np.isfinite(sol.fun)))
    R, t, p = unpack(x)
    pd = dict(zip(names, p.tolist(), strict=True))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    rms = med = float("nan")
    if len(pts):
        sdf = psdf.sdf(p, (pts - t) @ R)
        rms, med = float(np.sqrt(np.mean(sdf**2))), float(np.median(np.abs(sdf)))
    return JointResult(T_cam_obj=T, params=pd, cost=cost, rms_sdf_m=rms, median_abs_sdf_m=med,
                       nfev=nfev, success=ok)


def robust_cost(class_name: str, R: np.ndarray, t: np.ndarray, params: dict[str, float],
                points_cam: np.ndarray, cfg: JointConfig = JointConfig()) -> float:
    """Mean soft-L1 cost of (N, 3) points against the template at pose (R, t)."""
    pts = subsample(np.asarray(points_cam, np.float64), cfg.max_points, cfg.seed)
    if not len(pts):
        return float("inf")
    tpl = get_template(class_name)
    x = np.array([params[n] for n in tpl.param_names], np.float64)
    sdf = parametric_sdf(tpl.name, cfg.lod).sdf(x, (pts - t) @ R)
    return float(np.mean(_robust(sdf, cfg.sdf_scale_m) ** 2))


def surface_depths(class_name: str, R: np.ndarray, t: np.ndarray, params: dict[str, float],
                   order: np.ndarray, valid: np.ndarray, lod: int = 1,
                   samples: int = 256) -> np.ndarray:
    """(k,) how far each valid model keypoint (template keypoint order[i], at pose R, t)
    lies behind the model's first surface along its own camera ray: its distance
    from the camera minus the first hit's; 0 where the ray meets no surface before
    it (a keypoint on the visible surface or the silhouette) and for invalid rows.

    A lifted keypoint's depth is that of the visible surface around it, so a
    keypoint inside a part (a handrail's bar ends, a box's far corners) is lifted
    this much in front of where it is (``FitConfig.surface_keypoints``)."""
    tpl = get_template(class_name)
    names = tpl.param_names
    x = np.array([params[n] for n in names], np.float64)
    kp = keypoints_fast(tpl, x)[np.asarray(order)]
    out = np.zeros(len(kp))
    idx = np.flatnonzero(valid)
    if not len(idx):
        return out
    m = kp[idx] @ R.T + t  # camera frame
    dist = np.linalg.norm(m, axis=1)
    u = m / dist[:, None]
    span = float(np.linalg.norm(np.ptp(kp, axis=0))) + 0.05
    s = np.linspace(0.0, 1.0, samples)
    ts = np.maximum(dist[:, None] - span * (1.0 - s[None]), 1e-3)  # up to the keypoint
    q = (ts[..., None] * u[:, None, :] - t) @ R  # object frame
    sdf = parametric_sdf(tpl.name, lod).sdf(x, q.reshape(-1, 3)).reshape(len(idx), samples)
    for j in range(len(idx)):
        inside = np.flatnonzero(sdf[j] <= 0.0)
        if not len(inside) or inside[0] == 0:
            continue  # no surface before the keypoint, or the camera is inside
        i = inside[0]
        a, b = sdf[j, i - 1], sdf[j, i]
        hit = ts[j, i - 1] + (ts[j, i] - ts[j, i - 1]) * a / (a - b)
        out[idx[j]] = max(dist[j] - hit, 0.0)
    return out
