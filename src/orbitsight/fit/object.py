"""Stage 4: one detection's replacing model: size, pose, joint refinement.

``fit_object`` chains the steps of ``fit.size``, ``fit.pose`` and ``fit.joint``
and turns every degenerate input into a ``Skip`` with a stated reason instead of
an exception or an invented pose.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from orbitsight.catalog import get_template
from orbitsight.errors import OrbitsightError, TemplateError
from orbitsight.eval.pose_error import rotation_error_deg
from orbitsight.fit.cloud import (
    cloud_hypotheses,
    extent_mask,
    extents_from_cloud,
    hypothesis_cost,
    tilted_starts,
)
from orbitsight.fit.config import FitConfig, Skip
from orbitsight.fit.evidence import left_at_start, measured_result, unevidenced
from orbitsight.fit.fastsdf import parametric_sdf
from orbitsight.fit.joint import (
    JointResult,
    finite_rows,
    refine_joint,
    robust_cost,
    subsample,
    surface_depths,
)
from orbitsight.fit.placements import (
    bar_estimate,
    fitted_thickness,
    make_estimate,
    plate_estimate,
    rim_estimate,
    view_inconsistency,
)
from orbitsight.fit.pose import align_axis, kabsch, ransac_pose, second_extent
from orbitsight.fit.size import cloud_param_mask, size_from_cloud, size_from_keypoints
from orbitsight.fit.support import SUPPORT_PARAM, onto_support, standoff_height
from orbitsight.fit.visibility import view_shares
from orbitsight.structures import (
    DepthFrame,
    Detection,
    LiftedKeypoints,
    ObjectEstimate,
    RefinedObject,
)


def fit_object(
    det: Detection,
    lifted: LiftedKeypoints,
    refined: RefinedObject,
    T_world_cam: np.ndarray,
    cfg: FitConfig = FitConfig(),  # noqa: B008 - frozen, immutable default
    index: int = 0,
    *,
    support: np.ndarray | None = None,
    open_share: float = 0.0,
    depth: DepthFrame | None = None,
    K: np.ndarray | None = None,
    dist: np.ndarray | None = None,
    image: np.ndarray | None = None,
) -> ObjectEstimate | Skip:
    """Place the template of ``det.class_name``: ObjectEstimate, or Skip with a reason.

    lifted (k, 3) and refined (N, 3) are in the left camera frame; T_world_cam is
    the (4, 4) left camera pose; ``index`` goes to ObjectEstimate.detection.
    ``support``: (M, 3) camera-frame points around the detection's mask
    (``fit.support.ring_points``), where a mounted class looks for its surface;
    ``open_share``: the share of that ring looking into open space
    (``fit.support.ring_open_share``), where it measures its height on itself.
    ``depth``, ``K``, ``dist``: the frame's depth and the left camera, with which a
    cloud-only fit is checked against what the camera sees past it
    (``FitConfig.cloud_max_see_through``); without them that check is not made, and
    a plate class (``FitConfig.plate``) seen with fewer than 3 keypoints with depth is
    skipped.  ``image``: the left image (RGB), whose colour tells a plate's faces apart.
    """
    try:
        tpl = get_template(det.class_name)
    except (TemplateError, KeyError, ValueError):
        return Skip(f"unknown class {det.class_name!r}", index)
    if not np.asarray(det.mask).any():
        return Skip("empty mask", index)
    kp_group = dict(cfg.keypoint_weights).get(tpl.name)
    if kp_group is not None:
        cfg = replace(cfg, joint=replace(cfg.joint, keypoint_weight=kp_group))
    pts = np.asarray(refined.points_cam, np.float64).reshape(-1, 3)
    pts = finite_rows(pts)
    if len(pts) == 0:
        return Skip("no valid depth in mask", index)
    if len(pts) < cfg.min_points:
        return Skip(f"too few points with depth ({len(pts)} < {cfg.min_points})", index)
    obs = np.asarray(lifted.points_cam, np.float64)
    k = len(tpl.keypoint_names)
    if obs.shape != (k, 3):
        return Skip(f"{k} keypoints expected for {tpl.name}, got {obs.shape[0]}", index)
    valid = np.asarray(lifted.valid, bool) & np.all(np.isfinite(obs), axis=1)
    weight = np.where(valid, np.asarray(lifted.weight, np.float64), 0.0)
    valid &= weight > 0
    obs = np.where(valid[:, None], obs, 0.0)
    n = int(valid.sum())
    with_rays = _with_rays(lifted, obs, valid, weight, pts, cfg)
    depth_share = len(pts) / max(int(np.asarray(refined.mask).sum()), len(pts), 1)
    view = None
    if depth is not None:
        if K is None:
            raise OrbitsightError("fit_object: depth= needs the camera matrix K= too")
        view = (np.asarray(depth.depth), np.asarray(K, np.float64),
                np.zeros(5) if dist is None else np.asarray(dist, np.float64))
    if n < 3 and view is not None and tpl.name in cfg.plate.classes:
        return plate_estimate(tpl, det, lifted, refined, pts, view, image, T_world_cam, cfg,
                              index, n)
    if (n < 2 and view is not None and tpl.name in cfg.bar.classes
            and (n + int(with_rays[3].sum()) < cfg.cloud_min_seen or n < cfg.bar_min_depth)):
        return bar_estimate(tpl, det, lifted, refined, pts, obs, valid, with_rays[3], view,
                            T_world_cam, cfg, index, n, support, open_share)
    if n < 2:
        return _cloud_only(tpl, det, pts, obs, valid, weight, T_world_cam, cfg, index, n,
                           with_rays, support, open_share, depth_share, view, lifted, refined)

    params, by_keypoints = size_from_keypoints(tpl.name, obs, valid, weight, cfg=cfg.size)
    model_kp = tpl.keypoints_at(params)
    model_line = second_extent(model_kp[valid]) < cfg.model_collinear_m
    obs_line = second_extent(obs[valid]) < cfg.pose.collinear_m
    order = np.arange(k)
    inliers = valid
    continuous = any(sym.kind == "continuous" for sym in tpl.symmetries)
    if model_line and (n >= 3 or continuous):
        starts = align_axis(model_kp, obs, valid, weight, cfg.pose)
        if continuous:  # the roll about the line is the symmetry: one start is enough
            starts = starts[:1]
    elif n < 3:
        return _cloud_only(tpl, det, pts, obs, valid, weight, T_world_cam, cfg, index, n,
                           with_rays, support, open_share, depth_share, view, lifted, refined)
    elif obs_line:
        return Skip("keypoints collinear", index)
    else:
        hyp = ransac_pose(tpl, model_kp, obs, valid, weight, cfg.pose)
        if hyp is None:
            return Skip("keypoints collinear or no consistent keypoint triplet", index)
        order, inliers = hyp.order, hyp.inliers
        if not (np.array_equal(order, np.arange(k)) and np.array_equal(inliers, valid)):
            # sizes again from the inliers only (not needed when they are the keypoints
            # the sizes came from, in template order), then the pose at those sizes
            obs_in = np.zeros_like(obs)
            obs_in[inliers] = obs[inliers]
            back = np.argsort(order)
            params, by_keypoints = size_from_keypoints(tpl.name, obs_in[back], inliers[back],
                                                       weight[back], cfg=cfg.size)
        model_kp = tpl.keypoints_at(params)[order]
        R, t = kabsch(model_kp[inliers], obs[inliers], weight[inliers] + 1e-9)
        starts = [(R, t)]
        if tpl.name in cfg.outliers_behind_as_rays:
            with_rays = _behind_as_rays(with_rays, model_kp @ R.T + t, inliers)

    obs_r, valid_r, weight_r, only = with_rays
    best = _refine(tpl, pts, obs_r, valid_r, weight_r, starts, params, order, inliers, cfg,
                   ray_only=only)
    med = best.median_abs_sdf_m
    if not best.success or not np.isfinite(med) or med > cfg.max_median_m:
        return Skip(f"fit did not converge (median |sdf| {med:.3f} m, "
                    f"limit {cfg.max_median_m:.3f} m)", index)
    base = _base_seen(tpl, order, inliers)
    best, extra = _on_support(tpl, best, support, pts, open_share, base, cfg)
    best, extra = _turn_by_view(tpl, best, extra, pts, view, cfg)
    if tpl.name in cfg.plate.classes:  # a plate's T: its edge faces, not the fit's pull
        best, extra = fitted_thickness(tpl, best, extra, refined, det, pts, view, cfg)
    extra = left_at_start(tpl, best, params, by_keypoints, pts, cfg, extra)
    used = [tpl.keypoint_names[o] for o, u in zip(order, inliers | (valid_r & only), strict=True)
            if u]
    depth_used = [tpl.keypoint_names[o] for o, u in zip(order, inliers, strict=True) if u]
    return make_estimate(tpl, det, best, T_world_cam, index, int(inliers.sum()), bool(model_line),
                         rays_used=int(only.sum()),
                         **unevidenced(tpl, best, pts, used, cfg, extra, view, depth_used))



def _with_rays(lifted: LiftedKeypoints, obs, valid, weight, pts, cfg: FitConfig):
    """(obs, valid, weight, ray_only (k,)) with the keypoints seen in 2-D but without
    depth added (``FitConfig.rays``), each at the cloud's median depth on its ray (any
    point of the ray would do); ray_only is all False without such keypoints."""
    only = np.zeros(len(valid), bool)
    if cfg.rays and lifted.rays is not None and lifted.presence is not None:
        ray = np.asarray(lifted.rays, np.float64).reshape(-1, 3)
        p = np.asarray(lifted.presence, np.float64).reshape(-1)
        only = ~valid & np.all(np.isfinite(ray), axis=1) & (p >= cfg.ray_min_presence)
    if not only.any():
        return obs, valid, weight, only
    z = float(np.median(pts[:, 2]))
    return (np.where(only[:, None], ray * z, obs), valid | only, np.where(only, p, weight),
            only)



def _behind_as_rays(with_rays, model_cam: np.ndarray, inliers: np.ndarray):
    """``with_rays`` with the RANSAC outliers whose lifted point lies behind where the
    pose puts them (``model_cam`` (k, 3), observed order) made rays: the lift read a
    surface behind the keypoint (a thin part's background through its mask), so its
    depth says nothing, while its 2-D position still holds.  The joint fit bounds an
    outlier's depth from the front (``refine_joint``), right for a hidden keypoint lifted
    onto the surface in front of it and wrong for one lifted behind, which it pulls back
    (``FitConfig.outliers_behind_as_rays``)."""
    obs, valid, weight, only = with_rays
    norm = np.linalg.norm(obs, axis=1)
    along = np.einsum("ij,ij->i", model_cam - obs, obs) / np.maximum(norm, 1e-12)
    behind = valid & ~only & ~inliers & (along < 0.0)
    if not behind.any():
        return with_rays
    return obs, valid, weight, only | behind


def _base_seen(tpl, order, used) -> bool:
    """Whether a keypoint on the mounting surface (``SupportSpec.base_keypoints``) is
    among the ``used`` (k,) observed keypoints, observed i being template order[i]."""
    spec = SUPPORT_PARAM.get(tpl.name)
    if spec is None:
        return False
    names = tpl.keypoint_names
    return any(u and names[o] in spec.base_keypoints for o, u in zip(order, used, strict=True))



def _on_support(tpl, best, support, pts, open_share: float, base_seen: bool,
                cfg: FitConfig):
    """``best`` with a mounted class's origin on the surface around it (``fit.support``),
    or in open space, when no keypoint on its base was fitted (``base_seen``), its
    height from its own standoffs in the refined points ``pts``; and the extras that
    say so.  Unchanged when neither applies; then, without a base keypoint, the extra
    ``unmeasured`` names the height parameter (the fusion leaves it out)."""
    spec = SUPPORT_PARAM.get(tpl.name)
    # the height of a mounted class is measured by a base keypoint, the surface or the
    # standoffs; otherwise it is the fit's start, and the map does not average it
    guess = {} if spec is None or base_seen else {"unmeasured": (spec.param,)}
    if cfg.support is None or support is None:
        return best, guess
    if open_share < cfg.support.open_share:
        moved = onto_support(tpl.name, best.T_cam_obj, best.params, support, cfg.support)
    elif not base_seen:
        moved = standoff_height(tpl.name, best.T_cam_obj, best.params, pts, support,
                                open_share, cfg.support)
    else:
        moved = None
    if moved is None:
        return best, guess
    T, params, extra = moved
    return replace(best, T_cam_obj=T, params=params), extra



def _refine(tpl, pts, obs, valid, weight, starts, params, order, inliers, cfg: FitConfig,
            prior_mask=None, ray_only=None):
    """Joint fits from ``starts`` (the best ``roll_candidates`` by initial cost), the
    cloud-measured sizes again at the best one's pose: the best JointResult.
    ``prior_mask`` (P,) adds parameters tied to their start (cloud-only extents);
    ``ray_only`` (k,) marks the keypoints that are rays (``_with_rays``)."""
    only = ray_only if ray_only is not None and ray_only.any() else None
    results = []
    from_cloud = cloud_param_mask(tpl.name)
    if prior_mask is not None:
        from_cloud = from_cloud | prior_mask
    # the joint fit's point subset, drawn once (refine_joint and robust_cost draw the
    # same subset from it again: a no-op); size_from_cloud keeps every point
    sub = subsample(pts, cfg.joint.max_points, cfg.joint.seed)
    scored = starts if len(starts) == 1 else sorted(
        starts, key=lambda s: robust_cost(tpl.name, s[0], s[1], params, sub, cfg.joint))
    first = cfg.joint
    if from_cloud.any() and cfg.cloud_first_max_nfev is not None:
        first = replace(cfg.joint, max_nfev=cfg.cloud_first_max_nfev)
    def at_surface(R, t, p):  # the keypoints moved behind the surface they were lifted on
        if not cfg.surface_keypoints:
            return obs
        lifted = valid if only is None else valid & ~only
        off = surface_depths(tpl.name, R, t, p, order, lifted, lod=cfg.joint.lod)
        off[off > cfg.surface_max_m] = 0.0  # a hidden keypoint, or a ray grazing a silhouette
        norm = np.linalg.norm(obs, axis=1, keepdims=True)
        return obs + off[:, None] * np.divide(obs, norm, out=np.zeros_like(obs), where=norm > 0)

    for R, t in scored[: max(cfg.roll_candidates, 1)]:
        p_start = size_from_cloud(tpl.name, params, (pts - t) @ R)
        results.append(refine_joint(tpl.name, R, t, p_start, sub, at_surface(R, t, p_start),
                                    valid, weight, order=order, kp_inlier=inliers,
                                    prior=p_start, prior_mask=from_cloud, cfg=first,
                                    kp_ray_only=only))
    best = min(results, key=lambda r: r.cost)
    R, t = best.T_cam_obj[:3, :3], best.T_cam_obj[:3, 3]
    p_cloud = size_from_cloud(tpl.name, best.params, (pts - t) @ R)
    if p_cloud != best.params:  # cloud-measured sizes again, at the final pose
        changed = max(abs(p_cloud[n] - best.params[n]) / max(abs(best.params[n]), 1e-3)
                      for n in p_cloud)
        if changed > cfg.refit_above:
            jcfg = cfg.joint if cfg.refit_max_nfev is None else replace(
                cfg.joint, max_nfev=cfg.refit_max_nfev)
            best = refine_joint(tpl.name, R, t, p_cloud, sub, at_surface(R, t, p_cloud), valid,
                                weight, order=order, kp_inlier=inliers, prior=p_cloud,
                                prior_mask=from_cloud, cfg=jcfg, kp_ray_only=only)
        else:
            best = replace(best, params=p_cloud)
    return best



def _turn_by_view(tpl, best: JointResult, extra: dict, pts: np.ndarray, view,
                  cfg: FitConfig) -> tuple[JointResult, dict]:
    """``best`` turned half a turn about its bar when its height is unmeasured and the
    camera sees past it more than past the turned pose (``FitConfig.turn_past_margin``);
    unchanged otherwise, or when the turned pose does not fit the cloud."""
    spec = SUPPORT_PARAM.get(tpl.name)
    if (view is None or spec is None or cfg.turn_past_margin is None
            or spec.param not in extra.get("unmeasured", ())):
        return best, extra
    # pi about the bar's axis: object x through (0, 0, S + the axis offset)
    h = best.params[spec.param] + spec.axis_offset_m
    M = np.diag([1.0, -1.0, -1.0, 1.0])
    M[2, 3] = 2.0 * h
    turned = best.T_cam_obj @ M
    now = view_shares(tpl.name, best.params, best.T_cam_obj, *view, lod=cfg.joint.lod)
    other = view_shares(tpl.name, best.params, turned, *view, lod=cfg.joint.lod)
    if not (now.past - other.past > cfg.turn_past_margin):  # NaN: no depth to tell
        return best, extra
    flipped = measured_result(tpl, turned, best.params, pts, cfg)
    if flipped.median_abs_sdf_m > cfg.max_median_m:
        return best, extra
    return flipped, {**extra, "turned_by_view": round(now.past - other.past, 3)}



def _alternative_ratio(tpl, R: np.ndarray, brief, costs: np.ndarray, min_deg: float) -> float:
    """The lowest score among the ``brief`` fits more than ``min_deg`` from rotation
    ``R`` (the best's; up to the class's symmetries), over the lowest of all; inf when
    none is that far."""
    far = [c for r, c in zip(brief, costs, strict=True)
           if rotation_error_deg(r.T_cam_obj[:3, :3], R, tpl.symmetries) > min_deg]
    return float(min(far) / max(costs.min(), 1e-12)) if far else float("inf")



def _near_pose(tpl, A: np.ndarray, B: np.ndarray, deg: float = 5.0, m: float = 0.02) -> bool:
    """Poses A and B (4, 4) within ``deg`` (under the class's symmetries) and ``m``."""
    return (float(np.linalg.norm(A[:3, 3] - B[:3, 3])) <= m
            and rotation_error_deg(A[:3, :3], B[:3, :3], tpl.symmetries) <= deg)



def _near_share(tpl, best: JointResult, pts: np.ndarray, near_m: float) -> float:
    """The share of ``pts`` (camera frame) within ``near_m`` of ``best``'s lod-0 shape."""
    x = np.array([best.params[k] for k in tpl.param_names], np.float64)
    q = (pts - best.T_cam_obj[:3, 3]) @ best.T_cam_obj[:3, :3]
    return float(np.mean(np.abs(parametric_sdf(tpl.name, 0).sdf(x, q)) <= near_m))


def _cloud_only(tpl, det, pts, obs, valid, weight, T_world_cam, cfg: FitConfig, index: int,
                n: int, with_rays, support=None, open_share: float = 0.0,
                depth_share: float = 1.0, view=None, lifted=None,
                refined=None) -> ObjectEstimate | Skip:
    """Fewer than 3 keypoints with depth: PCA hypotheses from the cloud (``fit.cloud``),
    each refined briefly (the 0-2 keypoints as constraints), the best refined fully,
    then stood on its mounting surface as a keypoint fit is (``_on_support``).
    ``depth_share``: the share of the refined mask's pixels the cloud holds; ``view``:
    (depth (H, W), K, dist) of the frame, or None; ``lifted``, ``refined``: for a rim
    class (``FitConfig.rim``) with too little depth, placed from its rim instead."""
    few = f"too few keypoints with depth ({n} < 3)"
    if not (cfg.cloud_only is True or (cfg.cloud_only and tpl.name in cfg.cloud_only)):
        return Skip(few, index)
    obs_r, valid_r, weight_r, only = with_rays
    seen = n + int(only.sum())
    need = cfg.cloud_min_seen - any(sym.kind == "continuous" for sym in tpl.symmetries)
    max_see = dict(cfg.cloud_max_see_through).get(tpl.name)
    if view is not None and max_see is not None and tpl.name in cfg.cloud_no_keypoint:
        need = 0
    fewer = dict(cfg.cloud_fewer_seen).get(tpl.name, ())
    names = np.asarray(tpl.keypoint_names)[valid_r]
    decide = seen < need and len(names) > 0 and all(k in fewer for k in names)
    if decide:
        need -= 1
    shell_turn = dict(cfg.cloud_shell).get(tpl.name)
    shell = ""  # the skip's reason, where the fit goes on to place a shell
    if seen < need:
        shell = f"{few}, {seen} seen in all (the cloud-only fit needs {need})"
        if shell_turn is None:
            return Skip(shell, index)
        decide = False
    min_share = dict(cfg.cloud_min_depth_share).get(tpl.name, 0.0)
    if depth_share < min_share and view is not None and tpl.name in cfg.rim.classes:
        return rim_estimate(tpl, det, lifted, refined, pts, obs, valid, only, view, T_world_cam,
                            cfg, index, n, f"{few}, depth on {100 * depth_share:.0f} % of the mask")
    if depth_share < min_share:
        return Skip(f"{few}, and depth on {100 * depth_share:.0f} % of the mask (the "
                    f"cloud-only fit of {tpl.name} needs {100 * min_share:.0f} %)", index)
    params, by_keypoints = tpl.default_params(), np.zeros(len(tpl.param_names), bool)
    if n >= 2:
        params, by_keypoints = size_from_keypoints(tpl.name, obs, valid, weight, cfg=cfg.size)
    sub = subsample(pts, cfg.joint.max_points, cfg.joint.seed)
    # the starts are scored, and the brief fits chosen, on more points than a fit uses:
    # with 0-1 keypoints the hypotheses are close, and 200 points decide by chance
    score = replace(cfg.joint, max_points=cfg.cloud_score_points)
    scored = subsample(pts, score.max_points, score.seed)  # drawn once for every score
    starts = cloud_hypotheses(tpl.name, params, pts, obs_r, valid_r, score,
                              keep=max(cfg.cloud_starts, 1), kp_ray_only=only,
                              score_points=scored)
    if cfg.cloud_tilt_deg > 0 and any(s.kind == "continuous" for s in tpl.symmetries):
        starts += tilted_starts(tpl.name, params, starts[0][0], pts.mean(axis=0),
                                cfg.cloud_tilt_deg)
    quick = replace(cfg.joint, max_nfev=cfg.cloud_start_max_nfev,
                    coarse_sdf_scales_m=cfg.cloud_coarse_scales_m)
    from_cloud = cloud_param_mask(tpl.name)
    brief = []
    for R, t in starts:
        p0 = size_from_cloud(tpl.name, params, (pts - t) @ R)
        brief.append(refine_joint(tpl.name, R, t, p0, sub, obs_r, valid_r, weight_r,
                                  kp_inlier=valid_r, prior=p0, prior_mask=from_cloud, cfg=quick,
                                  kp_ray_only=only))
    costs = np.array([hypothesis_cost(
        tpl.name, r.T_cam_obj[:3, :3], r.T_cam_obj[:3, 3], r.params, scored, obs_r, valid_r,
        score, kp_ray_only=only) for r in brief])
    order = np.argsort(costs, kind="stable")
    if decide:
        R = brief[order[0]].T_cam_obj[:3, :3]
        ratio = _alternative_ratio(tpl, R, brief, costs, cfg.cloud_alternative_deg)
        if ratio < cfg.cloud_decisive_ratio:
            shell = (f"{few}, {seen} seen: the cloud does not decide between two poses "
                     f"(score ratio under {cfg.cloud_decisive_ratio})")
            if shell_turn is None:
                return Skip(shell, index)
        order = order[:1]  # decided for the best brief fit: no other is tried
    # the best brief fit, refined fully; when the fit explains the cloud with faces
    # turned away from the camera, or lies where the camera sees past it, it is wrong,
    # and the next best is refined instead
    max_back = dict(cfg.cloud_max_backfacing).get(tpl.name)
    wrong: list[str] = []
    first_med = 0.0
    refused: list[np.ndarray] = []  # brief poses whose fits were found wrong, and those fits
    for k in [*order, None]:
        if k is None or len(wrong) >= cfg.cloud_max_fits:
            more = f" (and {len(wrong) - 1} other fits)" if len(wrong) > 1 else ""
            refused = f"{few}: the cloud-only fit {wrong[0]}{more}"
            if cfg.rim_after_refused and view is not None and tpl.name in cfg.rim.classes:
                return rim_estimate(tpl, det, lifted, refined, pts, obs, valid, only, view,
                                    T_world_cam, cfg, index, n, refused)
            return Skip(refused, index)
        b = brief[k]
        R = b.T_cam_obj[:3, :3]
        if any(_near_pose(tpl, b.T_cam_obj, T) for T in refused):
            continue  # the same start again: its fit would be refused too
        p_ext, t = extents_from_cloud(tpl.name, b.params, R, b.T_cam_obj[:3, 3], pts)
        best = _refine(tpl, pts, obs_r, valid_r, weight_r, [(R, t)], p_ext, np.arange(len(obs)),
                       valid_r, cfg, prior_mask=extent_mask(tpl.name), ray_only=only)
        med = best.median_abs_sdf_m
        if not best.success or not np.isfinite(med) or med > cfg.max_median_m:
            if not wrong:
                return Skip(f"{few} and the cloud-only fit did not converge (median |sdf| "
                            f"{med:.3f} m, limit {cfg.max_median_m:.3f} m)", index)
            wrong.append("did not converge")
            refused.append(b.T_cam_obj)
            continue
        if wrong and med > cfg.cloud_retry_median_ratio * first_med + 1e-3:
            wrong.append(f"fits the cloud worse than the first (median |sdf| {med:.4f} m "
                         f"against {first_med:.4f})")
            refused.append(b.T_cam_obj)
            continue
        best, extra = _on_support(tpl, best, support, pts, open_share,
                                  _base_seen(tpl, np.arange(len(valid)), valid), cfg)
        best, extra = _turn_by_view(tpl, best, extra, pts, view, cfg)
        why = view_inconsistency(tpl, best, scored, score, max_back, max_see, view,
                                 cfg.cloud_max_hidden if seen == 0 else None)
        if why is None:
            break
        if not wrong:
            first_med = med
        wrong.append(why)
        refused += [b.T_cam_obj, best.T_cam_obj]
    extra = left_at_start(tpl, best, params, by_keypoints, pts, cfg, extra)
    used = [name for name, u in zip(tpl.keypoint_names, valid_r, strict=True) if u]
    depth_used = [name for name, u in zip(tpl.keypoint_names, valid, strict=True) if u]
    est = make_estimate(tpl, det, best, T_world_cam, index, n, False, cloud_only=True,
                        rays_used=int(only.sum()),
                        **unevidenced(tpl, best, pts, used, cfg, extra, view, depth_used))
    if shell:  # the shape is placed, its turn is not: a shell for the map alone
        near = _near_share(tpl, best, scored, cfg.shell_near_m)
        if near < cfg.shell_min_near_share:
            return Skip(f"{shell}, and its shell's shape has {100 * near:.0f} % of the cloud "
                        f"within {1e3 * cfg.shell_near_m:.0f} mm (< "
                        f"{100 * cfg.shell_min_near_share:.0f} %)", index)
        est.extra["undecided"] = shell_turn
        return Skip(f"{shell} (placed as its shell for the map)", index, shell=est)
    return est

