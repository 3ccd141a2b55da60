"""Reading and validating template files (format 'orbitsight-template/1').

Every problem is a TemplateError whose message starts with the file path and
the field, e.g. ``oru_box.json: parts[3].primitive: unknown primitive 'prism'``.
The format is described in docs/templates.md.
"""

from __future__ import annotations

import functools
import itertools
import json
import math
from pathlib import Path
from types import MappingProxyType

import numpy as np

from orbitsight.catalog.contract import CONTRACT, KEYPOINT_FUNCTIONS, LODS, MATERIALS
from orbitsight.catalog.expr import CONSTANTS, Expr, parse_expr
from orbitsight.catalog.template import (
    AXES,
    KeypointSpec,
    Mount,
    ParamSpec,
    PartSpec,
    Symmetry,
    Template,
)
from orbitsight.errors import TemplateError

FORMAT = "orbitsight-template/1"
"""Value of the ``format`` field this loader reads."""

TEMPLATE_DIR = Path(__file__).parent / "templates"
"""Folder of the packaged catalog templates."""

PRIMITIVE_FIELDS = {
    "box": ("size", "center"),
    "cylinder": ("r", "h", "axis", "center"),
    "sphere": ("r", "center"),
    "cone": ("r", "h", "apex", "axis"),
}
"""Required geometry fields per primitive."""

POSITIVE_FIELDS = ("size", "r", "h")
"""Fields that must be > 0 at every corner of the parameter box."""

PART_KEYS = {"name", "lod", "primitive", "materials", "face_materials", "when", "group", "doc"}
TOP_KEYS = {"format", "class", "category_id", "doc", "params", "parts", "keypoints",
            "symmetries", "mount"}
BOX_FACES = ("+x", "-x", "+y", "-y", "+z", "-z")
SIGNED_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0),
               "+z": (0, 0, 1), "-z": (0, 0, -1), "x": (1, 0, 0), "y": (0, 1, 0),
               "z": (0, 0, 1)}


class _Ctx:
    """Error prefix helper: ``ctx.err('parts[3].lod', 'msg')``."""

    def __init__(self, path: Path):
        self.path = str(path)

    def where(self, field: str) -> str:
        return f"{self.path}: {field}"

    def err(self, field: str, msg: str) -> TemplateError:
        return TemplateError(f"{self.path}: {field}: {msg}" if field else f"{self.path}: {msg}")


