"""Every validation path of the template loader gives a TemplateError naming file and field."""

import copy
import json

import numpy as np
import pytest

from orbitsight.catalog import load_template, parse_template
from orbitsight.catalog.expr import parse_expr
from orbitsight.catalog.loader import TEMPLATE_DIR
from orbitsight.errors import TemplateError

ORU = json.loads((TEMPLATE_DIR / "oru_box.json").read_text())
HANDRAIL = json.loads((TEMPLATE_DIR / "handrail.json").read_text())


def _set(path, value):
    def edit(d):
        *head, last = path
        for k in head:
            d = d[k]
        d[last] = value
    return edit


def _del(path):
    def edit(d):
        *head, last = path
        for k in head:
            d = d[k]
        del d[last]
    return edit


def _rename_param(d):
    d["params"] = {("Len" if k == "L" else k): v for k, v in d["params"].items()}
    text = json.dumps(d["parts"] + d["keypoints"]).replace('L/2', 'Len/2').replace('*L', '*Len')
    text = text.replace('"L"', '"Len"')
    both = json.loads(text)
    d["parts"], d["keypoints"] = both[: len(d["parts"])], both[len(d["parts"]):]
    d["mount"] = None


def _swap_keypoints(d):
    d["keypoints"][0], d["keypoints"][1] = d["keypoints"][1], d["keypoints"][0]


def _other_class(edit):
    def go(d):
        d["class"] = "test_box"
        d["category_id"] = 99
        edit(d)
    return go


