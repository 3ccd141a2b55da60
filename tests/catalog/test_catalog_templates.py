"""The six catalog templates against catalog.md: keypoints, parts per lod, meshes, SDF."""

import numpy as np
import open3d as o3d
import pytest

from orbitsight.catalog import CLASS_NAMES, Model, Template, get_template, load_catalog
from orbitsight.errors import TemplateError


def kp_oru_box(L, W, H):
    c = [(sx * L / 2, sy * W / 2, sz * H / 2) for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)]
    return c + [(0, 0, H / 2 + 0.08), (L / 2 + 0.03, 0.25 * W, 0),
                (0.35 * L, -0.35 * W, H / 2 + 0.008)]


def kp_solar_panel(L, W, T):
    return [(-L / 2, -W / 2, T / 2), (L / 2, -W / 2, T / 2), (-L / 2, W / 2, T / 2),
            (L / 2, W / 2, T / 2), (-L / 2 - 0.02, -0.4 * W, 0), (-L / 2 - 0.02, 0.4 * W, 0)]


def kp_fuel_tank(R, C):
    return [(0, 0, C / 2 + R + 0.06), (0, 0, -C / 2 - R), (0, R + 0.03, 0), (0, -R - 0.03, 0),
            (R + 0.08, 0, 0)]


def kp_grapple_fixture(B, S):
    return [(-B / 2, -B / 2, 0.02), (B / 2, -B / 2, 0.02), (-B / 2, B / 2, 0.02),
            (B / 2, B / 2, 0.02), (0, 0, 0.02 + S + 0.035), (0.12, 0, 0.02 + 0.6 * S)]


def kp_antenna_dish(D, F):
    return [(0, 0, 0.15 * D), (0, 0, F + 0.06), (0, 0, -0.10)]


def kp_handrail(A, S):
    return [(-A / 2, 0, 0), (A / 2, 0, 0), (-A / 2, 0, S + 0.025), (A / 2, 0, S + 0.025),
            (0, 0, S + 0.025)]


CATALOG = {  # class: (category id, {param: range}, keypoint formula, parts per lod 0, 1, 2)
    "oru_box": (1, {"L": (0.30, 0.60), "W": (0.20, 0.45), "H": (0.15, 0.35)}, kp_oru_box,
                (["body"], ["handle_post_a", "handle_post_b", "handle_bar"],
                 ["connector", "button"])),
    "solar_panel": (2, {"L": (0.60, 1.60), "W": (0.40, 1.00), "T": (0.02, 0.05)},
                    kp_solar_panel, (["panel"], ["hinge"], [])),
    "fuel_tank": (3, {"R": (0.12, 0.30), "C": (0.00, 0.60)}, kp_fuel_tank,
                  (["shell_cylinder", "shell_top", "shell_bottom"], ["valve", "lug_a", "lug_b"],
                   ["feed_line"])),
    "grapple_fixture": (4, {"B": (0.20, 0.35), "S": (0.15, 0.30)}, kp_grapple_fixture,
                        (["base", "shaft"], ["knob", "cam"], ["marker"])),
    "antenna_dish": (5, {"D": (0.40, 1.00), "F": (0.25, 0.60)}, kp_antenna_dish,
                     (["dish", "boom"], ["feed", "mount"], [])),
    "handrail": (6, {"A": (0.30, 0.90), "S": (0.05, 0.10)}, kp_handrail,
                 (["standoff_a", "standoff_b", "bar"], [], [])),
}


