"""What a placement measured and what it only guessed: the parameters nothing measured
(``extra['unmeasured']``), the sides not seen (``extra['open_sides']``, their sizes
lower bounds) and those left at a guess (``extra['guessed_sides']``), which the map reads
when it fuses the frames (``map.fusion``, ``fit.sides``)."""

from __future__ import annotations

import numpy as np

from orbitsight.camera import project
from orbitsight.fit.config import FitConfig
from orbitsight.fit.fastsdf import parametric_sdf
from orbitsight.fit.joint import JointResult, subsample
from orbitsight.fit.plate import on_border
from orbitsight.fit.sides import SIDE_PARAMS, lower_bounds

#: A size within this share of its catalog range from its start was left there by the
#: fit (``left_at_start``), as no measurement lands that close by chance: over the 164
#: map runs' box heights not named unmeasured after the keypoint-fit rule, 86 lay within
#: 1e-6 of the range from the middle (all cloud-only fits), 4 more within 1e-4, 13 more
#: within 1e-3, of about 4 200.
_START_TOL = 1e-4

#: (band m, share) with which ``left_at_start`` tells the face of a guessed size that
#: the refined points reach, for a class not in ``FitConfig.reach``.
_SIDE_REACH = (0.03, 0.02)


def unevidenced(tpl, best: JointResult, pts: np.ndarray, used: list[str], cfg: FitConfig,
                extra: dict, view=None, with_depth: list[str] | None = None) -> dict:
    """``extra`` with ``unmeasured`` naming the parameters of ``FitConfig.part_evidence``
    that nothing measured: their keypoint not among the ``used`` and too few of the
    refined points ``pts`` near where the fit puts it and off the template's z axis, or
    (``view``: depth, K, dist) that place within ``part_border_px`` of the image border
    or outside it; and the ends of ``FitConfig.open_ends`` nothing saw (``open_ends``,
    ``with_depth``: the keypoints used with depth)."""
    names = list(tpl.keypoint_names)
    extra = open_ends(tpl, best, pts, used, cfg, extra, with_depth)
    guessed = []
    for cls, param, kp, radius, least, off_axis in cfg.part_evidence:
        if cls != tpl.name or kp in used:
            continue
        T = best.T_cam_obj
        at = T[:3, :3] @ tpl.keypoints_at(best.params)[names.index(kp)] + T[:3, 3]
        off = np.linalg.norm(((pts - T[:3, 3]) @ T[:3, :3])[:, :2], axis=1) > off_axis
        cut = False
        if view is not None:  # the part runs on out of view: what is seen is a lower bound
            # with and without the lens distortion, which folds points far outside back in
            uv = np.concatenate([project(view[1], d, at[None]) for d in (view[2], np.zeros(5))])
            cut = not (np.all(np.isfinite(uv))
                       and not on_border(uv, view[0].shape, cfg.part_border_px).any())
        if cut or int(((np.linalg.norm(pts - at, axis=1) <= radius) & off).sum()) < least:
            guessed.append(param)
    if not guessed:
        return extra
    return {**extra, "unmeasured": tuple(dict.fromkeys((*extra.get("unmeasured", ()),
                                                        *guessed)))}



