"""A solar panel with fewer than 3 keypoints with depth: its plane and outline
(``fit.plate``), and how the map fuses the sides it leaves open."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scenes as S
from scipy.spatial.transform import Rotation

from orbitsight.errors import OrbitsightError
from orbitsight.fit import FitConfig, Skip, fit_object
from orbitsight.fit.plate import Outline, face_from_colour, place_plate
from orbitsight.fit.sides import keep_seen_sides
from orbitsight.map.fusion import FusionConfig, Observation, Track
from orbitsight.refine import lift_keypoints, refine_mask
from orbitsight.structures import Detection, ObjectEstimate

EYE = np.eye(4)
PARAMS = {"L": 1.2, "W": 0.7, "T": 0.03}
NAMES = ("f00", "f10", "f01", "f11", "hinge_a", "hinge_b")


def _pose(shift=(0.0, 0.0), tilt_deg=30.0, spin_deg=20.0, flip=False) -> np.ndarray:
    """T_cam_obj of a panel 2.2 m ahead, its cell face turned to the camera (its back
    with ``flip``), tilted about the camera's x and spun about its own z."""
    T = np.eye(4)
    face = np.diag([1.0, -1.0, -1.0]) if not flip else np.eye(3)
    T[:3, :3] = (Rotation.from_euler("x", tilt_deg, degrees=True).as_matrix() @ face
                 @ Rotation.from_euler("z", spin_deg, degrees=True).as_matrix())
    T[:3, 3] = (shift[0], shift[1], 2.2)
    return T


def _fit(T: np.ndarray, keep: tuple[str, ...], *, colour: bool = True, params=PARAMS,
         cfg: FitConfig | None = None, mask_mode: str = "clean", mask_px: int = 3):
    """fit_object on the rendered panel seen with only the keypoints ``keep`` (the first
    with depth, the others as rays), exact depth, a clean mask (or ``mask_mode``'s)."""
    fr = S.render("solar_panel", params, T)
    det = S.detection_seeing(fr, keep)
    det = replace(det, mask=S.degrade_mask(det.mask, mask_mode, px=mask_px))
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth)
    valid = lifted.valid & np.isin(np.arange(6), [NAMES.index(keep[0])])  # one with depth
    lifted = type(lifted)(np.where(valid[:, None], lifted.points_cam, np.nan), valid,
                          np.where(valid, lifted.weight, 0.0), lifted.rays, lifted.presence)
    refined = refine_mask(det, depth, lifted)
    return fit_object(det, lifted, refined, EYE, cfg or FitConfig(), depth=depth, K=S.RIG.K_left,
                      dist=S.RIG.dist_left, image=fr.left_rgb if colour else None)


def _errors(est: ObjectEstimate, T: np.ndarray) -> tuple[float, float]:
    rot = S.rotation_error_deg("solar_panel", est.T_cam_obj[:3, :3], T[:3, :3])
    return rot, float(np.linalg.norm(est.T_cam_obj[:3, 3] - T[:3, 3]))


def test_the_colour_of_the_face_seen_tells_the_cell_face_from_the_back():
    for flip, face in ((False, "cell"), (True, "back")):
        fr = S.render("solar_panel", PARAMS, _pose(flip=flip))
        assert face_from_colour(fr.left_rgb, fr.instances_left == 1) == face
    assert face_from_colour(None, np.ones((4, 4), bool)) is None
    grey = np.full((4, 4), 90, np.uint8)
    assert face_from_colour(grey, np.ones((4, 4), bool)) is None
    with pytest.raises(OrbitsightError, match="the mask"):
        face_from_colour(np.zeros((4, 5, 3), np.uint8), np.ones((4, 4), bool))


def test_a_panel_seen_whole_with_one_corner_is_placed_and_measured():
    T = _pose()
    est = _fit(T, ("f11",))
    assert not isinstance(est, Skip), est
    assert est.extra["outline"] and est.extra["open_sides"] == []
    assert est.extra["face"] == "cell" and est.extra["keypoints_used"] == 1
    rot, trans = _errors(est, T)
    assert rot < 1.5 and trans < 0.02, (rot, trans)
    assert abs(est.params["L"] - PARAMS["L"]) < 0.03 and abs(est.params["W"] - PARAMS["W"]) < 0.03


