"""Pose and size of every class on exact-ish data: GT depth, 2 px keypoint noise,
a dilated mask bleeding onto a neighbour, hidden keypoints predicted with p = 0.4."""

from __future__ import annotations

import numpy as np
import pytest
import scenes as S

from orbitsight.fit import FitConfig, Skip, fit_object
from orbitsight.refine import lift_keypoints, refine_mask

ROT_DEG, T_REL, PARAM_REL = 2.0, 0.01, 0.05
"""Targets: rotation error (symmetry-aware), translation error over distance,
relative parameter error."""

T_WORLD_CAM = np.array([[0.0, -1.0, 0.0, 0.5], [1.0, 0.0, 0.0, -0.2], [0.0, 0.0, 1.0, 3.0],
                        [0.0, 0.0, 0.0, 1.0]])

# measured misses, one per (class, seed, parameter): the check stays, the case is xfail
KNOWN = {
    ("solar_panel", 0): "measured: T (thickness, 2-5 cm) off by 15.3 %; pose and L, W within "
                        "target. T is the face-to-hinge offset, seen over a few pixels",
    ("solar_panel", 1): "measured: T off by 24.9 % (14.3 before the keypoint correction behind "
                        "the surface; T = 0.02-0.05 m: 1 px at 1.8 m is 3 mm)",
    ("handrail", 1): "measured: S (standoff height) off by 7.4 % (~5 mm): the feet are hidden",
}


def _fit(cls, seed, cfg: FitConfig | None = None):
    """``fit_object`` on the seed's scene; with ``cfg`` also given the frame's depth and
    camera, as ``orbitsight run`` gives them."""
    fr, params, T = S.scene(cls, seed)
    rng = np.random.default_rng(100 + seed)
    det = S.detection(fr, rng, kp_sigma=2.0, mask_mode="bleed")
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth)
    refined = refine_mask(det, depth, lifted)
    if cfg is None:
        return fr, fit_object(det, lifted, refined, T_WORLD_CAM, index=7)
    return fr, fit_object(det, lifted, refined, T_WORLD_CAM, cfg, index=7, depth=depth,
                          K=S.RIG.K_left, dist=S.RIG.dist_left)


CASES = [pytest.param(c, s, marks=pytest.mark.xfail(reason=KNOWN[(c, s)], strict=True))
         if (c, s) in KNOWN else (c, s) for c in S.CLASSES for s in (0, 1)]


def _check(fr, est, cls):
    assert not isinstance(est, Skip), est.reason
    truth = fr.targets[0]
    rot = S.rotation_error_deg(cls, est.T_cam_obj[:3, :3], truth.T_cam_obj[:3, :3])
    dist = np.linalg.norm(truth.T_cam_obj[:3, 3])
    t_rel = np.linalg.norm(est.T_cam_obj[:3, 3] - truth.T_cam_obj[:3, 3]) / dist
    p_rel = {k: abs(est.params[k] - v) / v for k, v in truth.params.items()}
    assert est.detection == 7
    np.testing.assert_allclose(est.T_world_obj, T_WORLD_CAM @ est.T_cam_obj)
    assert rot < ROT_DEG, f"rotation error {rot:.2f} deg"
    assert t_rel < T_REL, f"translation error {100 * t_rel:.2f} % of {dist:.2f} m"
    worst = max(p_rel, key=p_rel.get)
    assert p_rel[worst] < PARAM_REL, f"{worst} off by {100 * p_rel[worst]:.1f} %"


@pytest.mark.parametrize(("cls", "seed"), CASES)
def test_pose_and_size(cls, seed):
    fr, est = _fit(cls, seed)
    _check(fr, est, cls)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_panels_thickness_with_sensor_depth_comes_from_its_edge_faces(seed):
    """The two panel cases ``test_pose_and_size`` misses on T, with the frame's depth and
    the sensor configuration (``FitConfig.plate_thickness_sensor``): T measured from the
    edge faces (``fit.plate.measure_thickness``), every target met."""
    fr, est = _fit("solar_panel", seed, FitConfig().for_depth("sensor"))
    assert not est.extra.get("outline")  # the keypoint fit, its T measured after it
    assert "T" not in est.extra.get("unmeasured", ())
    _check(fr, est, "solar_panel")
    # with stereo's configuration the fit's own T stands, named a guess for the map
    _, est = _fit("solar_panel", seed, FitConfig().for_depth("stereo"))
    assert "T" in est.extra["unmeasured"]


@pytest.mark.parametrize("cls", ["oru_box", "fuel_tank", "grapple_fixture", "antenna_dish"])
def test_pose_and_size_with_stereo_noise_and_holes(cls):
    """Depth noise sigma = 0.002 Z^2 (6.5 mm at 1.8 m) and 5 % holes: same targets."""
    fr, params, T = S.scene(cls, 0)
    rng = np.random.default_rng(100)
    det = S.detection(fr, rng, kp_sigma=2.0, mask_mode="bleed")
    depth = S.depth_frame(fr.depth_left, rng, noise=0.002, holes=0.05)
    lifted = lift_keypoints(det, depth)
    est = fit_object(det, lifted, refine_mask(det, depth, lifted), T_WORLD_CAM)
    assert not isinstance(est, Skip), est.reason
    truth = fr.targets[0]
    rot = S.rotation_error_deg(cls, est.T_cam_obj[:3, :3], truth.T_cam_obj[:3, :3])
    t_rel = np.linalg.norm(est.T_cam_obj[:3, 3] - truth.T_cam_obj[:3, 3]) / np.linalg.norm(
        truth.T_cam_obj[:3, 3])
    p_rel = max(abs(est.params[k] - v) / v for k, v in truth.params.items())
    assert rot < ROT_DEG and t_rel < T_REL and p_rel < PARAM_REL, (rot, t_rel, p_rel)