CASES = [  # (base, edit, field and message expected after '<file>: ')
    (ORU, _set(["parts", 3, "primitive"], "prism"),
     "parts[3].primitive: unknown primitive 'prism' (expected box, cylinder, sphere, cone)"),
    (ORU, _del(["parts", 0, "size"]), "parts[0]: missing field 'size' of primitive 'box'"),
    (ORU, _del(["parts", 2, "name"]), "parts[2]: missing field 'name'"),
    (ORU, _del(["parts", 2, "materials"]), "parts[2]: missing field 'materials'"),
    (ORU, _del(["keypoints", 1, "position"]), "keypoints[1]: missing field 'position'"),
    (ORU, _del(["params", "H"]), "parts[0].size[2]: undefined parameter 'H' in expression 'H'"),
    (ORU, _set(["params", "L", "min"], 0.6), "params.L: min 0.6 must be less than max 0.6"),
    (ORU, _set(["params", "L", "max"], 0.2), "params.L: min 0.3 must be less than max 0.2"),
    (ORU, _del(["params", "W", "max"]), "params.W: missing field 'max'"),
    (ORU, _set(["parts", 1, "center", 0], "-0.3*Q"),
     "parts[1].center[0]: undefined parameter 'Q' in expression '-0.3*Q'"),
    (ORU, _set(["keypoints", 8, "position", 2], "Z + 1"),
     "keypoints[8].position[2]: undefined parameter 'Z'"),
    (ORU, _set(["parts", 0, "lod"], 3), "parts[0].lod: lod must be 0, 1 or 2, got 3"),
    (ORU, _set(["parts", 0, "lod"], "0"), "parts[0].lod: lod must be 0, 1 or 2, got '0'"),
    (ORU, _set(["parts", 0, "lod"], 1), "parts: no part has lod 0"),
    (ORU, _set(["parts", 0, "size", 0], "L - 0.4"),
     "parts[0].size[0]: non-positive value -0.1 of 'L - 0.4' at L=0.3"),
    (ORU, _set(["parts", 5, "r"], "0.012 - H/20"), "parts[5].r: non-positive value"),
    (ORU, _set(["parts", 1, "size", 2], 0), "parts[1].size[2]: non-positive value 0"),
    (ORU, _set(["parts", 0, "size", 0], "1/(L - 0.3)"), "parts[0].size[0]: cannot evaluate"),
    (ORU, _set(["parts", 4, "axis"], "w"),
     "parts[4].axis: bad axis 'w' (expected one of +x, -x, +y, -y, +z, -z)"),
    (ORU, _set(["parts", 4, "axis"], [1, 0, 0]), "parts[4].axis: bad axis [1, 0, 0]"),
    (ORU, _set(["mount", "normal"], "down"), "mount.normal: bad axis 'down'"),
    (ORU, _set(["symmetries"], [{"kind": "discrete", "axis": "q", "angle_deg": 180,
                                 "applies_to": ["pose"]}]),
     "symmetries[0].axis: bad axis 'q' (expected x, y or z)"),
    (ORU, _set(["parts", 2, "name"], "body"), "parts[2].name: duplicate part name 'body'"),
    (ORU, _set(["keypoints", 3, "name"], "c000"),
     "keypoints[3].name: duplicate keypoint name 'c000'"),
    (ORU, _set(["keypoints", 8, "function"], "handle"),
     "keypoints[8].function: unknown keypoint function 'handle' (expected one of corner,"),
    (ORU, _set(["keypoints", 8, "function"], "corner"),
     "keypoints[8].function: keypoint 'handle' has function 'grasp' in catalog.md, got 'corner'"),
    (ORU, _swap_keypoints, "keypoints: class 'oru_box' has keypoints c000, c100,"),
    (ORU, _del(["keypoints", 10]), "keypoints: class 'oru_box' has keypoints"),
    (ORU, _set(["category_id"], 7),
     "category_id: class 'oru_box' has category_id 1 in catalog.md, got 7"),
    (ORU, _rename_param, "params: class 'oru_box' has parameters L, W, H in catalog.md (in that "
                         "order), got Len, W, H"),
    (ORU, _set(["params", "H", "max"], 0.5),
     "params.H: range [0.15, 0.5] differs from catalog.md [0.15, 0.35]"),
    (ORU, _set(["format"], "orbitsight-template/2"), "format: unsupported format"),
    (ORU, _del(["format"]), "missing field 'format'"),
    (ORU, _set(["colour"], "red"), "(top level): unknown field 'colour'"),
    (ORU, _set(["parts", 0, "centre"], [0, 0, 0]), "parts[0]: unknown field 'centre'"),
    (ORU, _set(["parts", 0, "materials"], ["white_paint", "pink"]),
     "parts[0].materials[1]: unknown material 'pink'"),
    (ORU, _set(["parts", 0, "materials"], []), "parts[0].materials: expected a non-empty list"),
    (ORU, _set(["parts", 4, "face_materials"], {"+z": ["red_paint"]}),
     "parts[4].face_materials: only box parts take face_materials"),
    (ORU, _set(["parts", 0, "face_materials"], {"top": ["red_paint"]}),
     "parts[0].face_materials: bad face 'top'"),
    (ORU, _set(["parts", 0, "when"], "L"), "parts[0].when: expected a condition such as 'C > 0'"),
    (ORU, _set(["parts", 0, "when"], "L > 0 and Q"), "parts[0].when: undefined parameter 'Q'"),
    (ORU, _set(["parts", 1, "center", 2], "H > 0"),
     "parts[1].center[2]: expected a number-valued expression, got the condition 'H > 0'"),
    (ORU, _set(["parts", 1, "center", 2], "__import__('os').getcwd()"),
     "parts[1].center[2]: unsupported syntax '__import__('os').getcwd()'"),
    (ORU, _set(["parts", 1, "center", 2], "L.real"), "parts[1].center[2]: unsupported syntax "
                                                     "'L.real'"),
    (ORU, _set(["parts", 1, "center", 2], "L if W else H"), "unsupported syntax 'L if W else H'"),
    (ORU, _set(["parts", 1, "center", 2], "(lambda: 1)()"), "unsupported syntax"),
    (ORU, _set(["parts", 1, "center", 2], "[L][0]"), "unsupported syntax '[L][0]'"),
    (ORU, _set(["parts", 1, "center", 2], "'abc'"), "unsupported constant ''abc''"),
    (ORU, _set(["parts", 1, "center", 2], "H // 2"), "unsupported syntax 'H // 2'"),
    (ORU, _set(["parts", 1, "center", 2], "H/2 +"), "parts[1].center[2]: malformed expression"),
    (ORU, _set(["parts", 1, "center", 2], True), "parts[1].center[2]: expected a number or an "
                                                 "expression string, got bool"),
    (ORU, _set(["parts", 1, "center"], [0, 0]), "parts[1].center: expected a list of 3"),
    (HANDRAIL, _set(["symmetries", 0, "keypoint_swap"], [["foot_a", "foot_c"]]),
     "symmetries[0].keypoint_swap[0]: unknown keypoint 'foot_c'"),
    (HANDRAIL, _set(["symmetries", 0, "keypoint_swap"], [["foot_a", "foot_b"], ["foot_b", "grip"]]),
     "symmetries[0].keypoint_swap[1]: keypoint 'foot_b' swapped twice"),
    (HANDRAIL, _set(["symmetries", 0, "angle_deg"], 100),
     "symmetries[0].angle_deg: angle 100 must be 360/n"),
    (HANDRAIL, _set(["symmetries", 0, "kind"], "mirror"),
     "symmetries[0].kind: unknown symmetry kind 'mirror'"),
    (HANDRAIL, _set(["symmetries", 0, "kind"], "continuous"),
     "symmetries[0].angle_deg: a continuous symmetry takes no angle_deg"),
    (HANDRAIL, _set(["symmetries", 0, "applies_to"], ["pose"]),
     "symmetries[0].keypoint_swap: keypoint_swap needs applies_to"),
    (HANDRAIL, _set(["symmetries", 0, "applies_to"], ["keypoints"]),
     "symmetries[0].applies_to: expected"),
    (ORU, _other_class(_set(["params", "L", "min"], "x")), "params.L.min: expected an integer or "
                                                           "a number, got str"),
    (ORU, _other_class(_set(["params", "pi"], {"min": 1, "max": 2})),
     "params.pi: bad parameter name 'pi'"),
    (ORU, _other_class(_set(["category_id"], 0)), "category_id: must be a positive integer"),
    (ORU, _other_class(_set(["parts"], [])), "parts: expected at least one part"),
]