@pytest.mark.parametrize("thick, flip, mask_mode", [(0.022, False, "clean"),
                                                    (0.045, False, "erode"),
                                                    (0.03, True, "dilate")])
def test_with_sensor_depth_an_outline_fit_measures_the_thickness_from_the_edge_faces(
        thick, flip, mask_mode):
    T = _pose(flip=flip)
    params = {**PARAMS, "T": thick}
    est = _fit(T, ("f11",) if not flip else ("f10",), params=params,
               cfg=FitConfig().for_depth("sensor"), mask_mode=mask_mode)
    assert not isinstance(est, Skip), est
    assert est.extra["outline"]
    assert abs(est.params["T"] - thick) < 0.002, est.params
    assert "T" not in est.extra.get("unmeasured", ())
    rot, trans = _errors(est, T)
    assert rot < 1.5 and trans < 0.02, (rot, trans)


@pytest.mark.parametrize("thick, tilt", [(0.02, 30.0), (0.05, 50.0)])
def test_an_edge_face_the_camera_sees_is_not_taken_for_part_of_the_face(thick, tilt):
    """Where the camera sees a side's edge face, the outline there is the edge face's far
    edge: carried onto the face's plane it lies past the face (here W came out 6.5 and
    39.5 mm long); ``without_edge_faces`` moves the side back."""
    T = _pose(tilt_deg=tilt)
    params = {**PARAMS, "T": thick}
    cfg = FitConfig().for_depth("sensor")
    est = _fit(T, ("f11",), params=params, cfg=cfg)
    assert not isinstance(est, Skip), est
    assert est.extra["open_sides"] == [] and est.params["T"] == pytest.approx(thick, abs=0.002)
    assert abs(est.params["W"] - params["W"]) < 0.003, est.params
    off = _fit(T, ("f11",), params=params,
               cfg=replace(cfg, plate=replace(cfg.plate, edge_faces=False)))
    assert off.params["W"] - params["W"] > 0.006, off.params  # the outline's overshoot
    assert _errors(est, T)[1] < _errors(off, T)[1]


@pytest.mark.parametrize("tilt, spin", [(30.0, 20.0), (50.0, 160.0)])
def test_the_hinge_side_is_where_the_hinges_silhouette_puts_it(tilt, spin):
    """The outline's -x side is the hinge's silhouette: seen at an angle, the ray grazing
    the hinge meets the face's plane nearer than the hinge's 4-cm reach face-on (a 50-mm
    panel came out 11 and 15 mm short); ``without_hinge_reach`` puts the side there."""
    T = _pose(tilt_deg=tilt, spin_deg=spin)
    params = {**PARAMS, "T": 0.05}
    cfg = FitConfig().for_depth("sensor")
    est = _fit(T, ("f11",), params=params, cfg=cfg)
    assert not isinstance(est, Skip), est
    assert est.extra["open_sides"] == []
    assert abs(est.params["L"] - params["L"]) < 0.002, est.params
    off = _fit(T, ("f11",), params=params,
               cfg=replace(cfg, plate=replace(cfg.plate, hinge_reach=False)))
    assert params["L"] - off.params["L"] > 0.008, off.params
    assert _errors(est, T)[1] < 0.002 < _errors(off, T)[1]


def test_with_stereo_depth_the_thickness_is_the_catalogs_middle_and_named_unmeasured():
    est = _fit(_pose(), ("f11",), params={**PARAMS, "T": 0.022},
               cfg=FitConfig().for_depth("stereo"))
    assert not isinstance(est, Skip), est
    assert est.params["T"] == pytest.approx(0.035) and "T" in est.extra["unmeasured"]


