"""The map evaluation's target matching on hand-made truth: one to one means one map
object for one target, never one map object counted for two, and two alike targets
side by side, each mapped, are not each other's duplicates."""

from __future__ import annotations

import numpy as np

from orbitsight.catalog import get_template
from orbitsight.map.evaluate import _match_targets


def _pose(x: float) -> list:
    T = np.eye(4)
    T[0, 3] = x
    return T.tolist()


def _truth(xs: list[float]) -> dict:
    p = get_template("solar_panel").default_params()
    return {0: {"targets": [{"id": i + 1, "class": "solar_panel", "params": p,
                             "T_world_obj": _pose(x)} for i, x in enumerate(xs)]}}


def _objects(xs: list[float]) -> list[dict]:
    return [{"class": "solar_panel", "last_frame": 0, "T_world_obj": _pose(x)} for x in xs]


def test_one_to_one_asks_the_assignment_not_only_the_gates():
    gt = _truth([0.0, 0.3])  # two panels 30 cm apart: each gate (half the diagonal) holds both
    cls = {1: "solar_panel", 2: "solar_panel"}
    m = _match_targets(_objects([0.05]), [1, 2], gt, cls)
    assert m["counts"].tolist() == [1, 1]  # one map object in each gate...
    assert m["one"].tolist() == [True, False]  # ...which stands for the nearer panel only
    assert m["matched"].tolist() == [True, False] and not m["extra"].any()
    # two panels side by side, each mapped: no duplicates of each other
    m = _match_targets(_objects([0.05, 0.28]), [1, 2], gt, cls)
    assert m["counts"].tolist() == [2, 2] and m["one"].tolist() == [True, True]
    # one panel mapped twice: a duplicate, so not one to one
    m = _match_targets(_objects([0.02, 0.1]), [1], _truth([0.0]), {1: "solar_panel"})
    assert m["matched"].tolist() == [True] and m["extra"].tolist() == [True]
    assert m["one"].tolist() == [False]
    m = _match_targets(_objects([]), [1], _truth([0.0]), {1: "solar_panel"})
    assert m["one"].tolist() == [False] and m["matched"].tolist() == [False]