@pytest.mark.parametrize(("base", "edit", "message"), CASES, ids=[c[2][:40] for c in CASES])
def test_broken_template(tmp_path, base, edit, message):
    data = copy.deepcopy(base)
    edit(data)
    path = tmp_path / "broken.json"
    path.write_text(json.dumps(data, indent=2))
    with pytest.raises(TemplateError) as exc:
        load_template(path)
    text = str(exc.value)
    assert text.startswith(f"{path}: "), text
    assert message in text, text


def test_unchanged_copies_load(tmp_path):
    for base in (ORU, HANDRAIL):
        path = tmp_path / "ok.json"
        path.write_text(json.dumps(base))
        assert load_template(path).name == base["class"]
    other = copy.deepcopy(ORU)
    _other_class(lambda d: None)(other)
    assert parse_template(other, "mem.json").category_id == 99


def test_malformed_json_line_number(tmp_path):
    text = json.dumps(ORU, indent=2).splitlines()
    text[3] = text[3].rstrip(",")  # drop a comma on line 4
    path = tmp_path / "bad.json"
    path.write_text("\n".join(text))
    with pytest.raises(TemplateError, match=r"bad\.json: line 5 column \d+: malformed JSON"):
        load_template(path)


def test_missing_and_non_object_files(tmp_path):
    with pytest.raises(TemplateError, match=r"nope\.json: cannot read template"):
        load_template(tmp_path / "nope.json")
    path = tmp_path / "list.json"
    path.write_text("[1, 2]")
    with pytest.raises(TemplateError, match=r"list\.json: expected a JSON object"):
        load_template(path)


def test_expression_values():
    names = ["L", "W", "R", "C"]
    p = {"L": 0.4, "W": 0.2, "R": 0.1, "C": 0.0}
    assert parse_expr("L/2 + 0.015", "f: x", names)(p) == pytest.approx(0.215)
    assert parse_expr("-L/2 - -W", "f: x", names)(p) == pytest.approx(0.0)
    assert parse_expr("pi*R**2", "f: x", names)(p) == pytest.approx(np.pi * 0.01)
    assert parse_expr("2**3**2", "f: x", names)(p) == 512.0
    assert parse_expr("(L + W) * 2", "f: x", names)(p) == pytest.approx(1.2)
    assert parse_expr(0.25, "f: x", names)(p) == 0.25
    assert parse_expr("C > 0", "f: w", names, "condition")(p) is False
    assert parse_expr("0 < L <= 0.4 and (C > 0 or W == 0.2)", "f: w", names, "condition")(p)
    assert parse_expr("L < 0.3 or C != 0", "f: w", names, "condition")(p) is False
    with pytest.raises(TemplateError, match="f: x: cannot evaluate '1/C' at L=0.4"):
        parse_expr("1/C", "f: x", names)(p)
    with pytest.raises(TemplateError, match="not a finite real number"):
        parse_expr("(C - 1)**0.5", "f: x", names)(p)

