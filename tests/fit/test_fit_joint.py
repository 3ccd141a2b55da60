"""The joint fit's fast pieces against their slow references."""

from __future__ import annotations

import numpy as np
import pytest

from orbitsight.catalog import get_template
from orbitsight.catalog.primitives import PrimitiveStack
from orbitsight.fit.fastsdf import parametric_sdf
from orbitsight.fit.joint import refine_joint

CLASSES = ["oru_box", "solar_panel", "fuel_tank", "grapple_fixture", "antenna_dish",
           "handrail"]


@pytest.mark.parametrize("cls", CLASSES)
@pytest.mark.parametrize("lod", [0, 1, 2])
def test_parametric_sdf_equals_model_sdf(cls, lod):
    tpl = get_template(cls)
    rng = np.random.default_rng(lod)
    ps = parametric_sdf(cls, lod)
    assert ps._basis is not None  # every catalog class is affine in its parameters
    for i in range(4):
        pd = tpl.sample_params(rng)
        if cls == "fuel_tank" and i == 0:
            pd["C"] = 0.0  # the cylinder's `when` drops it
        m = tpl.instantiate(pd, lod=lod)
        b = m.bounds
        q = rng.uniform(b[0] - 0.1, b[1] + 0.1, (500, 3))
        x = np.array([pd[n] for n in tpl.param_names])
        np.testing.assert_allclose(ps.sdf(x, q), m.sdf(q), atol=1e-12)


@pytest.mark.parametrize("cls", CLASSES)
def test_stack_gradient_is_the_sdf_gradient(cls):
    tpl = get_template(cls)
    rng = np.random.default_rng(1)
    m = tpl.instantiate(tpl.sample_params(rng), lod=2)
    st = PrimitiveStack.from_primitives([p.primitive for p in m.parts])
    b = m.bounds
    q = rng.uniform(b[0] - 0.1, b[1] + 0.1, (1000, 3))
    s, g = st.sdf_grad(q)
    np.testing.assert_array_equal(s, m.sdf(q))
    h = 1e-6
    num = np.stack([(m.sdf(q + h * e) - m.sdf(q - h * e)) / (2 * h) for e in np.eye(3)], 1)
    err = np.linalg.norm(g - num, axis=1)
    assert np.mean(err < 1e-4) > 0.99  # away from the medial axis (kinks of the min)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-9)


@pytest.mark.parametrize("cls", ["oru_box", "fuel_tank", "antenna_dish", "handrail"])
def test_joint_jacobian_matches_finite_differences(cls):
    tpl = get_template(cls)
    rng = np.random.default_rng(2)
    pd = tpl.sample_params(rng)
    m = tpl.instantiate(pd, lod=1)
    # points near the surface, pose and keypoints a little off
    b = m.bounds
    q = rng.uniform(b[0], b[1], (3000, 3))
    s, g = PrimitiveStack.from_primitives([p.primitive for p in m.parts]).sdf_grad(q)
    surf = (q - s[:, None] * g)[:300] + rng.normal(0, 0.003, (300, 3))
    t0 = np.array([0.1, -0.05, 2.0])
    R0 = np.eye(3)
    kp = m.keypoints + t0 + rng.normal(0, 0.01, m.keypoints.shape)
    valid = np.ones(len(kp), bool)
    weight = np.where(np.arange(len(kp)) % 3 == 0, 0.4, 0.9)
    inl = np.arange(len(kp)) % 4 != 1
    probe: list = []
    refine_joint(cls, R0, t0, pd, surf + t0, kp, valid, weight, kp_inlier=inl,
                 prior_mask=np.ones(len(pd), bool), _probe=probe)
    residuals, jacobian, x0 = probe
    lo, hi = np.array([tpl.param_ranges[n] for n in tpl.param_names]).T
    x = x0.copy()
    x[:6] += rng.normal(0, 0.01, 6)
    x[6:] = lo + rng.uniform(0.3, 0.7, len(lo)) * (hi - lo)
    J = jacobian(x)
    h = 1e-7
    num = np.stack([(residuals(x + h * e) - residuals(x - h * e)) / (2 * h)
                    for e in np.eye(len(x))], axis=1)
    assert J.shape == num.shape
    bad = np.abs(J - num) > 1e-4 * max(1.0, np.abs(num).max())
    assert bad.mean() < 0.01, np.argwhere(bad)[:10]
