"""A size that nothing measured is named unmeasured, with the face seen, not passed off as
measured: an ORU box seen on its handle face alone (``fit.evidence.left_at_start``)."""

from __future__ import annotations

import numpy as np
import pytest
import scenes as S
from scipy.spatial.transform import Rotation

from orbitsight.fit import FitConfig, Skip, fit_object
from orbitsight.refine import lift_keypoints, refine_mask

TOP = ("c001", "c101", "c011", "c111", "handle")


def _fit_box(H: float, tilt_deg: float, keep=TOP):
    """The fit of a 0.5 x 0.3 x H box 1.5 m away, its handle face towards the camera
    turned ``tilt_deg`` about its x axis, given the keypoints ``keep`` (exact, clean mask)
    and the exact depth; with the truth's T_cam_obj."""
    params = {"L": 0.5, "W": 0.3, "H": H}
    T = np.eye(4)
    T[:3, :3] = (np.diag([1.0, -1.0, -1.0])
                 @ Rotation.from_euler("zx", [20.0, tilt_deg], degrees=True).as_matrix())
    T[:3, 3] = (0.05, 0.0, 1.5)
    fr = S.render("oru_box", params, T)
    det = S.detection_seeing(fr, keep)
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth)
    est = fit_object(det, lifted, refine_mask(det, depth, lifted), np.eye(4), FitConfig(),
                     depth=depth, K=S.RIG.K_left, dist=S.RIG.dist_left)
    assert not isinstance(est, Skip), est.reason
    return est, T


def test_a_box_seen_on_its_handle_face_alone_names_its_height_unmeasured():
    est, T = _fit_box(H=0.18, tilt_deg=0.0)
    assert est.params["H"] == pytest.approx(0.25, abs=1e-6)  # the catalog's middle
    assert "H" in est.extra["unmeasured"]
    assert not {"L", "W"} & set(est.extra["unmeasured"])
    assert est.extra["guessed_sides"] == ["-z"]  # the face behind, away from the camera
    assert "open_sides" not in est.extra  # a guess, no lower bound
    # the face seen is where it is: the handle face's centre within 1 cm
    top = lambda T_, H: T_[:3, :3] @ (0.0, 0.0, H / 2) + T_[:3, 3]  # noqa: E731
    assert np.linalg.norm(top(est.T_cam_obj, est.params["H"]) - top(T, 0.18)) < 0.01


def test_a_box_whose_side_face_shows_its_whole_height_measures_it():
    # turned 50 degrees, a long side face shows from the handle face to the bottom
    est, _ = _fit_box(H=0.32, tilt_deg=50.0)
    assert "H" not in est.extra.get("unmeasured", ())
    assert "guessed_sides" not in est.extra
    assert est.params["H"] == pytest.approx(0.32, rel=0.05)


@pytest.mark.parametrize(("cx", "whole"), [(-0.65, False), (-0.55, True)])
def test_a_panel_cut_by_the_border_names_its_length_unmeasured_where_the_cloud_misses_an_edge(
        cx, whole):
    # its hinge side in view; at x = -0.65 m its far edge lies past the image's left
    # border (f3296403d), at -0.55 m it is in view with its far corners
    params = {"L": 0.9, "W": 0.5, "T": 0.03}
    T = np.eye(4)
    T[:3, :3] = (np.diag([-1.0, 1.0, -1.0])
                 @ Rotation.from_euler("y", 40.0, degrees=True).as_matrix())
    T[:3, 3] = (cx, 0.0, 1.4)
    fr = S.render("solar_panel", params, T)
    det = S.detection(fr, np.random.default_rng(0), kp_sigma=0.0, mask_mode="clean",
                      hidden_p=0.9)
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth)
    est = fit_object(det, lifted, refine_mask(det, depth, lifted), np.eye(4), FitConfig(),
                     depth=depth, K=S.RIG.K_left, dist=S.RIG.dist_left)
    assert not isinstance(est, Skip), est.reason
    assert not est.extra.get("outline")  # the keypoint fit, not the outline fit
    if whole:
        assert "L" not in est.extra.get("unmeasured", ())
        assert est.params["L"] == pytest.approx(0.9, rel=0.01)
    else:  # moved off the catalog's middle by the cloud, yet no edge of it seen there
        assert est.params["L"] != pytest.approx(1.1, abs=0.01)
        assert "L" in est.extra["unmeasured"] and est.extra["guessed_sides"] == ["+x"]


def test_a_box_placed_from_its_cloud_names_the_height_it_left_at_its_start():
    # two keypoints with depth, a diagonal of the handle face: the cloud-only fit, which
    # moves H by a few micrometres at most from the catalog's middle
    est, _ = _fit_box(H=0.18, tilt_deg=0.0, keep=("c001", "c111"))
    assert est.extra.get("cloud_only")
    assert est.params["H"] == pytest.approx(0.25, abs=2e-5)
    assert "H" in est.extra["unmeasured"] and est.extra["guessed_sides"] == ["-z"]