def reference_sdf(mesh, points):
    """Open3D signed distance to a watertight mesh, negative inside."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    return scene.compute_signed_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def test_catalog_classes_and_ids():
    cat = load_catalog()
    assert tuple(cat) == CLASS_NAMES == tuple(CATALOG)
    for name, (cid, ranges, _, _) in CATALOG.items():
        tpl = get_template(name)
        assert isinstance(tpl, Template) and get_template(cid) is tpl
        assert tpl.name == name and tpl.category_id == cid
        assert tpl.param_names == tuple(ranges) and tpl.param_ranges == ranges
    with pytest.raises(TemplateError, match="no template named 'wrench'"):
        get_template("wrench")
    with pytest.raises(TemplateError, match="category_id 9"):
        get_template(9)


@pytest.mark.parametrize("name", CATALOG)
def test_keypoints_match_catalog_formulas(name):
    tpl = get_template(name)
    rng = np.random.default_rng(11)
    for _ in range(5):
        params = tpl.sample_params(rng)
        expected = np.array(CATALOG[name][2](*params.values()), dtype=float)
        for lod in (0, 1, 2):
            m = tpl.instantiate(params, lod=lod)
            assert m.keypoints.shape == expected.shape and m.keypoints.dtype == np.float64
            np.testing.assert_allclose(m.keypoints, expected, atol=1e-12)
        np.testing.assert_allclose(tpl.keypoints_at(params), expected, atol=1e-12)


def test_keypoint_names_and_functions():
    tpl = get_template("oru_box")
    assert tpl.keypoint_names == ("c000", "c100", "c010", "c110", "c001", "c101", "c011",
                                  "c111", "handle", "connector", "button")
    assert tpl.keypoint_functions == ("corner",) * 8 + ("grasp", "connector", "button")
    assert get_template("fuel_tank").keypoint_functions == ("valve", "apex", "mount", "mount",
                                                            "connector")
    m = tpl.instantiate(tpl.default_params())
    assert m.keypoint_names == tpl.keypoint_names
    assert not m.keypoints.flags.writeable


@pytest.mark.parametrize("name", CATALOG)
def test_parts_per_lod(name):
    tpl = get_template(name)
    per_lod = CATALOG[name][3]
    for lod in (0, 1, 2):
        m = tpl.instantiate(tpl.default_params(), lod=lod)
        want = [p for level in per_lod[: lod + 1] for p in level]
        assert list(m.part_names) == want
        assert all(p.lod <= lod for p in m.parts)


def test_fuel_tank_when_and_groups():
    tpl = get_template("fuel_tank")
    m = tpl.instantiate({"R": 0.2, "C": 0.0}, lod=0)
    assert m.part_names == ("shell_top", "shell_bottom")
    assert m.mesh().is_watertight
    assert m.mesh().volume == pytest.approx(4 / 3 * np.pi * 0.2**3, rel=3e-3)
    for c in (1e-9, 1e-6, 1e-3):  # a vanishing cylinder must not break the union
        mesh = tpl.instantiate({"R": 0.2, "C": c}, lod=0).mesh()
        assert mesh.is_watertight
        assert mesh.volume == pytest.approx(np.pi * 0.04 * (0.8 / 3 + c), rel=3e-3)
    m = tpl.instantiate({"R": 0.2, "C": 0.3}, lod=0)
    assert {p.group for p in m.parts} == {"shell"}
    cyl = m.parts[0].primitive
    assert (cyl.r, cyl.h) == (0.2, 0.3)
    np.testing.assert_allclose(m.parts[1].primitive.center, [0, 0, 0.15])


def test_oru_box_primitives_at_known_params():
    m = get_template("oru_box").instantiate({"L": 0.4, "W": 0.3, "H": 0.2})
    parts = {p.name: p for p in m.parts}
    np.testing.assert_allclose(parts["handle_bar"].primitive.size, [0.26, 0.02, 0.02])
    np.testing.assert_allclose(parts["handle_post_a"].primitive.center, [-0.12, 0, 0.13])
    c = parts["connector"].primitive
    np.testing.assert_allclose(c.center, [0.215, 0.075, 0.0])
    np.testing.assert_allclose(c.axis, [1, 0, 0])
    assert parts["body"].materials == ("white_paint", "light_grey_paint", "mli_gold", "mli_silver")
    assert parts["button"].materials == ("red_paint", "green_paint")


def test_solar_panel_face_materials():
    m = get_template("solar_panel").instantiate({"L": 1.0, "W": 0.6, "T": 0.03})
    panel = m.parts[0]
    assert panel.face_materials["+z"] == ("solar_cells",)
    mats = panel.materials_for_normals(np.array([[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0]]))
    back = ("white_paint", "beige_paint")
    assert mats == [("solar_cells",), back, back]


def _mc_volume(model: Model, n: int, rng) -> tuple[float, float]:
    lo, hi = model.bounds
    pts = rng.uniform(lo, hi, size=(n, 3))
    frac = model.contains(pts).mean()
    box = float(np.prod(hi - lo))
    return frac * box, box * np.sqrt(frac * (1 - frac) / n)


@pytest.mark.parametrize("name", CATALOG)
def test_union_mesh_watertight_and_volume(name):
    tpl = get_template(name)
    rng = np.random.default_rng(21)
    params = tpl.sample_params(rng)
    m = tpl.instantiate(params, lod=2)
    mesh = m.mesh()
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert m.mesh() is mesh  # cached
    est, sigma = _mc_volume(m, 200_000, rng)
    assert abs(mesh.volume - est) < 4 * sigma + 3e-3 * mesh.volume, (mesh.volume, est, sigma)
    assert mesh.volume <= m.volume_analytic_parts() + 1e-12


@pytest.mark.parametrize("name", CATALOG)
def test_model_sdf_vs_mesh(name):
    tpl = get_template(name)
    rng = np.random.default_rng(31)
    m = tpl.instantiate(tpl.sample_params(rng), lod=2)
    mesh = m.mesh()
    pts = mesh.sample(1500, seed=1)
    pts = pts + rng.normal(scale=0.01, size=pts.shape)
    ours, ref = m.sdf(pts), reference_sdf(mesh, pts)
    tol = 1e-3  # largest sagitta of a 64-gon or icosphere in the catalog ranges
    out = ref > tol
    np.testing.assert_allclose(ours[out], ref[out], atol=tol)
    inside = ref < -tol
    assert np.all(ours[inside] < 0)
    # inside, the min over parts is a bound: never deeper than the true distance
    assert np.all(-ours[inside] <= -ref[inside] + tol)


def test_box_model_sdf_exact():
    m = get_template("handrail").instantiate({"A": 0.5, "S": 0.07})
    rng = np.random.default_rng(41)
    pts = rng.uniform(m.bounds[0] - 0.05, m.bounds[1] + 0.05, size=(3000, 3))
    ref = reference_sdf(m.mesh(), pts)
    out = ref > 0
    np.testing.assert_allclose(m.sdf(pts)[out], ref[out], atol=2e-6)


@pytest.mark.parametrize("name", CATALOG)
def test_render_mesh_and_shading_normals(name):
    tpl = get_template(name)
    m = tpl.instantiate(tpl.default_params(), lod=2)
    mesh, face_part = m.render_mesh()
    assert face_part.dtype == np.int32 and face_part.shape == (len(mesh.faces),)
    assert len(mesh.faces) == sum(len(p.primitive.mesh().faces) for p in m.parts)
    n = m.shading_normals(mesh.triangles_center, face_part)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    is_box = np.array([m.parts[k].primitive.kind == "box" for k in face_part])
    np.testing.assert_allclose(n[is_box], mesh.face_normals[is_box], atol=1e-12)
    cos = np.sum(n * mesh.face_normals, axis=1)
    assert np.all(cos > np.cos(np.radians(4.0)))


def test_shading_normals_cylinder_analytic():
    m = get_template("oru_box").instantiate({"L": 0.4, "W": 0.3, "H": 0.2})
    k = m.part_names.index("connector")  # Cylinder(0.03, 0.03, +x, (0.215, 0.075, 0))
    phi = np.linspace(0, 2 * np.pi, 9)
    pts = np.stack([np.full(9, 0.22), 0.075 + 0.03 * np.cos(phi), 0.03 * np.sin(phi)], axis=1)
    n = m.shading_normals(pts, np.full(9, k))
    np.testing.assert_allclose(n, np.stack([0 * phi, np.cos(phi), np.sin(phi)], axis=1),
                               atol=1e-12)
    cap = m.shading_normals(np.array([[0.23, 0.08, 0.01]]), np.array([k]))
    np.testing.assert_allclose(cap, [[1.0, 0, 0]])


def test_symmetries_parsed():
    sp, = get_template("solar_panel").symmetries
    assert (sp.kind, sp.axis, sp.angle_deg, sp.applies_to, sp.keypoint_swap) == (
        "discrete", "x", 180.0, ("pose",), ())
    ad, = get_template("antenna_dish").symmetries
    assert (ad.kind, ad.axis, ad.angle_deg, ad.applies_to) == ("continuous", "z", None, ("pose",))
    hr, = get_template("handrail").symmetries
    assert (hr.kind, hr.axis, hr.angle_deg, hr.applies_to, hr.order) == (
        "discrete", "z", 180.0, ("pose", "keypoints"), 2)
    assert hr.keypoint_swap == (("foot_a", "foot_b"), ("end_a", "end_b"))
    for name in ("oru_box", "fuel_tank", "grapple_fixture"):
        assert get_template(name).symmetries == ()


@pytest.mark.parametrize("name", ["solar_panel", "handrail", "antenna_dish"])
def test_symmetry_leaves_shape_unchanged(name):
    tpl = get_template(name)
    sym = tpl.symmetries[0]
    lod = 0 if name == "antenna_dish" else 2  # the dish's square mount breaks the symmetry
    m = tpl.instantiate(tpl.default_params(), lod=lod)
    rng = np.random.default_rng(51)
    pts = rng.uniform(m.bounds[0] - 0.05, m.bounds[1] + 0.05, size=(2000, 3))
    R = sym.rotation(np.radians(37.0)) if sym.kind == "continuous" else sym.rotation()
    np.testing.assert_allclose(m.sdf(pts @ R.T), m.sdf(pts), atol=1e-12)
    if "keypoints" in sym.applies_to:
        perm = sym.keypoint_permutation(tpl.keypoint_names)
        np.testing.assert_allclose(m.keypoints @ R.T, m.keypoints[perm], atol=1e-12)
    elif name == "solar_panel":  # keypoints are scored without it: the cell corners move off
        assert not np.allclose(m.keypoints[:4] @ R.T, m.keypoints[:4])


def test_mounts():
    expected = {
        "oru_box": ({"L": 0.4, "W": 0.3, "H": 0.2}, [0, 0, -0.1], [0, 0, -1]),
        "grapple_fixture": ({"B": 0.3, "S": 0.2}, [0, 0, 0], [0, 0, -1]),
        "antenna_dish": ({"D": 0.5, "F": 0.3}, [0, 0, -0.10], [0, 0, -1]),
        "handrail": ({"A": 0.5, "S": 0.06}, [0, 0, 0], [0, 0, -1]),
        "fuel_tank": ({"R": 0.2, "C": 0.1}, [0, -0.23, 0], [0, -1, 0]),
    }
    for name, (params, point, normal) in expected.items():
        p, n = get_template(name).mount_at(params)
        np.testing.assert_allclose(p, point, atol=1e-12)
        np.testing.assert_allclose(n, normal)
        if name != "handrail":  # its mount point lies between the feet, off the model
            m = get_template(name).instantiate(params)
            assert abs(m.sdf(p[None])[0]) < 1e-9
    assert get_template("solar_panel").mount is None
    assert get_template("solar_panel").mount_at({"L": 1.0, "W": 0.5, "T": 0.03}) is None


def test_sample_and_default_params():
    tpl = get_template("oru_box")
    rng = np.random.default_rng(0)
    s = np.array([list(tpl.sample_params(rng).values()) for _ in range(500)])
    lo = np.array([r[0] for r in tpl.param_ranges.values()])
    hi = np.array([r[1] for r in tpl.param_ranges.values()])
    assert np.all(s >= lo) and np.all(s <= hi)
    np.testing.assert_allclose(s.mean(axis=0), (lo + hi) / 2, atol=0.02)
    assert tpl.default_params() == pytest.approx({"L": 0.45, "W": 0.325, "H": 0.25})


@pytest.mark.parametrize(("params", "match"), [
    ({"L": 0.4, "W": 0.3}, r"oru_box: missing parameter 'H' \(allowed range \[0.15, 0.35\]\)"),
    ({"L": 0.4, "W": 0.3, "H": 0.2, "X": 1.0}, r"oru_box: unknown parameter 'X'"),
    ({"L": float("nan"), "W": 0.3, "H": 0.2}, r"oru_box: parameter L = nan outside the allowed "
                                              r"range \[0.3, 0.6\]"),
    ({"L": 0.7, "W": 0.3, "H": 0.2}, r"parameter L = 0.7 outside the allowed range \[0.3, 0.6\]"),
    ({"L": 0.4, "W": 0.1999, "H": 0.2}, r"parameter W = 0.1999 outside .*\[0.2, 0.45\]"),
    ({"L": 0.4, "W": "wide", "H": 0.2}, r"parameter W = 'wide' is not a number"),
])
def test_param_errors(params, match):
    with pytest.raises(TemplateError, match=match):
        get_template("oru_box").instantiate(params)


def test_param_tolerance_and_lod_errors():
    tpl = get_template("oru_box")
    tpl.instantiate({"L": 0.6 + 5e-10, "W": 0.2 - 5e-10, "H": 0.35})
    with pytest.raises(TemplateError, match="lod must be 0, 1 or 2, got 3"):
        tpl.instantiate(tpl.default_params(), lod=3)
    with pytest.raises(TemplateError, match="parameter C = -0.01 outside"):
        get_template("fuel_tank").instantiate({"R": 0.2, "C": -0.01})
