"""Chamfer distance and the placed-model shape error."""

from __future__ import annotations

import numpy as np
import pytest

from orbitsight.catalog import get_template
from orbitsight.eval.shape import (
    apply_T,
    chamfer_distance,
    directed_chamfer,
    model_chamfer,
    model_surface,
    sample_surface,
)


def test_chamfer_identical_is_zero_and_shift_is_the_shift():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 1, (400, 3))  # spacing ~0.1 m >> the shift
    assert chamfer_distance(a, a) == 0.0
    shift = np.array([0.002, -0.001, 0.0015])
    assert chamfer_distance(a, a + shift) == pytest.approx(np.linalg.norm(shift), rel=1e-9)
    assert directed_chamfer(a[:10], a) == 0.0 and directed_chamfer(a, a[:10]) > 0.05


def test_chamfer_rejects_bad_input():
    with pytest.raises(ValueError, match="points_from"):
        chamfer_distance(np.zeros((0, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        chamfer_distance(np.full((2, 3), np.nan), np.zeros((3, 3)))


def test_sample_surface_is_deterministic_and_on_the_surface():
    tpl = get_template("oru_box")
    mesh = tpl.instantiate(tpl.default_params(), 0).mesh()
    p = sample_surface(mesh, 500, seed=3)
    np.testing.assert_array_equal(p, sample_surface(mesh, 500, seed=3))
    L, W, H = (tpl.default_params()[k] for k in "LWH")
    half = np.array([L, W, H]) / 2
    on_face = np.isclose(np.abs(p), half, atol=1e-9).any(axis=1)
    assert p.shape == (500, 3) and on_face.all()


def test_model_chamfer():
    tpl = get_template("fuel_tank")
    params = tpl.default_params()
    T = np.eye(4)
    T[:3, 3] = [0.2, -0.1, 2.5]
    assert model_chamfer("fuel_tank", params, T, params, T, n=1500) == 0.0
    T2 = T.copy()
    T2[:3, 3] += [0.0, 0.0, 0.01]
    moved = model_chamfer("fuel_tank", params, T2, params, T, n=1500)
    assert 0.002 < moved <= 0.0101
    bigger = dict(params, R=params["R"] * 1.1)
    assert model_chamfer("fuel_tank", bigger, T, params, T, n=1500) > 0.005
    coarse = model_chamfer("fuel_tank", params, T, params, T, lod_est=0, n=1500)
    assert coarse > 0.0  # lod 0 lacks the valve, lugs and feed line
    pts = model_surface("fuel_tank", params, T, n=10)
    np.testing.assert_allclose(apply_T(np.linalg.inv(T), pts).mean(axis=0), 0, atol=0.3)