def left_at_start(tpl, best: JointResult, start: dict[str, float], by_keypoints: np.ndarray,
                  pts: np.ndarray, cfg: FitConfig, extra: dict) -> dict:
    """``extra`` with ``unmeasured`` naming the parameters that no keypoint distance
    measured (``by_keypoints``, ``size_from_keypoints``) and that the joint fit left at
    their ``start``, the catalog's middle, or (``FitConfig.reach``) near it with their
    two edges not both reached by the refined points ``pts``: nothing measured them.  An
    ORU box seen on its handle face alone keeps its height at the start (its keypoints
    seen all lie on that face, and the face's points fix where the face is, not how deep
    the box is behind it); a solar panel cut by the image border with only its
    hinge-side keypoints seen, its length.  Over the 158 map runs of the thirty-fifth
    session 486 estimates had a box's H, L or W or a panel's L exactly at the middle; at
    the median over their runs the parameter 13-36 % off against 1.5-3.7 % for the same
    runs' other estimates of the class, the centre 20-148 mm against 8-16 mm
    (docs/fitting.md section 12).  Where the points reach one of the faces such a
    parameter spans (``fit.sides.SIDE_PARAMS``) and not the other, ``guessed_sides``
    names the other: the map keeps the face seen in place when it fuses the parameter
    from other frames (``map.fusion``); unlike ``open_sides`` it says nothing of a lower
    bound."""
    names = tpl.param_names
    span = np.array([np.subtract(*tpl.param_ranges[n][::-1]) for n in names])
    off = np.abs([best.params[n] - start[n] for n in names]) / span  # share of the range
    free = {n for n, k in zip(names, by_keypoints, strict=True) if not k}
    if not free:  # the keypoints measured every size (most fits)
        return extra
    left = [n for n, o in zip(names, off, strict=True) if n in free and o <= _START_TOL]
    spec = [(band, share, near) for cls, band, share, near in cfg.reach if cls == tpl.name]
    band, share, near = spec[0] if spec else (*_SIDE_REACH, 0.0)
    T = best.T_cam_obj
    q = (pts - T[:3, 3]) @ T[:3, :3]
    open_axes = {s[1] for s in extra.get("open_sides", ())}
    sides = []
    for axis, name in SIDE_PARAMS.get(tpl.name, {}).items():
        if name not in free or axis in open_axes or not len(q):
            continue
        c, half = q[:, "xyz".index(axis)], 0.5 * best.params[name]
        reached = [np.mean(sign * c > half - band) >= share for sign in (-1.0, 1.0)]
        if spec and off[names.index(name)] <= near and not all(reached) and name not in left:
            left.append(name)
        if name in left and reached[0] != reached[1]:
            sides.append(("+" if reached[0] else "-") + axis)
    if not left:
        return extra
    out = {**extra, "unmeasured": tuple(dict.fromkeys((*extra.get("unmeasured", ()), *left)))}
    if sides:
        out["guessed_sides"] = [*extra.get("guessed_sides", ()), *sides]
    return out



def open_ends(tpl, best: JointResult, pts: np.ndarray, used: list[str], cfg: FitConfig,
              extra: dict, with_depth: list[str] | None = None) -> dict:
    """``extra`` with the ends of ``FitConfig.open_ends`` that nothing saw added to
    ``open_sides``, and the parameter they bound to ``unmeasured``; none where two
    keypoints ``with_depth`` measure that parameter by their distance along z (a tank's
    bottom and a lug)."""
    spec = [(band, share) for cls, band, share in cfg.open_ends if cls == tpl.name]
    if not spec or len(pts) == 0:
        return extra
    band, share = spec[0]
    if with_depth:
        name = SIDE_PARAMS[tpl.name]["z"]
        mid = tpl.default_params()  # mid-range: a step stays inside the catalog's range
        moved = {**mid, name: mid[name] + 0.01}
        slope = (tpl.keypoints_at(moved)[:, 2] - tpl.keypoints_at(mid)[:, 2]) / 0.01
        if np.ptp(slope[np.isin(tpl.keypoint_names, with_depth)]) > 0.1:
            return extra
    T = best.T_cam_obj
    z = (pts - T[:3, 3]) @ T[:3, 2]
    kz = tpl.keypoints_at(best.params)[:, 2]
    used_z = kz[np.isin(tpl.keypoint_names, used)]
    ends = [s for s, sign in (("+z", 1.0), ("-z", -1.0))
            if not np.any(sign * used_z > band) and np.mean(sign * z > band) < share]
    if not ends or len(ends) == 2:  # both: the cloud lies on the middle plane, no cue
        return extra
    sides = tuple(dict.fromkeys((*extra.get("open_sides", ()), *ends)))
    bound = tuple(sorted(lower_bounds(tpl.name, sides)))
    return {**extra, "open_sides": list(sides),
            "unmeasured": tuple(dict.fromkeys((*extra.get("unmeasured", ()), *bound)))}



def measured_result(tpl, T: np.ndarray, params: dict[str, float], pts: np.ndarray,
                    cfg: FitConfig) -> JointResult:
    """A placement measured rather than fitted (``fit.placements``: a plate's outline, a
    bar's line, a dish's rim) as a JointResult, with the signed distances of the refined
    points (the joint fit's subset) to it."""
    x = np.array([params[k] for k in tpl.param_names], np.float64)
    sub = subsample(pts, cfg.joint.max_points, cfg.joint.seed)
    sdf = parametric_sdf(tpl.name, cfg.joint.lod).sdf(x, (sub - T[:3, 3]) @ T[:3, :3])
    return JointResult(T, params, 0.0, float(np.sqrt(np.mean(sdf**2))),
                       float(np.median(np.abs(sdf))), 0, True)

