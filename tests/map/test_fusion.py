"""Fusion of per-frame estimates: association, SE(3) averaging with symmetries,
moving objects, the min-observations rule."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import synthetic as S
from scipy.spatial.transform import Rotation

from orbitsight.catalog import get_template
from orbitsight.eval.pose_error import rotation_error_deg
from orbitsight.map.fusion import (
    FusionConfig,
    ObjectFusion,
    align_to_symmetry,
    mean_rotation,
    robust_mean,
)


def _noisy(rng, T, sigma_t=0.01, sigma_deg=2.0):
    out = T.copy()
    out[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * np.radians(sigma_deg)).as_matrix() \
        @ T[:3, :3]
    out[:3, 3] += rng.normal(size=3) * sigma_t
    return out


def test_two_objects_of_one_class_and_one_of_another_give_three_tracks():
    rng = np.random.default_rng(0)
    truth = [("oru_box", S.pose([0, 0, 2])), ("oru_box", S.pose([1.0, 0, 2])),
             ("handrail", S.pose([0.05, 0, 2.1]))]
    fusion = ObjectFusion()
    for f in range(6):
        order = rng.permutation(3)  # estimates come in any order
        ests = [S.estimate(truth[i][0], _noisy(rng, truth[i][1]), detection=k)
                for k, i in enumerate(order)]
        ids = fusion.update(f, ests)
        assert len(set(ids)) == 3
    objs = fusion.objects()
    assert len(objs) == 3 and all(o.observations == 6 for o in objs)
    for cls, T in truth:
        near = [o for o in objs if o.class_name == cls
                and np.linalg.norm(o.T_world_obj[:3, 3] - T[:3, 3]) < 0.02]
        assert len(near) == 1


def test_fused_pose_beats_single_frames_and_reports_its_spread():
    rng = np.random.default_rng(1)
    T = S.pose([0.3, -0.2, 1.5], [0.3, 0.2, 0.1])
    fusion = ObjectFusion()
    single = []
    for f in range(30):
        e = S.estimate("oru_box", _noisy(rng, T, 0.02, 3.0),
                       params={"L": 0.45 + rng.normal() * 0.02, "W": 0.3, "H": 0.25})
        single.append(np.linalg.norm(e.T_world_obj[:3, 3] - T[:3, 3]))
        fusion.update(f, [e])
    (o,) = fusion.objects()
    err = np.linalg.norm(o.T_world_obj[:3, 3] - T[:3, 3])
    assert err < 0.5 * np.median(single)
    assert rotation_error_deg(o.T_world_obj[:3, :3], T[:3, :3]) < 1.5
    assert abs(o.params["L"] - 0.45) < 0.01
    assert 0.01 < o.pose_std[3] < 0.03 and 0.01 < o.param_std["L"] < 0.03
    assert o.observations == 30 and o.first_frame == 0 and o.last_frame == 29


def test_an_outlier_does_not_move_the_mean():
    v = np.array([[0.0], [0.01], [-0.01], [0.005], [5.0]])
    mean, std, ok = robust_mean(v, np.ones(5), trim=3.0, floor=0.01)
    assert ok.tolist() == [True, True, True, True, False]
    assert abs(mean[0] - 0.00125) < 1e-9 and std[0] < 0.01


def test_solar_panel_flips_are_aligned_before_averaging():
    rng = np.random.default_rng(2)
    tpl = get_template("solar_panel")
    R = Rotation.from_rotvec([0.2, -0.4, 0.9]).as_matrix()
    flip = tpl.symmetries[0].rotation()  # pi about x leaves the panel's shape unchanged
    Rs = np.stack([Rotation.from_rotvec(rng.normal(size=3) * 0.03).as_matrix() @ R
                   @ (flip if i % 2 else np.eye(3)) for i in range(10)])
    naive = Rotation.from_matrix(Rs).mean().as_matrix()
    fused, std = mean_rotation(Rs, np.ones(10), tpl.symmetries, FusionConfig())
    assert rotation_error_deg(fused, R, tpl.symmetries) < 2.0
    assert rotation_error_deg(naive, R, tpl.symmetries) > 20.0
    assert np.all(std < np.radians(4))


def test_continuous_symmetry_is_aligned_in_closed_form():
    tpl = get_template("antenna_dish")  # any rotation about z
    R_ref = Rotation.from_rotvec([0.3, 0.1, -0.2]).as_matrix()
    spin = Rotation.from_rotvec([0, 0, 1.3]).as_matrix()
    aligned = align_to_symmetry(R_ref @ spin, R_ref, tpl.symmetries)
    assert np.allclose(aligned, R_ref, atol=1e-9)
    # without a symmetry nothing changes
    assert np.allclose(align_to_symmetry(R_ref @ spin, R_ref, ()), R_ref @ spin)


def test_moving_object_is_tracked_not_duplicated():
    rng = np.random.default_rng(3)
    fusion = ObjectFusion()
    v = np.array([0.012, 0.0, 0.004])  # metres per frame
    for f in range(25):
        T = S.pose(np.array([0.0, 0.1, 1.8]) + f * v, [0, 0, 0.02 * f])
        fusion.update(f, [S.estimate("fuel_tank", _noisy(rng, T, 0.005, 1.0))])
    (o,) = fusion.objects()
    assert o.moving and o.observations == 25
    last = np.array([0.0, 0.1, 1.8]) + 24 * v
    assert np.linalg.norm(o.T_world_obj[:3, 3] - last) < 0.01


def _gap_error(cfg: FusionConfig) -> float:
    """Seen in frames 0-33, the last 6 of them 8 cm off (the object leaving the view),
    then once in frame 60: the fused position's error at frame 60, metres."""
    rng = np.random.default_rng(7)
    fusion = ObjectFusion(cfg)
    v = np.array([0.0002, 0.0012, 0.0028])  # metres per frame, f593601's tank
    start = np.array([0.4, 0.08, 1.6])
    for f in [*range(34), 60]:
        T = S.pose(start + f * v)
        if 28 <= f <= 33:
            T[:3, 3] += [0.05, 0.06, 0.0]
        fusion.update(f, [S.estimate("fuel_tank", _noisy(rng, T, 0.005, 1.0))])
    (o,) = fusion.objects()
    assert o.moving and o.last_frame == 60
    return float(np.linalg.norm(o.T_world_obj[:3, 3] - (start + 60 * v)))