def test_a_panel_seen_from_behind_is_turned_by_its_colour():
    T = _pose(flip=True)
    est = _fit(T, ("f00",))
    assert not isinstance(est, Skip), est
    assert est.extra["face"] == "back"
    rot, trans = _errors(est, T)
    assert rot < 1.5 and trans < 0.03, (rot, trans)


def test_without_its_colour_one_corner_decides_the_hinge_side_only_by_the_sizes():
    """Seen with one corner, the two frames that put it there swap L and W and turn the
    cell face over.  A 1.2 x 0.7 m panel cannot be 0.7 long and 1.2 wide (W <= 1.0), so
    its sides decide; a 0.8 x 0.7 m one can, and is skipped."""
    T = _pose()
    est = _fit(T, ("f11",), colour=False)
    assert not isinstance(est, Skip), est
    assert _errors(est, T)[0] < 1.5
    est = _fit(T, ("f11",), colour=False, params={"L": 0.8, "W": 0.7, "T": 0.03})
    assert isinstance(est, Skip) and "do not decide the hinge side" in est.reason


def test_two_corners_of_one_side_decide_it_without_the_colour():
    T = _pose()
    est = _fit(T, ("f10", "f11"), colour=False)
    assert not isinstance(est, Skip), est
    rot, trans = _errors(est, T)
    assert rot < 1.5 and trans < 0.02, (rot, trans)


def test_a_panel_cut_by_the_border_leaves_its_side_open_and_its_length_a_lower_bound():
    T = _pose(shift=(-0.9, 0.0), spin_deg=0.0)  # its -x end out of view on the left
    est = _fit(T, ("f11",))
    assert not isinstance(est, Skip), est
    assert est.extra["open_sides"] == ["-x"] and "L" in est.extra["unmeasured"]
    assert est.params["L"] < PARAMS["L"] - 0.1
    assert abs(est.params["W"] - PARAMS["W"]) < 0.03
    # the side seen is where it is: the +x end within 2 cm
    R, t = est.T_cam_obj[:3, :3], est.T_cam_obj[:3, 3]
    end = t + R[:, 0] * est.params["L"] / 2
    true_end = T[:3, 3] + T[:3, 0] * PARAMS["L"] / 2
    assert np.linalg.norm(end - true_end) < 0.02


def _plane_points(uv: dict[str, tuple[float, float]]) -> np.ndarray:
    """(6, 3) keypoints on the plane z = 2 m (the panel's axes along camera x and y),
    NaN rows for those not in ``uv``."""
    out = np.full((6, 3), np.nan)
    for name, (a, b) in uv.items():
        out[NAMES.index(name)] = (a, b, 2.0)
    return out


def test_a_seen_corner_closes_an_open_side_where_it_is_not_where_the_outline_ends():
    """The outline of a 1.2 x 0.7 m panel whose +y side is open and runs 3 cm past the
    panel (a mask bled over it), its two +y corners seen: the side is where they are.
    Short of a side by less than 6 cm, a corner used to leave the side at the outline."""
    L, W, over = PARAMS["L"], PARAMS["W"], 0.04
    outline = Outline(origin=np.array([0.0, 0.0, 2.0]), normal=np.array([0.0, 0.0, -1.0]),
                      axes=np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]),
                      lo=np.array([-L / 2 - over, -W / 2]),
                      hi=np.array([L / 2, W / 2 + 0.03]),
                      closed=np.array([[True, True], [True, False]]), straight=1.0)
    # the cell face to the camera (-z), so the panel's x, y are the outline's a, b: the
    # +y corners lie at b = W / 2, camera y = -W / 2
    kp = _plane_points({"f01": (-L / 2, -W / 2), "f11": (L / 2, -W / 2)})
    placed = place_plate("solar_panel", outline, kp, "cell")
    assert not isinstance(placed, str), placed
    assert placed.open_sides == () and abs(placed.params["W"] - W) < 1e-6, placed
    assert abs(placed.params["L"] - L) < 1e-6
    assert np.allclose(placed.t[:2], 0.0, atol=1e-6), placed.t
    # the hinge's ends, 2 cm past the -x side, close an open -x side whose outline runs
    # 1 cm past the hinge 2 cm in from them (it used to stay at the outline, L 1.25)
    outline = outline._replace(lo=np.array([-L / 2 - over - 0.01, -W / 2]),
                               hi=np.array([L / 2, W / 2]),
                               closed=np.array([[False, True], [True, True]]))
    kp = _plane_points({"hinge_a": (-L / 2 - 0.02, 0.4 * W),
                        "hinge_b": (-L / 2 - 0.02, -0.4 * W), "f11": (L / 2, -W / 2)})
    placed = place_plate("solar_panel", outline, kp, "cell")
    assert not isinstance(placed, str), placed
    assert abs(placed.params["L"] - L) < 1e-6, placed.params


