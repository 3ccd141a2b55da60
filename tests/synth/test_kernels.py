"""The renderer's compiled kernels against plain NumPy statements of the same formulas.

The references are the renderer's earlier NumPy implementation, written for
clarity rather than speed; the kernels must give the same numbers (to float32
rounding, or to cv2.remap's 1/32-texel grid where the old code sampled with it).
"""

import cv2
import numpy as np
import pytest

from orbitsight.synth import kernels
from orbitsight.synth import materials as M
from orbitsight.synth.materials import LightRig

RNG = np.random.default_rng(7)


def _unit(n):
    v = RNG.normal(size=(n, 3)).astype(np.float32)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_sort_hits_groups_by_object_and_turns_faces_towards_the_camera():
    p = 50
    t_hit = RNG.uniform(0.5, 3, p).astype(np.float32)
    t_hit[[4, 9, 30]] = np.inf
    gid_all = RNG.integers(0, 3, p).astype(np.uint32)
    d_cam, d_w, gn = _unit(p), _unit(p), _unit(p)
    prim_all = RNG.integers(0, 1000, p).astype(np.uint32)
    ids = np.array([5, 201, 102], np.uint16)
    o = np.array([0.1, -0.2, 0.3], np.float32)
    hi, gid, bounds, miss, depth, inst, th, dh, prim, g, gdd, p_w = kernels.sort_hits(
        t_hit, gid_all, d_cam, ids, d_w, prim_all, gn, o)
    hit = np.isfinite(t_hit)
    np.testing.assert_array_equal(miss, ~hit)
    # object by object, pixel order within each
    np.testing.assert_array_equal(hi, np.flatnonzero(hit)[np.argsort(gid_all[hit],
                                                                       kind="stable")])
    np.testing.assert_array_equal(gid, gid_all[hi])
    np.testing.assert_array_equal(bounds, np.r_[0, np.cumsum(np.bincount(gid, minlength=3))])
    np.testing.assert_array_equal(inst, np.where(hit, ids[gid_all], 0))
    np.testing.assert_allclose(depth, np.where(hit, t_hit * d_cam[:, 2], 0))
    np.testing.assert_array_equal(th, t_hit[hi])
    np.testing.assert_array_equal(dh, d_w[hi])
    np.testing.assert_array_equal(prim, prim_all[hi])
    cos = np.einsum("ij,ij->i", gn[hi], d_w[hi])
    np.testing.assert_allclose(gdd, cos, atol=1e-6)
    np.testing.assert_allclose(g, np.where(cos[:, None] > 0, -gn[hi], gn[hi]))
    assert np.all(np.einsum("ij,ij->i", g, dh) <= 0)
    np.testing.assert_allclose(p_w, o + d_w[hi] * t_hit[hi, None], atol=1e-6)


def _shade_reference(diffuse, specular, shin, nds, ndv, vds, nde, lit, light):
    cos_sun = np.maximum(nds, 0) * lit
    ndh = np.clip((ndv + nds) / np.sqrt(np.maximum(2 + 2 * vds, 1e-6)), 1e-6, 1)
    lobe = ndh ** shin * (shin + 8) * cos_sun / (8 * np.pi)
    sun, earth, amb = (np.asarray(c, np.float64) for c in
                       (light.sun_rgb, light.earthshine_rgb, light.ambient_rgb))
    irr = cos_sun[:, None] * sun + np.maximum(nde, 0)[:, None] * earth + amb
    return irr * diffuse + lobe[:, None] * specular * sun


