"""Every part primitive of every class against the catalog.md table, written out here."""

import numpy as np
import pytest

from orbitsight.catalog import get_template

X, Y, Z = (1, 0, 0), (0, 1, 0), (0, 0, 1)


def box(size, center):
    return {"primitive": "box", "size": size, "center": center}


def cyl(r, h, axis, center):
    return {"primitive": "cylinder", "r": r, "h": h, "axis": axis, "center": center}


def sph(r, center):
    return {"primitive": "sphere", "r": r, "center": center}


def cone(r, h, apex, axis):
    return {"primitive": "cone", "r": r, "h": h, "apex": apex, "axis": axis}


def oru_box(L, W, H):
    return {
        "body": box((L, W, H), (0, 0, 0)),
        "handle_post_a": box((0.02, 0.02, 0.06), (-0.3 * L, 0, H / 2 + 0.03)),
        "handle_post_b": box((0.02, 0.02, 0.06), (0.3 * L, 0, H / 2 + 0.03)),
        "handle_bar": box((0.6 * L + 0.02, 0.02, 0.02), (0, 0, H / 2 + 0.07)),
        "connector": cyl(0.03, 0.03, X, (L / 2 + 0.015, 0.25 * W, 0)),
        "button": cyl(0.012, 0.008, Z, (0.35 * L, -0.35 * W, H / 2 + 0.004)),
    }


def solar_panel(L, W, T):
    return {"panel": box((L, W, T), (0, 0, 0)),
            "hinge": cyl(0.02, 0.8 * W, Y, (-L / 2 - 0.02, 0, 0))}


def fuel_tank(R, C):
    return {
        "shell_cylinder": cyl(R, C, Z, (0, 0, 0)),
        "shell_top": sph(R, (0, 0, C / 2)),
        "shell_bottom": sph(R, (0, 0, -C / 2)),
        "valve": cyl(0.02, 0.06, Z, (0, 0, C / 2 + R + 0.03)),
        "lug_a": box((0.05, 0.03, 0.03), (0, R + 0.015, 0)),
        "lug_b": box((0.05, 0.03, 0.03), (0, -R - 0.015, 0)),
        "feed_line": cyl(0.015, 0.08, X, (R + 0.04, 0, 0)),
    }


def grapple_fixture(B, S):
    return {
        "base": box((B, B, 0.02), (0, 0, 0.01)),
        "shaft": cyl(0.025, S, Z, (0, 0, 0.02 + S / 2)),
        "knob": sph(0.035, (0, 0, 0.02 + S)),
        "cam": box((0.12, 0.02, 0.02), (0.06, 0, 0.02 + 0.6 * S)),
        "marker": box((0.06, 0.06, 0.004), (-B / 2 + 0.05, -B / 2 + 0.05, 0.022)),
    }


def antenna_dish(D, F):
    return {
        "dish": cone(D / 2, 0.15 * D, (0, 0, 0), Z),
        "boom": cyl(0.015, F, Z, (0, 0, F / 2)),
        "feed": cyl(0.04, 0.06, Z, (0, 0, F + 0.03)),
        "mount": box((0.10, 0.10, 0.10), (0, 0, -0.05)),
    }


def handrail(A, S):
    return {
        "standoff_a": box((0.03, 0.03, S), (-A / 2, 0, S / 2)),
        "standoff_b": box((0.03, 0.03, S), (A / 2, 0, S / 2)),
        "bar": box((A + 0.03, 0.025, 0.025), (0, 0, S + 0.0125)),
    }


TABLES = {f.__name__: f for f in (oru_box, solar_panel, fuel_tank, grapple_fixture,
                                  antenna_dish, handrail)}


@pytest.mark.parametrize("name", TABLES)
def test_part_primitives_match_catalog(name):
    tpl = get_template(name)
    rng = np.random.default_rng(7)
    for _ in range(4):
        params = tpl.sample_params(rng)
        want = TABLES[name](*params.values())
        model = tpl.instantiate(params, lod=2)
        assert set(model.part_names) == set(want)
        for part in model.parts:
            got = part.primitive.to_dict()
            exp = want[part.name]
            assert got["primitive"] == exp["primitive"], part.name
            for key, val in exp.items():
                if key != "primitive":
                    np.testing.assert_allclose(got[key], val, atol=1e-12, err_msg=part.name)


def test_materials_follow_appearance_notes():
    mats = {name: {p.name: p.materials for p in get_template(name).instantiate(
        get_template(name).default_params()).parts} for name in TABLES}
    assert set(mats["oru_box"]["body"]) == {"white_paint", "light_grey_paint", "mli_gold",
                                            "mli_silver"}
    assert set(mats["oru_box"]["handle_bar"]) == {"yellow_paint", "grey_paint"}
    assert mats["oru_box"]["connector"] == ("dark_grey_paint",)
    assert mats["solar_panel"]["hinge"] == ("grey_metal",)
    assert mats["fuel_tank"]["lug_a"] == ("dark_grey_paint",)
    assert mats["grapple_fixture"]["marker"] == ("marker_bw",)
    assert mats["grapple_fixture"]["knob"] == ("bright_metal",)
    assert set(mats["antenna_dish"]["dish"]) == {"white_paint", "mli_gold"}
    assert all(set(m) == {"yellow_paint", "orange_paint"} for m in mats["handrail"].values())
