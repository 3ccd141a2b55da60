"""Symmetry-aware rotation error, translation error, ADD / ADD-S and size errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orbitsight.catalog import get_template
from orbitsight.eval.pose_error import (
    add,
    add_s,
    adds,
    param_error_pct,
    rotation_error_deg,
    symmetry_group,
    translation_error,
    translation_error_rel,
)


def rot(axis: str, deg: float) -> np.ndarray:
    k = {"x": 0, "y": 1, "z": 2}[axis]
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    i, j = [(1, 2), (2, 0), (0, 1)][k]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def syms(name: str):
    return get_template(name).symmetries


R_GT = rot("y", 30.0) @ rot("x", -20.0) @ rot("z", 75.0)  # a generic true attitude


@pytest.mark.parametrize(
    ("name", "delta", "want"),
    [
        ("solar_panel", rot("x", 180.0), 0.0),   # the cell-face flip is a pose symmetry
        ("solar_panel", rot("z", 180.0), 180.0),
        ("solar_panel", rot("y", 5.0), 5.0),
        ("antenna_dish", rot("z", 123.0), 0.0),  # any spin about the boresight
        ("antenna_dish", rot("x", 5.0), 5.0),    # a 5 deg tilt of the boresight
        ("antenna_dish", rot("z", 40.0) @ rot("y", 5.0), 5.0),
        ("handrail", rot("z", 180.0), 0.0),
        ("handrail", rot("z", 170.0), 10.0),
        ("oru_box", rot("z", 180.0), 180.0),     # no symmetry
        ("oru_box", rot("x", 5.0), 5.0),
    ],
)
def test_rotation_error_with_symmetries(name, delta, want):
    R_est = R_GT @ delta  # perturbation in the object frame
    assert rotation_error_deg(R_est, R_GT, syms(name)) == pytest.approx(want, abs=1e-6)


def test_symmetry_group_and_bad_shapes():
    assert len(symmetry_group(syms("handrail"))) == 2
    assert len(symmetry_group(syms("oru_box"))) == 1
    with pytest.raises(ValueError, match="R_est"):
        rotation_error_deg(np.eye(4), np.eye(3))


def test_translation_errors():
    t_gt = np.array([0.0, 0.0, 2.0])
    t_est = np.array([0.03, 0.0, 2.04])
    assert translation_error(t_est, t_gt) == pytest.approx(0.05)
    assert translation_error_rel(t_est, t_gt) == pytest.approx(0.025)
    with pytest.raises(ValueError, match="origin"):
        translation_error_rel(t_est, np.zeros(3))


def test_add_vs_adds_on_a_symmetric_object():
    tpl = get_template("handrail")
    model = tpl.instantiate(tpl.default_params(), 2)
    from orbitsight.eval.shape import sample_surface

    pts = sample_surface(model.mesh(), 2000, seed=0)
    t = np.array([0.1, -0.2, 1.5])
    R_flip = R_GT @ rot("z", 180.0)  # looks identical
    assert add(R_flip, t, R_GT, t, pts) > 0.1            # ADD punishes the symmetric twin
    assert adds(R_flip, t, R_GT, t, pts) < 0.01           # ADD-S does not (sampling floor)
    assert add_s(R_flip, t, R_GT, t, pts, tpl.symmetries) == adds(R_flip, t, R_GT, t, pts)
    assert add_s(R_flip, t, R_GT, t, pts, ()) == add(R_flip, t, R_GT, t, pts)
    shift = np.array([0.0, 0.0, 0.02])
    assert add(R_GT, t + shift, R_GT, t, pts) == pytest.approx(0.02)
    assert adds(R_GT, t, R_GT, t, pts) == 0.0


def test_param_errors():
    e = param_error_pct({"L": 0.44, "W": 0.30, "H": 0.25}, {"L": 0.40, "W": 0.30, "H": 0.20})
    assert e == pytest.approx({"L": 10.0, "W": 0.0, "H": 25.0})
    # fuel_tank C can be 0: normalised by its range width 0.6 m
    e = param_error_pct({"R": 0.22, "C": 0.03}, {"R": 0.20, "C": 0.0})
    assert e == pytest.approx({"R": 10.0, "C": 5.0})
    # S exists in two classes; the key set still names one (handrail: A, S)
    assert param_error_pct({"A": 0.5, "S": 0.08}, {"A": 0.5, "S": 0.1}, "handrail")["S"] \
        == pytest.approx(20.0)
    with pytest.raises(ValueError, match="params_est"):
        param_error_pct({"R": 0.2}, {"R": 0.2, "C": 0.1})
    with pytest.raises(ValueError, match="catalog classes"):
        param_error_pct({"Q": 1.0}, {"Q": 1.0})