def _get(ctx: _Ctx, obj: dict, key: str, field: str, types: tuple | type):
    if key not in obj:
        raise ctx.err(field, f"missing field '{key}'")
    val = obj[key]
    if isinstance(val, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise ctx.err(f"{field}.{key}" if field else key, f"expected "
                      f"{_type_names(types)}, got {val!r}")
    if not isinstance(val, types):
        raise ctx.err(f"{field}.{key}" if field else key,
                      f"expected {_type_names(types)}, got {type(val).__name__} {val!r}")
    return val


def _type_names(types) -> str:
    types = types if isinstance(types, tuple) else (types,)
    names = {dict: "an object", list: "a list", str: "a string", int: "an integer",
             float: "a number", bool: "true/false"}
    return " or ".join(names.get(t, t.__name__) for t in types)


def _unknown_keys(ctx: _Ctx, obj: dict, allowed: set, field: str) -> None:
    extra = sorted(set(obj) - allowed)
    if extra:
        raise ctx.err(field or "(top level)", f"unknown field '{extra[0]}' (allowed: "
                      f"{', '.join(sorted(allowed))})")


def _vec_expr(ctx: _Ctx, val, field: str, names) -> tuple[Expr, Expr, Expr]:
    if not isinstance(val, list) or len(val) != 3:
        raise ctx.err(field, f"expected a list of 3 numbers or expressions, got {val!r}")
    return tuple(parse_expr(v, ctx.where(f"{field}[{i}]"), names) for i, v in enumerate(val))


def _signed_axis(ctx: _Ctx, val, field: str) -> np.ndarray:
    if not isinstance(val, str) or val not in SIGNED_AXES:
        raise ctx.err(field, f"bad axis {val!r} (expected one of +x, -x, +y, -y, +z, -z)")
    return np.array(SIGNED_AXES[val], dtype=np.float64)


def _materials(ctx: _Ctx, val, field: str) -> tuple[str, ...]:
    if not isinstance(val, list) or not val:
        raise ctx.err(field, f"expected a non-empty list of material names, got {val!r}")
    for i, m in enumerate(val):
        if m not in MATERIALS:
            raise ctx.err(f"{field}[{i}]", f"unknown material {m!r} (expected one of "
                          f"{', '.join(MATERIALS)})")
    return tuple(val)


def _parse_params(ctx: _Ctx, raw) -> tuple[ParamSpec, ...]:
    if not isinstance(raw, dict) or not raw:
        raise ctx.err("params", "expected a non-empty object NAME: {min, max, doc}")
    out = []
    for name, spec in raw.items():
        f = f"params.{name}"
        if not name.isidentifier() or name in CONSTANTS:
            raise ctx.err(f, f"bad parameter name {name!r} (an identifier other than pi)")
        if not isinstance(spec, dict):
            raise ctx.err(f, f"expected an object {{min, max, doc}}, got {spec!r}")
        _unknown_keys(ctx, spec, {"min", "max", "doc"}, f)
        lo = _get(ctx, spec, "min", f, (int, float))
        hi = _get(ctx, spec, "max", f, (int, float))
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ctx.err(f, f"min and max must be finite, got [{lo}, {hi}]")
        if lo >= hi:
            raise ctx.err(f, f"min {lo:g} must be less than max {hi:g}")
        out.append(ParamSpec(name, float(lo), float(hi), str(spec.get("doc", ""))))
    return tuple(out)


def _parse_part(ctx: _Ctx, raw, i: int, names) -> PartSpec:
    f = f"parts[{i}]"
    if not isinstance(raw, dict):
        raise ctx.err(f, f"expected an object, got {raw!r}")
    name = _get(ctx, raw, "name", f, str)
    lod = raw.get("lod")
    if "lod" not in raw:
        raise ctx.err(f, "missing field 'lod'")
    if isinstance(lod, bool) or lod not in LODS:
        raise ctx.err(f"{f}.lod", f"lod must be 0, 1 or 2, got {lod!r}")
    prim = _get(ctx, raw, "primitive", f, str)
    if prim not in PRIMITIVE_FIELDS:
        raise ctx.err(f"{f}.primitive", f"unknown primitive {prim!r} "
                      f"(expected box, cylinder, sphere, cone)")
    geo = PRIMITIVE_FIELDS[prim]
    _unknown_keys(ctx, raw, PART_KEYS | set(geo), f)
    fields: dict[str, object] = {}
    for key in geo:
        if key not in raw:
            raise ctx.err(f, f"missing field '{key}' of primitive '{prim}' "
                          f"(needs {', '.join(geo)})")
        val, fk = raw[key], f"{f}.{key}"
        if key == "axis":
            fields[key] = _signed_axis(ctx, val, fk)
        elif key in ("size", "center", "apex"):
            fields[key] = _vec_expr(ctx, val, fk, names)
        else:
            fields[key] = parse_expr(val, ctx.where(fk), names)
    if "materials" not in raw:
        raise ctx.err(f, "missing field 'materials'")
    materials = _materials(ctx, raw["materials"], f"{f}.materials")
    face_materials = {}
    if "face_materials" in raw:
        fm = raw["face_materials"]
        if prim != "box":
            raise ctx.err(f"{f}.face_materials", f"only box parts take face_materials, "
                          f"this part is a {prim}")
        if not isinstance(fm, dict) or not fm:
            raise ctx.err(f"{f}.face_materials", f"expected an object FACE: [materials], "
                          f"got {fm!r}")
        for face, mats in fm.items():
            if face not in BOX_FACES:
                raise ctx.err(f"{f}.face_materials", f"bad face {face!r} (expected one of "
                              f"{', '.join(BOX_FACES)})")
            face_materials[face] = _materials(ctx, mats, f"{f}.face_materials.{face}")
    when = None
    if "when" in raw:
        when = parse_expr(raw["when"], ctx.where(f"{f}.when"), names, kind="condition")
    group = raw.get("group", name)
    if not isinstance(group, str):
        raise ctx.err(f"{f}.group", f"expected a string, got {group!r}")
    return PartSpec(name, group, int(lod), prim, MappingProxyType(fields), materials,
                    MappingProxyType(face_materials), when)


def _parse_keypoint(ctx: _Ctx, raw, i: int, names) -> KeypointSpec:
    f = f"keypoints[{i}]"
    if not isinstance(raw, dict):
        raise ctx.err(f, f"expected an object, got {raw!r}")
    _unknown_keys(ctx, raw, {"name", "function", "position", "doc"}, f)
    name = _get(ctx, raw, "name", f, str)
    func = _get(ctx, raw, "function", f, str)
    if func not in KEYPOINT_FUNCTIONS:
        raise ctx.err(f"{f}.function", f"unknown keypoint function {func!r} (expected one "
                      f"of {', '.join(KEYPOINT_FUNCTIONS)})")
    if "position" not in raw:
        raise ctx.err(f, "missing field 'position'")
    return KeypointSpec(name, func, _vec_expr(ctx, raw["position"], f"{f}.position", names))


def _parse_symmetry(ctx: _Ctx, raw, i: int, kp_names: tuple[str, ...]) -> Symmetry:
    f = f"symmetries[{i}]"
    if not isinstance(raw, dict):
        raise ctx.err(f, f"expected an object, got {raw!r}")
    _unknown_keys(ctx, raw, {"kind", "axis", "angle_deg", "applies_to", "keypoint_swap",
                             "doc"}, f)
    kind = _get(ctx, raw, "kind", f, str)
    if kind not in ("discrete", "continuous"):
        raise ctx.err(f"{f}.kind", f"unknown symmetry kind {kind!r} (expected discrete, "
                      f"continuous)")
    axis = _get(ctx, raw, "axis", f, str)
    if axis not in AXES:
        raise ctx.err(f"{f}.axis", f"bad axis {axis!r} (expected x, y or z)")
    angle = None
    if kind == "discrete":
        angle = float(_get(ctx, raw, "angle_deg", f, (int, float)))
        order = 360.0 / angle if 0.0 < angle < 360.0 else 0.0
        if order < 2 or abs(order - round(order)) > 1e-9:
            raise ctx.err(f"{f}.angle_deg", f"angle {angle:g} must be 360/n for an integer "
                          f"n >= 2")
    elif "angle_deg" in raw:
        raise ctx.err(f"{f}.angle_deg", "a continuous symmetry takes no angle_deg")
    applies = _get(ctx, raw, "applies_to", f, list)
    if applies not in (["pose"], ["pose", "keypoints"]):
        raise ctx.err(f"{f}.applies_to", f'expected ["pose"] or ["pose", "keypoints"], '
                      f"got {applies!r}")
    swap = raw.get("keypoint_swap", [])
    seen: set[str] = set()
    pairs = []
    if swap and "keypoints" not in applies:
        raise ctx.err(f"{f}.keypoint_swap", 'keypoint_swap needs applies_to '
                      '["pose", "keypoints"]')
    if not isinstance(swap, list):
        raise ctx.err(f"{f}.keypoint_swap", f"expected a list of name pairs, got {swap!r}")
    for j, pair in enumerate(swap):
        if not (isinstance(pair, list) and len(pair) == 2):
            raise ctx.err(f"{f}.keypoint_swap[{j}]", f"expected a pair [a, b], got {pair!r}")
        for n in pair:
            if n not in kp_names:
                raise ctx.err(f"{f}.keypoint_swap[{j}]", f"unknown keypoint {n!r}")
            if n in seen:
                raise ctx.err(f"{f}.keypoint_swap[{j}]", f"keypoint {n!r} swapped twice")
            seen.add(n)
        pairs.append((pair[0], pair[1]))
    return Symmetry(kind, axis, angle, tuple(applies), tuple(pairs))


def _check_unique(ctx: _Ctx, names: list[str], what: str) -> None:
    for i, n in enumerate(names):
        if n in names[:i]:
            raise ctx.err(f"{what}[{i}].name", f"duplicate {what[:-1]} name {n!r}")


def _check_corners(ctx: _Ctx, params: tuple[ParamSpec, ...], parts: tuple[PartSpec, ...]):
    """Sizes and radii must be > 0 at every corner of the parameter box and its centre."""
    corners = [dict(zip([p.name for p in params], c, strict=True))
               for c in itertools.product(*[(p.lo, p.hi) for p in params])]
    corners.append({p.name: 0.5 * (p.lo + p.hi) for p in params})
    for i, part in enumerate(parts):
        for values in corners:
            if not part.active(values):
                continue
            for key in POSITIVE_FIELDS:
                if key not in part.fields:
                    continue
                val = part.fields[key]
                exprs = val if isinstance(val, tuple) else (val,)
                for j, e in enumerate(exprs):
                    x = e(values)
                    if x <= 0.0:
                        idx = f"[{j}]" if isinstance(val, tuple) else ""
                        shown = ", ".join(f"{k}={v:g}" for k, v in values.items())
                        raise ctx.err(f"parts[{i}].{key}{idx}", f"non-positive value {x:g} "
                                      f"of '{e.src}' at {shown}")


def _check_contract(ctx: _Ctx, name: str, cid: int, params, kps) -> None:
    c = CONTRACT[name]
    if cid != c.category_id:
        raise ctx.err("category_id", f"class {name!r} has category_id {c.category_id} in "
                      f"catalog.md, got {cid}")
    got = tuple(p.name for p in params)
    want = tuple(n for n, _, _ in c.params)
    if got != want:
        raise ctx.err("params", f"class {name!r} has parameters {', '.join(want)} in "
                      f"catalog.md (in that order), got {', '.join(got)}")
    for p, (n, lo, hi) in zip(params, c.params, strict=True):
        if abs(p.lo - lo) > 1e-12 or abs(p.hi - hi) > 1e-12:
            raise ctx.err(f"params.{n}", f"range [{p.lo:g}, {p.hi:g}] differs from "
                          f"catalog.md [{lo:g}, {hi:g}]")
    got_k = tuple(k.name for k in kps)
    want_k = tuple(n for n, _ in c.keypoints)
    if got_k != want_k:
        raise ctx.err("keypoints", f"class {name!r} has keypoints {', '.join(want_k)} in "
                      f"catalog.md (in that order), got {', '.join(got_k)}")
    for i, (k, (n, func)) in enumerate(zip(kps, c.keypoints, strict=True)):
        if k.function != func:
            raise ctx.err(f"keypoints[{i}].function", f"keypoint {n!r} has function "
                          f"{func!r} in catalog.md, got {k.function!r}")


def parse_template(data, path: str | Path = "<memory>") -> Template:
    """Validate decoded JSON ``data`` and build a Template; errors name ``path``."""
    ctx = _Ctx(Path(path) if not isinstance(path, Path) else path)
    if not isinstance(data, dict):
        raise ctx.err("", f"expected a JSON object at the top level, got {type(data).__name__}")
    fmt = _get(ctx, data, "format", "", str)
    if fmt != FORMAT:
        raise ctx.err("format", f"unsupported format {fmt!r} (expected {FORMAT!r})")
    _unknown_keys(ctx, data, TOP_KEYS, "")
    name = _get(ctx, data, "class", "", str)
    cid = _get(ctx, data, "category_id", "", int)
    if cid < 1:
        raise ctx.err("category_id", f"must be a positive integer, got {cid}")
    params = _parse_params(ctx, _get(ctx, data, "params", "", dict))
    names = [p.name for p in params]
    raw_parts = _get(ctx, data, "parts", "", list)
    if not raw_parts:
        raise ctx.err("parts", "expected at least one part")
    parts = tuple(_parse_part(ctx, p, i, names) for i, p in enumerate(raw_parts))
    _check_unique(ctx, [p.name for p in parts], "parts")
    if not any(p.lod == 0 for p in parts):
        raise ctx.err("parts", "no part has lod 0 (the body that bounds the object)")
    raw_kps = _get(ctx, data, "keypoints", "", list)
    kps = tuple(_parse_keypoint(ctx, k, i, names) for i, k in enumerate(raw_kps))
    _check_unique(ctx, [k.name for k in kps], "keypoints")
    kp_names = tuple(k.name for k in kps)
    raw_sym = data.get("symmetries", [])
    if not isinstance(raw_sym, list):
        raise ctx.err("symmetries", f"expected a list, got {raw_sym!r}")
    syms = tuple(_parse_symmetry(ctx, s, i, kp_names) for i, s in enumerate(raw_sym))
    mount = None
    raw_mount = data.get("mount")
    if raw_mount is not None:
        if not isinstance(raw_mount, dict):
            raise ctx.err("mount", f"expected an object {{point, normal}} or null, got "
                          f"{raw_mount!r}")
        _unknown_keys(ctx, raw_mount, {"point", "normal", "doc"}, "mount")
        if "point" not in raw_mount or "normal" not in raw_mount:
            raise ctx.err("mount", "missing field 'point' or 'normal'")
        mount = Mount(_vec_expr(ctx, raw_mount["point"], "mount.point", names),
                      _signed_axis(ctx, raw_mount["normal"], "mount.normal"))
    if name in CONTRACT:
        _check_contract(ctx, name, cid, params, kps)
    _check_corners(ctx, params, parts)
    return Template(name, cid, str(path), params, parts, kps, syms, mount,
                    str(data.get("doc", "")))


def load_template(path: str | Path) -> Template:
    """Read and validate one template file; TemplateError names the file and field."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise TemplateError(f"{path}: cannot read template: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise TemplateError(f"{path}: not UTF-8 text: {exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TemplateError(f"{path}: line {exc.lineno} column {exc.colno}: malformed JSON: "
                            f"{exc.msg}") from None
    return parse_template(data, path)


@functools.lru_cache(maxsize=1)
def _catalog() -> dict[str, Template]:
    out: dict[str, Template] = {}
    ids: dict[int, str] = {}
    for path in sorted(TEMPLATE_DIR.glob("*.json")):
        tpl = load_template(path)
        if tpl.name in out:
            raise TemplateError(f"{path}: class {tpl.name!r} already defined in "
                                f"{out[tpl.name].path}")
        if tpl.category_id in ids:
            raise TemplateError(f"{path}: category_id {tpl.category_id} already used by "
                                f"{ids[tpl.category_id]!r}")
        out[tpl.name] = tpl
        ids[tpl.category_id] = tpl.name
    missing = [n for n in CONTRACT if n not in out]
    if missing:
        raise TemplateError(f"{TEMPLATE_DIR}: no template for catalog class {missing[0]!r}")
    return dict(sorted(out.items(), key=lambda kv: kv[1].category_id))


def load_catalog() -> dict[str, Template]:
    """Every packaged template, class name -> Template, in category-id order (cached)."""
    return dict(_catalog())


def get_template(name_or_category_id: str | int) -> Template:
    """The packaged template for a class name or a 1-based category id."""
    cat = _catalog()
    key = name_or_category_id
    if isinstance(key, int | np.integer) and not isinstance(key, bool):
        for tpl in cat.values():
            if tpl.category_id == int(key):
                return tpl
        raise TemplateError(f"{TEMPLATE_DIR}: no template with category_id {key} "
                            f"(known: {', '.join(str(t.category_id) for t in cat.values())})")
    if key not in cat:
        raise TemplateError(f"{TEMPLATE_DIR}: no template named {key!r} "
                            f"(known: {', '.join(cat)})")
    return cat[key]
