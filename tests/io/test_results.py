"""frames.jsonl object records: the formats.md fields and the extras that say how a
model was measured."""

from __future__ import annotations

import json

import numpy as np

from orbitsight.io.results import object_record
from orbitsight.structures import ObjectEstimate


def _estimate(**extra) -> ObjectEstimate:
    return ObjectEstimate(class_name="antenna_dish", category_id=5, score=0.9,
                          params={"D": 0.7, "F": 0.425}, T_cam_obj=np.eye(4),
                          T_world_obj=np.eye(4), detection=2, residual_m=0.004, extra=extra)


def test_a_record_holds_the_formats_fields_and_is_json():
    rec = object_record(_estimate())
    assert set(rec) == {"class", "score", "detection", "params", "T_cam_obj", "T_world_obj",
                        "residual_m"}
    assert json.loads(json.dumps(rec)) == rec


def test_a_record_names_the_parameters_the_fit_did_not_measure_and_the_sides_unseen():
    rec = object_record(_estimate(rim=True, unmeasured=("F",)))
    assert rec["unmeasured"] == ["F"] and "open_sides" not in rec
    rec = object_record(_estimate(outline=True, open_sides=["-x"], unmeasured=("A",)))
    assert rec["open_sides"] == ["-x"] and rec["unmeasured"] == ["A"]
    rec = object_record(_estimate(unmeasured=("H",), guessed_sides=["-z"]))
    assert rec["guessed_sides"] == ["-z"] and "open_sides" not in rec