def _fit_without_keypoints(params=PARAMS, cfg: FitConfig | None = None):
    fr = S.render("solar_panel", params, _pose())
    det = S.detection(fr, np.random.default_rng(0), kp_sigma=0.0, mask_mode="clean")
    det = Detection(det.category_id, det.class_name, 1.0, det.mask, np.zeros((6, 3)))
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth)
    return fit_object(det, lifted, refine_mask(det, depth, lifted), EYE, cfg or FitConfig(),
                      depth=depth, K=S.RIG.K_left, dist=S.RIG.dist_left, image=fr.left_rgb)


def test_no_keypoint_seen_is_a_stated_skip_with_the_plates_shell():
    """Seen whole with no keypoint, a 1.2 x 0.7 m panel's outline tells which side is its
    length (1.2 m is over the catalog's widest, 1.0) but not where its hinge is: a skip,
    with the placement as a shell whose hinge side is named a guess.  Its frame is right
    up to the half turn about z, its centre and sizes as measured."""
    est = _fit_without_keypoints()
    assert isinstance(est, Skip) and "does not tell the hinge side" in est.reason, est
    shell = est.shell
    assert shell is not None and shell.extra["undecided"] == "hinge side", est
    T = _pose()
    turned = shell.T_cam_obj[:3, :3] @ np.diag([-1.0, -1.0, 1.0])
    rot = min(S.rotation_error_deg("solar_panel", R, T[:3, :3])
              for R in (shell.T_cam_obj[:3, :3], turned))
    assert rot < 1.0, rot
    assert np.linalg.norm(shell.T_cam_obj[:3, 3] - T[:3, 3]) < 0.01, shell.T_cam_obj[:3, 3]
    assert abs(shell.params["L"] - 1.2) < 0.02 and abs(shell.params["W"] - 0.7) < 0.02, \
        shell.params
    # without the shell, the old skip
    off = FitConfig(plate=replace(FitConfig().plate, shell_without_keypoints=False))
    est = _fit_without_keypoints(cfg=off)
    assert isinstance(est, Skip) and est.shell is None, est
    assert est.reason.endswith("no keypoint seen: its outline does not tell the hinge side")


def test_no_keypoint_seen_and_sizes_either_way_can_give_a_shell_with_the_axis_undecided():
    """A 0.8 x 0.7 m panel fits the catalog's sizes with its length along either side:
    with no keypoint its shell puts the length along the longer side seen and names the
    quarter turns undecided too (``shell_either_axis``, off by default: then no shell)."""
    params = {"L": 0.8, "W": 0.7, "T": 0.03}
    on = FitConfig(plate=replace(FitConfig().plate, shell_either_axis=True))
    est = _fit_without_keypoints(params, cfg=on)
    assert isinstance(est, Skip) and "nor its sizes which side is its length" in est.reason
    shell = est.shell
    assert shell is not None and shell.extra["undecided"] == "length axis and hinge side"
    T = _pose()
    Rq = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    turns = [np.linalg.matrix_power(Rq, k) for k in range(4)]
    rot = min(S.rotation_error_deg("solar_panel", shell.T_cam_obj[:3, :3] @ M, T[:3, :3])
              for M in turns)
    assert rot < 1.0, rot
    assert np.linalg.norm(shell.T_cam_obj[:3, 3] - T[:3, 3]) < 0.01, shell.T_cam_obj[:3, 3]
    assert abs(shell.params["L"] - 0.8) < 0.02 and abs(shell.params["W"] - 0.7) < 0.02, \
        shell.params
    est = _fit_without_keypoints(params)  # the default: no shell
    assert isinstance(est, Skip) and est.shell is None, est
    assert "nor its sizes which side is its length" in est.reason, est.reason


