"""The direct-reconstruction and bounding-box baselines."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from orbitsight.catalog import get_template
from orbitsight.eval.baselines import (
    baseline_chamfers,
    box_surface,
    direct_reconstruction_chamfer,
    obb_from_points,
)
from orbitsight.eval.shape import model_chamfer, model_surface, sample_surface


def random_pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    if np.linalg.det(q) < 0:
        q[:, 2] = -q[:, 2]
    T = np.eye(4)
    T[:3, :3] = q
    T[:3, 3] = rng.uniform(-0.5, 0.5, 3) + [0, 0, 2.0]
    return T


@pytest.mark.parametrize("size", [(0.5, 0.3, 0.2), (1.0, 0.6, 0.03), (0.3, 0.3, 0.3)])
def test_obb_recovers_a_box_within_one_percent(size):
    T = random_pose(7)
    pts = sample_surface(trimesh.creation.box(extents=size, transform=T), 4000, seed=1)
    rng = np.random.default_rng(2)
    outliers = T[:3, 3] + rng.normal(0.0, 1.0, (60, 3))  # 1.5 % flying points
    T_box, got = obb_from_points(np.vstack([pts, outliers]))
    want = np.sort(size)[::-1]
    np.testing.assert_allclose(got, want, rtol=0.01)
    np.testing.assert_allclose(T_box[:3, 3], T[:3, 3], atol=0.01 * max(size))
    assert np.linalg.det(T_box[:3, :3]) == pytest.approx(1.0)
    # its sampled surface is that box again
    back = box_surface(T_box, got, 2000, seed=0)
    assert np.abs(apply_inv(T_box, back)).max(axis=0) == pytest.approx(got / 2, rel=1e-6)


def apply_inv(T, p):
    Ti = np.linalg.inv(T)
    return p @ Ti[:3, :3].T + Ti[:3, 3]


def test_obb_rejects_too_few_points():
    with pytest.raises(ValueError, match="at least 4"):
        obb_from_points(np.zeros((3, 3)))


def test_baselines_against_the_true_model():
    name = "oru_box"
    params = get_template(name).default_params()
    T = random_pose(3)
    truth = model_surface(name, params, T, n=3000, seed=0)
    # one side seen: keep the points facing the camera at the origin, add noise
    full = model_surface(name, params, T, n=6000, seed=5)
    seen = full[(full - T[:3, 3]) @ T[:3, 3] < 0]
    seen = seen + np.random.default_rng(0).normal(0, 0.003, seen.shape)
    d = direct_reconstruction_chamfer(seen, truth)
    assert d["accuracy"] < 0.01 < d["completeness"]           # near, but incomplete
    both = baseline_chamfers(seen, name, params, T, n=3000, seed=0)
    assert both["direct"] == pytest.approx(d)
    assert set(both["obb"]) >= {"chamfer", "accuracy", "completeness", "T_box", "size"}
    T_fit = T.copy()
    T_fit[:3, 3] += [0.005, 0.0, 0.0]                          # a fit 5 mm and 3 % off
    fitted = model_chamfer(name, {k: v * 1.03 for k, v in params.items()}, T_fit, params, T)
    assert fitted < both["obb"]["chamfer"] and fitted < both["direct"]["chamfer"]
