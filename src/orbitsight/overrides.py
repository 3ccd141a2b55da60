"""``FIELD=VALUE`` overrides of a configuration dataclass, for the scripts' ``--set``."""

from __future__ import annotations

import ast


def dataclass_overrides(cls: type, items: list[str], option: str = "--set") -> dict:
    """{field: value} from ``items`` like ``p1_scale=4`` (values as Python literals) for
    the dataclass ``cls``; SystemExit naming the item where the field is not one of
    ``cls``'s or the value is no literal."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in cls.__dataclass_fields__:
            raise SystemExit(f"{option} {item}: expected FIELD=VALUE with a {cls.__name__} field")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            raise SystemExit(f"{option} {item}: {value!r} is not a Python literal") from None
    return out