def test_a_moving_object_seen_again_after_a_gap_is_reported_where_it_was_last_seen():
    """The observations carried farther are weighted down by 1 + (dt / carry_frames)^2
    and those older than 3 carry_frames left out, so the stale ones before the gap do
    not pull the pose off; with every observation at its weight (a huge carry_frames,
    as with the fixed window of the last 8 before) they do."""
    assert _gap_error(FusionConfig()) < 0.02
    assert _gap_error(FusionConfig(carry_frames=1e9)) > 0.03


def test_still_object_with_noise_is_not_moving():
    rng = np.random.default_rng(4)
    fusion = ObjectFusion()
    for f in range(25):
        fusion.update(f, [S.estimate("fuel_tank", _noisy(rng, S.pose([0, 0, 2]), 0.015))])
    (o,) = fusion.objects()
    assert not o.moving


def test_seen_once_does_not_enter_the_map():
    fusion = ObjectFusion()
    fusion.update(0, [S.estimate("oru_box", S.pose([0, 0, 2])),
                      S.estimate("handrail", S.pose([1, 0, 2]))])
    fusion.update(1, [S.estimate("oru_box", S.pose([0, 0.005, 2]))])
    assert [o.class_name for o in fusion.objects()] == ["oru_box"]
    assert len(fusion.objects(min_observations=1)) == 2
    assert len(ObjectFusion(FusionConfig(min_observations=1)).objects()) == 0


def test_far_estimate_starts_a_new_track_and_class_never_mixes():
    fusion = ObjectFusion()
    fusion.update(0, [S.estimate("oru_box", S.pose([0, 0, 2]))])
    a = fusion.update(1, [S.estimate("oru_box", S.pose([0.8, 0, 2]))])
    b = fusion.update(2, [S.estimate("handrail", S.pose([0, 0, 2]))])
    assert len(fusion.tracks) == 3 and a != b


