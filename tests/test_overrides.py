"""orbitsight.overrides: the scripts' --set FIELD=VALUE."""

from __future__ import annotations

import pytest

from orbitsight.map.fusion import FusionConfig
from orbitsight.overrides import dataclass_overrides


def test_overrides_parse_literals_for_the_dataclass_fields():
    got = dataclass_overrides(FusionConfig, ["range_power=1", "grow_only_sides=('handrail',)"])
    assert got == {"range_power": 1, "grow_only_sides": ("handrail",)}
    assert dataclass_overrides(FusionConfig, []) == {}


@pytest.mark.parametrize("item, message", [
    ("range_power", "expected FIELD=VALUE with a FusionConfig field"),
    ("no_such=1", "expected FIELD=VALUE with a FusionConfig field"),
    ("range_power=two", "'two' is not a Python literal"),
])
def test_overrides_name_the_bad_item(item, message):
    with pytest.raises(SystemExit, match=message):
        dataclass_overrides(FusionConfig, [item])