def test_a_panel_seen_edge_on_is_skipped():
    est = _fit(_pose(tilt_deg=82.0), ("f11",))
    assert isinstance(est, Skip) and ("edge-on" in est.reason or "outline" in est.reason)


def _obs(frame, L, x, open_sides=()):
    T = np.eye(4)
    T[0, 3] = x
    return Observation(frame, T, {"L": L, "W": 0.7, "T": 0.03}, 1.0, 1.0,
                       frozenset({"L"} if open_sides else ()), frozenset(open_sides))


def test_keep_seen_sides_moves_the_origin_towards_the_open_side():
    old, new = {"L": 0.8, "W": 0.7}, {"L": 1.2, "W": 0.7}
    T = keep_seen_sides("solar_panel", EYE, old, new, ("+x",))
    assert T[0, 3] == pytest.approx(0.2)
    T = keep_seen_sides("solar_panel", EYE, old, new, ("-x", "+x"))
    assert T[0, 3] == 0.0


def test_keep_seen_sides_grow_only_never_shrinks_from_the_open_side():
    old = {"L": 1.2, "W": 0.7}
    T = keep_seen_sides("solar_panel", EYE, old, {"L": 1.0, "W": 0.7}, ("+x",), grow_only=True)
    assert T[0, 3] == 0.0
    T = keep_seen_sides("solar_panel", EYE, old, {"L": 1.4, "W": 0.7}, ("+x",), grow_only=True)
    assert T[0, 3] == pytest.approx(0.1)


def test_the_map_does_not_pull_a_partly_seen_panel_back_onto_a_shorter_fused_length():
    """f1995003d: the frames that measured the panel whole gave L 1.35 (true 1.40), the
    frames that saw its -x end (x = -0.70) saw 1.43 m of it: shrinking those onto 1.35
    from their open side would move their centres 4 cm back."""
    track = Track(1, "solar_panel", 2)
    for f in range(12):
        track.observations.append(_obs(f, 1.35, 0.0))
    for f in range(12, 17):
        track.observations.append(_obs(f, 1.43, -0.70 + 1.43 / 2, ("+x",)))
    cfg = FusionConfig()
    m = track.estimate(cfg)
    assert m.params["L"] == pytest.approx(1.35)
    for o in track.observations[12:]:
        assert track._rebased(o, m.params, cfg).T_world_obj[0, 3] == pytest.approx(0.015)
    shrink = replace(cfg, grow_only_sides=())
    moved = track._rebased(track.observations[-1], m.params, shrink)
    assert moved.T_world_obj[0, 3] == pytest.approx(-0.025)


def test_the_map_keeps_a_partly_seen_panels_seen_side_and_its_largest_extent():
    """Frames that saw the -x end and 0.7-0.9 m of the panel beyond it (its +x side out
    of view): the fused panel is at least as long as most of them saw, and its -x end
    stays where they all saw it (at x = -0.6)."""
    track = Track(1, "solar_panel", 2)
    for f, L in enumerate((0.7, 0.8, 0.9, 0.85, 0.75)):
        track.observations.append(_obs(f, L, -0.6 + L / 2, ("+x",)))
    m = track.estimate(FusionConfig())
    assert m.params["L"] == pytest.approx(np.quantile([0.7, 0.8, 0.9, 0.85, 0.75], 0.9))
    assert m.T_world_obj[0, 3] - m.params["L"] / 2 == pytest.approx(-0.6)