def test_duplicate_tracks_never_seen_together_are_merged_at_output():
    fusion = ObjectFusion(FusionConfig(gate_min_m=0.05, gate_size_factor=0.05))
    fusion.update(0, [S.estimate("oru_box", S.pose([0, 0, 2]))])
    fusion.update(1, [S.estimate("oru_box", S.pose([0.06, 0, 2]))])  # outside the tight gate
    fusion.update(2, [S.estimate("oru_box", S.pose([0.0, 0, 2]))])
    fusion.update(3, [S.estimate("oru_box", S.pose([0.06, 0, 2]))])
    assert len(fusion.tracks) == 2
    (o,) = fusion.objects()
    assert o.observations == 4


def test_a_handrail_seen_in_part_from_either_end_stays_one_track():
    # f1294301d: a 0.88 m rail whose last estimate was its one end (0.41 m seen) gated
    # the next frame by that part's size, 0.22 m, and its other end, 0.24 m off the
    # track's centre, started a second track
    T = S.pose([0.1, 0.2, 1.2], [0.3, -0.2, 0.1])
    full = {"A": 0.88, "S": 0.07}
    fusion = ObjectFusion()
    ids = [fusion.update(f, [S.estimate("handrail", T, params=full)])[0] for f in range(5)]
    for f, end in ((5, -1.0), (6, 1.0), (7, -1.0)):
        Tf = T.copy()  # the seen end's half: its centre moved by half of what is hidden
        Tf[:3, 3] += end * T[:3, 0] * 0.5 * (0.88 - 0.41)
        e = S.estimate("handrail", Tf, params={"A": 0.41, "S": 0.07})
        e.extra["open_sides"] = ("+x",) if end < 0 else ("-x",)
        ids += fusion.update(f, [e])
    assert len(set(ids)) == 1
    (o,) = fusion.objects()
    assert o.params["A"] == pytest.approx(0.88, abs=1e-6)
    assert np.linalg.norm(o.T_world_obj[:3, 3] - T[:3, 3]) < 1e-6


def test_two_handrails_of_different_length_never_seen_together_stay_two():
    # f1794801: a 0.53 m rail 0.59 m from a wrongly placed 0.80 m one; merging within
    # 1.5 gates of the longer one (0.63 m) would have taken it into the wrong one
    fusion = ObjectFusion()
    for f in range(10):
        fusion.update(f, [S.estimate("handrail", S.pose([0, 0, 1.5]),
                                     params={"A": 0.8, "S": 0.07})])
    for f in range(10, 13):
        fusion.update(f, [S.estimate("handrail", S.pose([0, 0.55, 1.7], [0, 0, 1.57]),
                                     params={"A": 0.53, "S": 0.07})])
    assert sorted(o.observations for o in fusion.objects()) == [3, 10]


@pytest.mark.parametrize("bad", [np.zeros((0, 1))])
def test_robust_mean_of_nothing_is_an_error(bad):
    with pytest.raises((ValueError, ZeroDivisionError, IndexError)):
        robust_mean(bad, np.ones(0), 3.0, 0.01)


def test_spinning_object_is_reported_at_its_last_attitude():
    rng = np.random.default_rng(5)
    fusion = ObjectFusion()
    for f in range(20):
        T = S.pose([0.2, 0.0, 1.5], [0.0, 0.03 * f, 0.0])  # 1.7 degrees per frame
        fusion.update(f, [S.estimate("oru_box", _noisy(rng, T, 0.003, 1.0))])
    (o,) = fusion.objects()
    assert o.moving
    R_last = S.pose([0, 0, 0], [0.0, 0.03 * 19, 0.0])[:3, :3]
    assert rotation_error_deg(o.T_world_obj[:3, :3], R_last) < 1.5
    assert np.linalg.norm(o.T_world_obj[:3, 3] - [0.2, 0.0, 1.5]) < 0.005


def test_one_flipped_frame_does_not_make_a_still_object_move():
    rng = np.random.default_rng(6)
    fusion = ObjectFusion()
    T = S.pose([0, 0, 2], [0.1, 0.2, 0.3])
    for f in range(20):
        Tf = _noisy(rng, T, 0.005, 1.0)
        if f == 10:
            Tf[:3, :3] = Tf[:3, :3] @ Rotation.from_rotvec([np.pi, 0, 0]).as_matrix()
        fusion.update(f, [S.estimate("oru_box", Tf)])
    (o,) = fusion.objects()
    assert not o.moving and rotation_error_deg(o.T_world_obj[:3, :3], T[:3, :3]) < 1.0


