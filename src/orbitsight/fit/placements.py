"""Placements measured rather than fitted from keypoints: a plate from its outline
(``fit.plate``), a bar from its line (``fit.bar``), a dish from its rim (``fit.rim``),
each checked against the cloud and turned into an ``ObjectEstimate`` or a ``Skip``; and
the helpers every placement shares (the estimate itself, the checks against the view)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from orbitsight.fit.bar import along_line, foot_turn, measure_bar, place_bar
from orbitsight.fit.config import FitConfig, Skip
from orbitsight.fit.evidence import measured_result
from orbitsight.fit.joint import JointConfig, JointResult
from orbitsight.fit.plate import (
    face_from_colour,
    measure_outline,
    measure_thickness,
    place_plate,
    plane_crossings,
    without_edge_faces,
    without_hinge_reach,
)
from orbitsight.fit.rim import measure_rim, place_rim
from orbitsight.fit.support import SUPPORT_PARAM, onto_support
from orbitsight.fit.visibility import backfacing_share, view_shares
from orbitsight.structures import ObjectEstimate


def own_mask(refined, det) -> np.ndarray:
    """The object's (H, W) bool mask for the outline, thickness, bar and rim fits: the
    min-cut's, or the detector's where the cut kept nothing (or did not run)."""
    mask = np.asarray(refined.mask, bool) if refined is not None else np.zeros(0, bool)
    return mask if mask.any() else np.asarray(det.mask, bool)



def plate_estimate(tpl, det, lifted, refined, pts, view, image, T_world_cam, cfg: FitConfig,
                   index: int, n: int) -> ObjectEstimate | Skip:
    """Fewer than 3 keypoints with depth on a plate (``fit.plate``): its plane from the
    cloud, its sides from the outline, its frame from the keypoints seen in 2-D and
    the colour of its face."""
    few = f"too few keypoints with depth ({n} < 3)"
    depth, K, dist = view
    mask = own_mask(refined, det)
    outline = measure_outline(mask, pts, K, dist, depth, cfg.plate)
    if isinstance(outline, str):
        return Skip(f"{few}, and the outline fit: {outline}", index)
    rays = lifted.rays if lifted.rays is not None else np.full((len(lifted.valid), 3), np.nan)
    seen = np.all(np.isfinite(rays), axis=1)
    if lifted.presence is not None:
        seen &= np.asarray(lifted.presence) > 0
    kp = plane_crossings(np.where(seen[:, None], rays, np.nan), outline.origin, outline.normal)
    placed = place_plate(tpl.name, outline, kp, face_from_colour(image, mask, cfg.plate),
                         cfg.plate)
    if isinstance(placed, str):
        return Skip(f"{few}, and the outline fit: {placed}", index)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = placed.R, placed.t
    T, params, measured = plate_thickness(tpl, T, placed.params, outline.normal, mask, view, cfg)
    unmeasured = placed.unmeasured if measured else (*placed.unmeasured, "T")
    if cfg.plate.edge_faces:  # the outline runs past the face where an edge face shows
        T[:3, 3], params = without_edge_faces(tpl.name, T[:3, :3], T[:3, 3], params,
                                              placed.open_sides, outline.normal)
    if cfg.plate.hinge_reach:  # and past the hinge by what the view makes of it
        T[:3, 3], params = without_hinge_reach(tpl.name, T[:3, :3], T[:3, 3], params,
                                               placed.open_sides, outline.normal)
    best = measured_result(tpl, T, params, pts, cfg)
    if best.median_abs_sdf_m > cfg.max_median_m:
        return Skip(f"{few}, and the outline fit {off_cloud(best, cfg)}", index)
    est = make_estimate(tpl, det, best, T_world_cam, index, n, False, outline=True,
                        rays_used=int(seen.sum()), open_sides=list(placed.open_sides),
                        unmeasured=unmeasured, face=placed.face)
    if placed.undecided:
        est.extra["undecided"] = placed.undecided
        nor = ", nor its sizes which side is its length" if "axis" in placed.undecided else ""
        return Skip(f"{few}, and the outline fit: no keypoint seen: its outline does not "
                    f"tell the hinge side{nor} (placed as its shell for the map)", index,
                    shell=est)
    return est



def plate_thickness(tpl, T: np.ndarray, params: dict[str, float], toward: np.ndarray,
                    mask: np.ndarray, view, cfg: FitConfig) -> tuple[np.ndarray, dict, bool]:
    """(T_cam_obj, params, measured): a plate's thickness T measured from its edge faces
    (``fit.plate.measure_thickness``, where ``PlateConfig.thickness`` is on), the face
    seen (normal ``toward`` the camera) kept where it is; as given where not measured."""
    if not cfg.plate.thickness or "T" not in params or view is None:
        return T, params, False
    depth, K, dist = view
    th = measure_thickness(tpl.name, T[:3, :3], T[:3, 3], params, toward, mask, depth, K,
                           dist, cfg.plate)
    if th is None:
        return T, params, False
    T = T.copy()
    T[:3, 3] = T[:3, 3] + 0.5 * (params["T"] - th) * np.asarray(toward, np.float64)
    return T, {**params, "T": th}, True



def fitted_thickness(tpl, best: JointResult, extra: dict, refined, det, pts: np.ndarray,
                     view, cfg: FitConfig) -> tuple[JointResult, dict]:
    """(``best``, ``extra``) for a plate's keypoint fit: its thickness measured from the
    edge faces (``plate_thickness``) where they measure it, else the fit's T named in
    ``extra['unmeasured']``.  The keypoints, all on the cell face or the hinge's axis,
    hardly fix T (f2895902d's fits of a 28-mm panel: 21-45 mm; with stereo a median
    16 % off, against 24 % for the catalog's middle, and a third of them over 35 %)."""
    T = best.T_cam_obj
    z = T[:3, 2]
    toward = z if z @ T[:3, 3] < 0 else -z
    mask = own_mask(refined, det)
    T, params, measured = plate_thickness(tpl, T, best.params, toward, mask, view, cfg)
    if not measured:
        return best, {**extra, "unmeasured": (*extra.get("unmeasured", ()), "T")}
    m = measured_result(tpl, T, params, pts, cfg)
    return replace(best, T_cam_obj=T, params=params, rms_sdf_m=m.rms_sdf_m,
                   median_abs_sdf_m=m.median_abs_sdf_m), extra



def bar_estimate(tpl, det, lifted, refined, pts, obs, valid, rays, view, T_world_cam,
                 cfg: FitConfig, index: int, n: int, support,
                 open_share: float) -> ObjectEstimate | Skip:
    """Fewer keypoints seen on a handrail than a cloud-only fit needs (``fit.bar``): its
    bar from the cloud, its ends from the outline, its end or centre from the keypoints
    with depth (``obs``, ``valid``) or seen as rays (``rays``: ``_with_rays``), the turn
    about the bar and its height from the mounting surface."""
    few = f"too few keypoints with depth ({n} < 3)"
    depth, K, dist = view
    mask = own_mask(refined, det)
    open_space = cfg.support is not None and open_share >= cfg.support.open_share
    bar = measure_bar(tpl.name, mask, pts, K, dist, depth, cfg.bar, own_mask=det.mask,
                      mounted=not open_space)
    if isinstance(bar, str):
        return Skip(f"{few}, and the bar fit: {bar}", index)
    kp_s = np.full(len(valid), np.nan)
    kp_s[valid] = (obs[valid] - bar.point) @ bar.axis
    if rays.any():
        ray = np.asarray(lifted.rays, np.float64)[rays]
        ray = ray / np.linalg.norm(ray, axis=1, keepdims=True)
        kp_s[rays] = along_line(ray, bar.point, bar.axis)[0]
    placed = place_bar(tpl.name, bar, kp_s, cfg.bar)
    if isinstance(placed, str):
        return Skip(f"{few}, and the bar fit: {placed}", index)
    if cfg.support is None or support is None:
        return Skip(f"{few}, and the bar fit: no surface around it was given", index)
    spec = SUPPORT_PARAM[tpl.name]
    params = {**tpl.default_params(), **placed.params}

    def frame(z):
        z = z - (z @ placed.x) * placed.x
        z /= np.linalg.norm(z)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([placed.x, np.cross(z, placed.x), z])
        T[:3, 3] = placed.centre - (params[spec.param] + spec.axis_offset_m) * z
        return T

    # turned, and its height measured, by the surface it is mounted on, else by a foot
    moved = None if open_space else onto_support(tpl.name, frame(bar.toward), params,
                                                 support, cfg.support)
    if moved is not None:
        T, params, extra = moved
    else:
        feet = valid & np.isin(tpl.keypoint_names, spec.base_keypoints)
        turned = foot_turn(tpl.name, obs[feet], bar)
        if turned is None:
            where = "in open space" if open_space else "its mounting surface is not found"
            return Skip(f"{few}, and the bar fit: {where}, and no foot seen with depth "
                        "turns it", index)
        z, params[spec.param] = turned
        T, extra = frame(z), {"foot_height": True}
    best = measured_result(tpl, T, params, pts, cfg)
    if best.median_abs_sdf_m > cfg.max_median_m:
        return Skip(f"{few}, and the bar fit {off_cloud(best, cfg)}", index)
    return make_estimate(tpl, det, best, T_world_cam, index, n, False, outline=True,
                         rays_used=int(rays.sum()), open_sides=list(placed.open_sides),
                         unmeasured=placed.unmeasured, **extra)



def rim_estimate(tpl, det, lifted, refined, pts, obs, valid, rays, view, T_world_cam,
                 cfg: FitConfig, index: int, n: int, few: str) -> ObjectEstimate | Skip:
    """A dish with too little depth on its face for a cloud-only fit (``fit.rim``): its
    boresight and centre from its rim's ellipse, D from the depth there is, F from its
    feed keypoint (``rays``: the keypoints seen in 2-D only, ``_with_rays``)."""
    depth, K, dist = view
    mask = own_mask(refined, det)
    rim = measure_rim(mask, pts, K, dist, depth, cfg.rim)
    if isinstance(rim, str):
        return Skip(f"{few}, and the rim fit: {rim}", index)
    ray = np.full((len(valid), 3), np.nan)
    if rays.any():
        ray[rays] = np.asarray(lifted.rays, np.float64)[rays]
        ray[rays] /= np.linalg.norm(ray[rays], axis=1, keepdims=True)
    placed = place_rim(tpl.name, rim, pts, obs, valid, ray, rays, cfg.rim, lod=cfg.joint.lod,
                       view=view)
    if isinstance(placed, str):
        return Skip(f"{few}, and the rim fit: {placed}", index)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = placed.R, placed.t
    best = measured_result(tpl, T, placed.params, pts, cfg)
    if best.median_abs_sdf_m > cfg.max_median_m:
        return Skip(f"{few}, and the rim fit {off_cloud(best, cfg)}", index)
    why = view_inconsistency(tpl, best, pts, cfg.joint, None,
                             dict(cfg.cloud_max_see_through).get(tpl.name), view)
    if why is not None:
        return Skip(f"{few}, and the rim fit {why}", index)
    return make_estimate(tpl, det, best, T_world_cam, index, n, False, rim=True,
                         rays_used=int(rays.sum()), unmeasured=placed.unmeasured,
                         rim_margin_m=placed.margin, rim_view_margin_m=placed.view_margin,
                         rim_coverage=rim.coverage)



def off_cloud(best: JointResult, cfg: FitConfig) -> str:
    return (f"does not fit the cloud (median |sdf| {best.median_abs_sdf_m:.3f} m, "
            f"limit {cfg.max_median_m:.3f} m)")



def make_estimate(tpl, det, best, T_world_cam, index, used, axis_only, **extra) -> ObjectEstimate:
    med = best.median_abs_sdf_m
    T_cam_obj = best.T_cam_obj
    T_world_obj = np.asarray(T_world_cam, np.float64) @ T_cam_obj
    return ObjectEstimate(
        class_name=tpl.name, category_id=int(tpl.category_id), score=float(det.score),
        params=best.params, T_cam_obj=T_cam_obj, T_world_obj=T_world_obj, detection=index,
        residual_m=best.rms_sdf_m,
        extra={"keypoints_used": used, "nfev": best.nfev,
               "median_abs_sdf_m": med,
               "axis_only": axis_only, **extra},
    )



def view_inconsistency(tpl, fit: JointResult, pts: np.ndarray, joint: JointConfig,
                       max_back: float | None, max_see: float | None, view,
                       max_hidden: float | None = None) -> str | None:
    """Why the fit cannot be what the camera sees, or None: it explains more than
    ``max_back`` of ``pts`` with faces turned away from the camera, the camera sees past
    more than ``max_see`` of its camera-facing surface (``view``: depth, K, dist), or
    more than ``max_hidden`` of that surface is hidden behind something nearer."""
    T, params = fit.T_cam_obj, fit.params
    if max_back is not None:
        back = backfacing_share(tpl.name, T[:3, :3], T[:3, 3], params, pts, joint)
        if np.isfinite(back) and back > max_back:
            return (f"shows the camera its back faces ({100 * back:.0f} % of the points, "
                    f"limit {100 * max_back:.0f} %)")
    if max_see is not None and view is not None:
        shares = view_shares(tpl.name, params, T, *view, lod=joint.lod)
        if np.isfinite(shares.past) and shares.past > max_see:
            return (f"lies where the camera sees past it ({100 * shares.past:.0f} % of its "
                    f"visible surface, limit {100 * max_see:.0f} %)")
        if max_hidden is not None and not shares.hidden <= max_hidden:
            return (f"is hidden behind something nearer on {100 * shares.hidden:.0f} % of its "
                    f"visible surface (with no keypoint seen the limit is "
                    f"{100 * max_hidden:.0f} %)")
    return None