def test_shade_into_is_blinn_phong_with_ambient_and_earthshine():
    n = 400
    diffuse = RNG.uniform(0, 1, (n, 3)).astype(np.float32)
    specular = RNG.uniform(0, 1, (n, 3)).astype(np.float32)
    shin = RNG.choice([12.0, 90.0, 300.0], n).astype(np.float32)
    nds, ndv, vds, nde = (RNG.uniform(-1, 1, n).astype(np.float32) for _ in range(4))
    lit = RNG.random(n) > 0.3
    light = LightRig(np.array([0.0, 0.0, -1.0]))
    img = np.full((n + 5, 3), -1, np.float32)
    hi = RNG.permutation(n + 5)[:n].astype(np.int64)
    kernels.shade_into(img, hi, diffuse, specular, shin, nds, ndv, vds, nde, lit,
                       *light.colours())
    ref = _shade_reference(diffuse, specular, shin, nds, ndv, vds, nde, lit, light)
    np.testing.assert_allclose(img[hi], ref, rtol=2e-4, atol=1e-6)
    untouched = np.setdiff1d(np.arange(n + 5), hi)
    assert np.all(img[untouched] == -1)


def test_view_terms_tilt_back_facing_normals_towards_the_camera():
    n = 300
    n_w, dh, g = _unit(n), _unit(n), _unit(n)
    sun, earth = _unit(1)[0], _unit(1)[0]
    before = n_w.copy()
    ndv, nds, facing, vds, nde = kernels.view_terms(n_w, dh, g, sun, earth)
    c = -np.einsum("ij,ij->i", before, dh)
    bad = c < 0.02
    assert bad.any() and (~bad).any()
    np.testing.assert_array_equal(n_w[~bad], before[~bad])
    fixed = before[bad] - (0.02 - c[bad])[:, None] * dh[bad]
    fixed /= np.linalg.norm(fixed, axis=1, keepdims=True)
    np.testing.assert_allclose(n_w[bad], fixed, atol=1e-6)
    np.testing.assert_allclose(ndv, -np.einsum("ij,ij->i", n_w, dh), atol=1e-6)
    np.testing.assert_allclose(nds, n_w @ sun, atol=1e-6)
    np.testing.assert_array_equal(facing, (g @ sun > 0) & (nds > 0))
    np.testing.assert_allclose(vds, -(dh @ sun), atol=1e-6)
    np.testing.assert_allclose(nde, n_w @ earth, atol=1e-6)


def test_smooth_normals_interpolate_and_face_the_hit_side():
    faces = np.array([[0, 1, 2], [2, 1, 3]], np.uint32)
    vn = _unit(4)
    prim = np.array([0, 1, 1, 0], np.int64)
    uvs = RNG.uniform(0, 0.5, (10, 2)).astype(np.float32)
    hi = np.array([9, 2, 4, 0], np.int64)
    g = _unit(4)
    out = kernels.smooth_normals(faces, vn, prim, uvs, hi, g)
    u, v = uvs[hi, :1], uvs[hi, 1:]
    tri = faces[prim]
    ref = (1 - u - v) * vn[tri[:, 0]] + u * vn[tri[:, 1]] + v * vn[tri[:, 2]]
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    ref *= np.sign(np.einsum("ij,ij->i", ref, g))[:, None]
    np.testing.assert_allclose(out, ref, atol=1e-6)


def test_crinkle_is_the_foil_wave_sum():
    n = 400
    nrm, p = _unit(n), RNG.uniform(-0.5, 0.5, (n, 3)).astype(np.float32)
    fp = RNG.uniform(1e-4, 8e-3, n).astype(np.float32)
    sel = np.sort(RNG.choice(n, 150, replace=False))
    out = M.crinkle(nrm, p, fp, sel)
    s = np.sin(p[sel].astype(np.float64) @ M._WAVE_K.T + M._WAVE_PHASE)
    w = np.sign(s) * np.abs(s) ** 0.4 * np.exp(-0.8 * (fp[sel, None] * M._WAVE_KN) ** 2)
    gv = w @ M._WAVE_DIRS * M._WAVE_AMP
    gv -= np.einsum("ij,ij->i", gv, nrm[sel])[:, None] * nrm[sel]
    ref = nrm[sel] + gv
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    # The kernel reads sign(sin)|sin|^0.4 from a 65536-step table: its cusp at the
    # zero crossings is where the table is least exact.
    assert np.abs(out - ref).max() < 3e-3
    assert np.median(np.abs(out - ref)) < 1e-4
    assert np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", out, nrm[sel]), -1, 1))).max() > 2