@pytest.mark.parametrize("cls", ["oru_box", "solar_panel", "antenna_dish", "handrail",
                                 "fuel_tank"])
def test_align_to_symmetry_takes_a_stack_and_aligns_each_on_its_own(cls):
    syms = get_template(cls).symmetries
    Rs = Rotation.random(20, random_state=3).as_matrix()
    ref = Rotation.random(random_state=4).as_matrix()
    stacked = align_to_symmetry(Rs, ref, syms)
    assert stacked.shape == (20, 3, 3)
    for R, A in zip(Rs, stacked, strict=True):
        np.testing.assert_allclose(A, align_to_symmetry(R, ref, syms), atol=1e-12)
        # the aligned rotation is never farther from the reference than the input
        assert np.trace(ref.T @ A) >= np.trace(ref.T @ R) - 1e-12


def test_a_handrail_height_left_unmeasured_neither_votes_nor_moves_the_origin():
    # 12 frames measure S on the surface; 8 keep the fit's start (0.075), their bar
    # where it was seen, so their origin lies 2 cm below the true one along z
    rng = np.random.default_rng(3)
    T = S.pose([0.2, -0.1, 1.2], [0.4, -0.3, 0.2])
    fusion = ObjectFusion()
    for f in range(20):
        guess = f % 5 in (1, 3)
        s = 0.075 if guess else 0.055 + rng.normal() * 0.001
        Tf = T.copy()
        Tf[:3, 3] += T[:3, 2] * (0.055 - s) + rng.normal(size=3) * 0.001
        e = S.estimate("handrail", Tf, params={"A": 0.6, "S": s})
        if guess:
            e.extra["unmeasured"] = ("S",)
        fusion.update(f, [e])
    (o,) = fusion.objects()
    assert o.params["S"] == pytest.approx(0.055, abs=0.002)
    assert np.linalg.norm(o.T_world_obj[:3, 3] - T[:3, 3]) < 0.002
    # too few frames measured it (3 < FusionConfig.min_measured): the mean of all, and
    # every frame a guess: the guess is all there is; the bars stay as seen either way
    for measured in (3, 0):
        fusion = ObjectFusion()
        for f in range(8):
            s = 0.07 if f < measured else 0.075
            Tf = T.copy()
            Tf[:3, 3] += T[:3, 2] * (0.07 - s)
            e = S.estimate("handrail", Tf, params={"A": 0.6, "S": s})
            if f >= measured:
                e.extra["unmeasured"] = ("S",)
            fusion.update(f, [e])
        (o,) = fusion.objects()
        s_all = (3 * 0.07 + 5 * 0.075) / 8 if measured else 0.075
        assert o.params["S"] == pytest.approx(s_all, abs=1e-4)
        bar = o.T_world_obj[:3, 3] + o.T_world_obj[:3, 2] * o.params["S"]
        assert np.allclose(bar, T[:3, 3] + T[:3, 2] * 0.07, atol=1e-4)


def test_a_parameter_no_frame_measured_is_listed_with_the_catalogs_spread():
    # a dish placed from its rim in every frame, its feed never seen: F is the default
    T = S.pose([0.3, 0.1, 1.6], [0.2, -0.4, 0.1])
    lo, hi = get_template("antenna_dish").param_ranges["F"]
    for measured in (0, 1):
        fusion = ObjectFusion()
        for f in range(6):
            e = S.estimate("antenna_dish", T, params={"D": 0.7, "F": 0.425 if f >= measured
                                                       else 0.4})
            if f >= measured:
                e.extra["unmeasured"] = ("F",)
            fusion.update(f, [e])
        (o,) = fusion.objects()
        if measured:  # one frame measured it: a value, with its observed spread
            assert o.unmeasured == () and o.param_std["F"] < 0.02
        else:
            assert o.unmeasured == ("F",)
            assert o.params["F"] == pytest.approx(0.425)
            assert o.param_std["F"] == pytest.approx((hi - lo) / np.sqrt(12.0))
        assert o.param_std["D"] == pytest.approx(0.0, abs=1e-9)


def test_a_box_height_left_at_its_guess_keeps_the_face_seen_where_it_was_seen():
    # f1494502d: 20 of 55 frames saw the box on its handle face alone, H left at the
    # catalog's middle (0.25 against 0.17), their centre 4 cm deep; the face seen stays
    rng = np.random.default_rng(4)
    T = S.pose([0.2, -0.1, 1.4], [0.3, 0.2, -0.1])
    true, guess = {"L": 0.5, "W": 0.3, "H": 0.21}, {"L": 0.5, "W": 0.3, "H": 0.25}
    fusion, off = ObjectFusion(), []
    for f in range(30):
        Tf = T.copy()
        Tf[:3, 3] += rng.normal(size=3) * 0.005
        e = S.estimate("oru_box", Tf, params=true)
        if f % 3 == 0:  # the handle face (+z) where it is, the box 4 cm deeper behind it
            Tf[:3, 3] -= T[:3, 2] * 0.5 * (guess["H"] - true["H"])
            e = S.estimate("oru_box", Tf, params=guess)
            e.extra["unmeasured"], e.extra["guessed_sides"] = ("H",), ["-z"]
        off.append(Tf[:3, 3] - T[:3, 3])
        fusion.update(f, [e])
    (o,) = fusion.objects()
    assert o.params["H"] == pytest.approx(0.21, abs=1e-6) and o.unmeasured == ()
    # the guesses' centres, 2 cm deep, would pull the mean about 7 mm off
    assert np.linalg.norm(np.mean(off, axis=0)) > 0.005
    assert np.linalg.norm(o.T_world_obj[:3, 3] - T[:3, 3]) < 0.003
    assert o.lower_bounds == ()  # a guessed side bounds nothing


def test_a_few_frames_that_saw_the_part_outweigh_many_guesses():
    # f2195203's dish: its feed seen in 9 of 60 frames, F the catalog's middle (0.425) in
    # the rest; 5 frames that saw the part are enough (FusionConfig.part_min_measured),
    # 4 are not, and a handrail's height keeps min_measured (10) whatever the count
    T = S.pose([0.3, 0.1, 1.6], [0.2, -0.4, 0.1])
    cfg = FusionConfig()
    assert ("antenna_dish", "F", 5) in cfg.part_min_measured
    for cls, name, guess, true, measured, expect_true in (
            ("antenna_dish", "F", 0.425, 0.48, 5, True),
            ("antenna_dish", "F", 0.425, 0.48, 4, False),
            ("grapple_fixture", "S", 0.2, 0.29, 5, True),
            ("handrail", "S", 0.075, 0.07, 5, False)):
        params = dict(get_template(cls).default_params())
        fusion = ObjectFusion(cfg)
        for f in range(30):
            e = S.estimate(cls, T, params={**params, name: true if f < measured else guess})
            if f >= measured:
                e.extra["unmeasured"] = (name,)
            fusion.update(f, [e])
        (o,) = fusion.objects()
        if expect_true:  # the mean of the frames that measured it
            assert o.params[name] == pytest.approx(true, abs=1e-6), (cls, measured)
        else:  # the mean of all frames, guesses included
            assert abs(o.params[name] - true) > 0.5 * abs(guess - true), (cls, measured)