def _wear_reference(p, nrm, fp, metal):
    """Albedo factors of the wear texture, sampled with cv2.remap as the old renderer did."""
    an = np.abs(nrm)
    k = np.where((an[:, 2] >= an[:, 0]) & (an[:, 2] >= an[:, 1]), 0,
                 np.where(an[:, 0] >= an[:, 1], 1, 2))
    rows = np.arange(len(p))
    inv = np.float32(1 / M._WEAR_TEXEL)
    u = p[rows, k] * inv * np.where(metal, np.float32(M._WEAR_BRUSH), np.float32(1))
    v = p[rows, (k + 1) % 3] * inv
    size = M._WEAR.shape[0]
    u, v = (c - np.floor(c / size) * size for c in (u, v))
    t = cv2.remap(M._WEAR, u.reshape(1, -1).astype(np.float32), v.reshape(1, -1).astype(
        np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).reshape(-1, 2)
    f = np.clip(2 - fp * inv / 4, 0, 1) * t[:, 0] + t[:, 1] + 1
    return np.where(metal, (f - 1) * M._WEAR_METAL_GAIN + 1, f)


@pytest.mark.parametrize("name", ["white_paint", "grey_metal", "hull_white", "mli_gold"])
def test_base_reflectance_is_the_table_with_wear(name):
    n = 500
    mi = M.MATERIAL_INDEX[name]
    mat = np.full(n, mi, np.int16)
    p = RNG.uniform(-2, 2, (n, 3)).astype(np.float32)
    nrm = _unit(n)
    fp = RNG.uniform(1e-4, 2e-2, n).astype(np.float32)
    d, s, shin, counts = kernels.base_reflectance(
        mat, p, nrm, fp, M._DIFFUSE, M._SPECULAR, M._SHININESS, M._WORN, M._IS_METAL, M._WEAR,
        np.float32(1 / M._WEAR_TEXEL), np.float32(M._WEAR_BRUSH),
        np.float32(M._WEAR_METAL_GAIN))
    np.testing.assert_array_equal(shin, M._SHININESS[mi])
    assert counts[mi] == n and counts.sum() == n and len(counts) == len(M.MATERIAL_NAMES)
    if not M._WORN[mi]:
        np.testing.assert_array_equal(d, np.broadcast_to(M._DIFFUSE[mi], d.shape))
        np.testing.assert_array_equal(s, np.broadcast_to(M._SPECULAR[mi], s.shape))
        return
    metal = bool(M._IS_METAL[mi])
    f = _wear_reference(p, nrm, fp, np.full(n, metal))
    # cv2.remap interpolates on a 1/32-texel grid: offsets agree to its rounding.
    np.testing.assert_allclose(d, M._DIFFUSE[mi] * f[:, None], atol=4e-3)
    spec = M._SPECULAR[mi] * ((0.6 + 0.4 * f)[:, None] if metal else 1.0)
    np.testing.assert_allclose(s, np.broadcast_to(spec, s.shape), atol=4e-3)
    assert np.std(d[:, 0]) > 0.005  # the texture is there


def test_sensor_srgb_is_shot_and_read_noise_through_the_srgb_table():
    from orbitsight.synth.render import _SRGB_LUT, to_srgb8

    e = RNG.uniform(-100, 30000, (6, 5, 3)).astype(np.float32)
    noise = RNG.normal(size=e.shape).astype(np.float32)
    out = kernels.sensor_srgb(e, noise, np.float32(9.0), np.float32(4095 / 20000), _SRGB_LUT)
    ec = np.maximum(e, 0)
    ref = to_srgb8(ec + np.sqrt(ec + 9.0) * noise, 1 / 20000)
    assert np.abs(out.astype(int) - ref.astype(int)).max() <= 1