def test_a_bound_past_the_measured_spread_is_left_out_unless_bounds_far_outnumber_measurements():
    # f3496601's tank: C measured 0.355-0.439 in 9 frames (true 0.368) and bounded at
    # 0.114, 0.349 and 0.592 in 3 with a dome out of view; the 0.9 quantile of the three
    # (0.543) fused it 47 % long.  Where bounds outnumber measurements they stand.
    T = S.pose([0.2, 0.4, 0.6], [0.1, 0.3, -0.2])
    measured = [0.414, 0.413, 0.417, 0.439, 0.376, 0.400, 0.413, 0.355, 0.375]

    def fused(values, bounds, cfg):
        fusion = ObjectFusion(cfg)
        for f, c in enumerate(values):
            fusion.update(f, [S.estimate("fuel_tank", T, params={"R": 0.16, "C": c})])
        for f, c in enumerate(bounds, start=len(values)):
            e = S.estimate("fuel_tank", T, params={"R": 0.16, "C": c})
            e.extra["open_sides"], e.extra["unmeasured"] = ("+z",), ("C",)
            fusion.update(f, [e])
        (o,) = fusion.objects()
        return o.params["C"]

    bounds = [0.114, 0.349, 0.592]
    assert FusionConfig().bound_trim
    c = fused(measured, bounds, FusionConfig())
    assert min(measured) < c < max(measured)
    assert fused(measured, bounds, FusionConfig(bound_trim=False)) == pytest.approx(
        np.quantile(bounds, 0.9))
    # as f1594601's rail: a few short measurements and more bounds, which stand
    many = [0.54, 0.55, 0.56, 0.55, 0.54, 0.56, 0.55, 0.55, 0.54, 0.56]
    assert fused(measured[:3], many, FusionConfig()) == pytest.approx(np.quantile(many, 0.9))
    # f3997102's nearly spherical tank (true C 0.002): 9 frames measured C, 15 bounded it,
    # 7 of them with an overshoot; under twice as many bounds as measurements: trimmed
    sphere = [0.0, 0.031, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    over = [0.299, 0.004, 0.0, 0.0, 0.0, 0.011, 0.043, 0.324, 0.0, 0.318, 0.302, 0.303,
            0.223, 0.111, 0.28]
    assert FusionConfig().bound_trim_ratio == 2.0
    assert fused(sphere, over, FusionConfig()) < 0.05
    assert fused(sphere, over, FusionConfig(bound_trim_ratio=1.0)) == pytest.approx(
        np.quantile(over, 0.9))


@pytest.mark.parametrize("bound", [0.79, 1.3])
def test_a_size_only_bounds_hold_is_at_least_the_catalogs_middle_in_the_output_map(bound):
    # f4097202's solar panel: its hinge side out of view in every frame, L bounded at
    # 0.79 and measured in none (true 1.08); the output map takes at least the catalog's
    # middle, 1.10, its seen side where it was seen, and the estimates the frames use
    # (association, the obstacle layer) keep the bound
    T = S.pose([0.2, -0.1, 1.4], [0.2, -0.3, 0.1])

    def fused(cfg):
        fusion = ObjectFusion(cfg)
        for f in range(6):
            e = S.estimate("solar_panel", T, params={"L": bound, "W": 0.6, "T": 0.035})
            e.extra["open_sides"], e.extra["unmeasured"] = ("-x",), ("L",)
            fusion.update(f, [e])
        return fusion

    fusion = fused(FusionConfig())
    (o,), (c,) = fusion.objects(), fusion.current()
    assert c.params["L"] == pytest.approx(bound)
    assert o.params["L"] == pytest.approx(max(bound, 1.1)) and o.lower_bounds == ("L",)
    seen_end = T[:3, 3] + 0.5 * bound * T[:3, 0]  # the +x end, seen in every frame
    np.testing.assert_allclose(o.T_world_obj[:3, 3] + 0.5 * o.params["L"] * o.T_world_obj[:3, 0],
                               seen_end, atol=1e-9)
    assert o.param_std["L"] == pytest.approx((1.6 - bound) / np.sqrt(12.0))
    (plain,) = fused(FusionConfig(bound_middle=False)).objects()
    assert plain.params["L"] == pytest.approx(bound)


def _shell(T: np.ndarray, turned: bool, **extra):
    """A solar panel's shell (``Skip.shell``): placed with its hinge side a guess, on the
    wrong side where ``turned``."""
    T = np.array(T, float, copy=True)
    if turned:
        T[:3, :3] = T[:3, :3] @ np.diag([-1.0, -1.0, 1.0])
    e = S.estimate("solar_panel", T)
    e.extra.update(undecided="hinge side", **extra)
    return e


def test_a_shell_is_turned_to_agree_with_the_decided_observations():
    """Placements with the hinge side guessed, half of them on the wrong side, join the
    track of a panel that three frames placed with its keypoints: the fused frame is the
    decided one, and the map object is decided."""
    rng = np.random.default_rng(5)
    T = S.pose([0.3, -0.2, 2.0], [0.3, -0.5, 0.8])
    fusion = ObjectFusion(FusionConfig())
    for f in range(12):
        T_f = _noisy(rng, T, 0.005, 1.0)
        e = S.estimate("solar_panel", T_f) if f % 4 == 0 else _shell(T_f, turned=f % 2 == 1)
        fusion.update(f, [e])
    (obj,) = fusion.objects()
    syms = get_template("solar_panel").symmetries
    assert rotation_error_deg(obj.T_world_obj[:3, :3], T[:3, :3], syms) < 2.0
    assert np.linalg.norm(obj.T_world_obj[:3, 3] - T[:3, 3]) < 0.01
    assert obj.undecided == "" and obj.observations == 12


def test_a_map_object_only_shells_made_keeps_its_turn_undecided():
    """With no decided observation the shells agree with the best-weighted of them: one
    consistent frame (not an average of the two sides, 90 degrees off), named undecided;
    an open side's name follows the turn, so the seen side stays where it was seen."""
    rng = np.random.default_rng(6)
    T = S.pose([0.0, 0.4, 1.8], [-0.2, 0.1, 0.4])
    fusion = ObjectFusion(FusionConfig())
    for f in range(10):
        T_f = _noisy(rng, T, 0.004, 1.0)
        # the panel's +x end out of view: its length 0.9 seen is a lower bound
        e = _shell(T_f, turned=f % 2 == 0, open_sides=["-x" if f % 2 == 0 else "+x"],
                   unmeasured=["L"])
        e.params["L"] = 0.9
        fusion.update(f, [e])
    (obj,) = fusion.objects()
    assert obj.undecided == "hinge side"
    syms = get_template("solar_panel").symmetries
    Z = np.diag([-1.0, -1.0, 1.0])
    err = min(rotation_error_deg(obj.T_world_obj[:3, :3] @ M, T[:3, :3], syms)
              for M in (np.eye(3), Z))
    assert err < 2.0, err
    # the length only bounds hold is at least the catalog's middle (bound_middle), and
    # the panel grows away from its -x end, which every frame saw at -0.45 m
    assert obj.lower_bounds == ("L",) and obj.params["L"] > 0.9
    seen_end = T[:3, 3] - 0.45 * T[:3, 0]
    centre = seen_end + 0.5 * obj.params["L"] * T[:3, 0]
    assert np.linalg.norm(obj.T_world_obj[:3, 3] - centre) < 0.01, obj.T_world_obj[:3, 3]


def test_observation_turned_renames_the_sides_it_reverses():
    e = _shell(np.eye(4), turned=False, open_sides=["+x", "-y"], guessed_sides=["-x"])
    o = ObjectFusion(FusionConfig())._observation(0, e)
    half = np.diag([-1.0, -1.0, 1.0])
    t = o.turned(half, "solar_panel")
    assert t.open_sides == frozenset({"-x", "+y"}) and t.guessed_sides == frozenset({"+x"})
    assert np.allclose(t.T_world_obj[:3, :3], half) and t.params == o.params
    assert t.turned(half, "solar_panel").open_sides == o.open_sides
    # a quarter turn about z: the new x lies along the old y, so L and W swap, and the
    # old +x side is the new -y
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    o = replace(o, params={"L": 1.2, "W": 0.7, "T": 0.03}, unmeasured=frozenset({"L"}))
    q = o.turned(quarter, "solar_panel")
    assert q.params == {"L": 0.7, "W": 1.2, "T": 0.03} and q.unmeasured == frozenset({"W"})
    assert q.open_sides == frozenset({"-y", "-x"}) and q.guessed_sides == frozenset({"+y"})


def test_shells_with_the_length_axis_undecided_are_turned_and_their_sizes_swapped():
    """A 1.2 x 0.7 m panel placed with its keypoints in a few frames and, in the others,
    as shells that left both its length's axis and its hinge side a guess (each a
    quarter or half turn off, its L and W named along its own frame): the map has the
    decided frame and L 1.2, W 0.7."""
    rng = np.random.default_rng(7)
    T = S.pose([0.1, 0.3, 1.9], [0.4, 0.2, -0.6])
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    params = {"L": 1.2, "W": 0.7, "T": 0.03}
    fusion = ObjectFusion(FusionConfig())
    for f in range(12):
        T_f = _noisy(rng, T, 0.004, 1.0)
        if f % 4 == 0:
            fusion.update(f, [S.estimate("solar_panel", T_f, dict(params))])
            continue
        k = f % 4
        T_f[:3, :3] = T_f[:3, :3] @ np.linalg.matrix_power(quarter, k)
        p = dict(params) if k % 2 == 0 else {"L": params["W"], "W": params["L"], "T": 0.03}
        e = S.estimate("solar_panel", T_f, p)
        e.extra["undecided"] = "length axis and hinge side"
        fusion.update(f, [e])
    (obj,) = fusion.objects()
    syms = get_template("solar_panel").symmetries
    assert rotation_error_deg(obj.T_world_obj[:3, :3], T[:3, :3], syms) < 2.0
    assert abs(obj.params["L"] - 1.2) < 1e-6 and abs(obj.params["W"] - 0.7) < 1e-6, obj.params
    assert obj.undecided == ""


def test_tank_shells_rolled_and_turned_end_for_end_agree_with_the_decided_frames():
    """A fuel tank placed from its keypoints in three frames and as shells in nine
    (``FitConfig.cloud_shell``: its roll and ends a guess, each shell rolled at random and
    every other one turned end for end): the shells are turned back to within the turns'
    15-degree step, so the fused frame is the decided one; shells alone keep the axis and
    name the turn undecided."""
    rng = np.random.default_rng(8)
    T = S.pose([0.2, -0.1, 1.6], [0.5, -0.3, 0.2])
    params = {"R": 0.2, "C": 0.3}
    flip = np.diag([1.0, -1.0, -1.0])

    def shell(T_f, k):
        T_f = T_f.copy()
        roll = Rotation.from_euler("z", rng.uniform(0, 360), degrees=True).as_matrix()
        T_f[:3, :3] = T_f[:3, :3] @ roll @ (flip if k % 2 else np.eye(3))
        e = S.estimate("fuel_tank", T_f, dict(params))
        e.extra["undecided"] = "roll and ends"
        return e

    fusion, alone = ObjectFusion(FusionConfig()), ObjectFusion(FusionConfig())
    for f in range(12):
        T_f = _noisy(rng, T, 0.003, 0.5)
        e = S.estimate("fuel_tank", T_f, dict(params)) if f % 4 == 0 else shell(T_f, f)
        fusion.update(f, [e])
        alone.update(f, [shell(T_f, f)])
    (obj,) = fusion.objects()
    assert obj.undecided == ""
    assert rotation_error_deg(obj.T_world_obj[:3, :3], T[:3, :3]) < 4.0
    assert np.linalg.norm(obj.T_world_obj[:3, 3] - T[:3, 3]) < 0.005
    (obj,) = alone.objects()
    assert obj.undecided == "roll and ends"
    axis = abs(float(obj.T_world_obj[:3, 2] @ T[:3, 2]))
    assert np.degrees(np.arccos(min(axis, 1.0))) < 2.0
    assert np.linalg.norm(obj.T_world_obj[:3, 3] - T[:3, 3]) < 0.005


def test_shells_that_disagree_on_where_the_target_is_do_not_enter_the_map():
    """A map object only shells made enters the output map only where their positions
    agree (``FusionConfig.shell_max_spread_m``); scattered by 8 cm they are no evidence
    of a target (they are still tracked, and a decided observation makes the object)."""
    rng = np.random.default_rng(9)
    T = S.pose([0.0, 0.0, 1.5], [0.1, 0.2, 0.3])
    for sigma, kept in ((0.003, True), (0.08, False)):
        fusion = ObjectFusion(FusionConfig())
        for f in range(10):
            e = S.estimate("fuel_tank", _noisy(rng, T, sigma, 0.5), {"R": 0.2, "C": 0.3})
            e.extra["undecided"] = "roll and ends"
            fusion.update(f, [e])
        assert len(fusion.current()) == 1
        assert len(fusion.objects()) == int(kept), sigma
        fusion.update(10, [S.estimate("fuel_tank", T, {"R": 0.2, "C": 0.3})])
        (obj,) = fusion.objects()
        assert obj.undecided == ""


def test_a_roll_renames_only_the_sides_of_the_axis_it_keeps():
    """A tank's shell rolled by 30 degrees (``"roll and ends"``): its ends stay '±z', its
    C stays C; a side across the roll's axis has no name in the rolled frame."""
    from orbitsight.fit.sides import turn_param_names, turn_sides

    roll = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    flip = np.diag([1.0, -1.0, -1.0])
    assert turn_sides(roll, {"+z"}) == frozenset({"+z"})
    assert turn_sides(flip @ roll, {"+z"}) == frozenset({"-z"})
    assert turn_param_names("fuel_tank", roll) == {"C": "C"}
    with pytest.raises(ValueError, match="onto no axis"):
        turn_sides(roll, {"+x"})
