"""Middlebury 2003 Cones (Scharstein & Szeliski, CVPR 2003), as vendored by CNES
Pandora (Apache-2.0), from ../shared/data: our matcher against OpenCV's default SGBM."""

from __future__ import annotations

from pathlib import Path

import pytest

from orbitsight.stereo.config import PRESETS
from orbitsight.stereo.evaluate import CONES, middlebury_cones, table_middlebury

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"

pytestmark = pytest.mark.skipif(
    not (DATA / CONES / "Cones_LEFT_GT.tif").is_file(),
    reason=f"Middlebury Cones not found at {DATA / CONES} (shared data beside the clone)",
)


def test_ours_beats_opencv_default_bad2():
    res = middlebury_cones(PRESETS["middlebury"], data_dir=DATA)
    print("\n" + table_middlebury(res))
    assert res["pixels"] > 100_000
    ours, ocv = res["ours"], res["opencv"]
    assert 0.0 < ocv["bad"] < 0.5, "OpenCV baseline out of its known range: data or API changed"
    assert ours["bad"] < ocv["bad"], f"ours {ours['bad']:.1%} vs OpenCV {ocv['bad']:.1%}"
    assert ours["density"] > 0.85


def test_domain_default_is_more_accurate_where_it_answers():
    """The default (sky-safe) config only needs the range override; it gives up
    density (invalid counts as bad) but its valid pixels are more accurate."""
    cfg = PRESETS["default"].replace(min_disparity=0, num_disparities=64)
    res = middlebury_cones(cfg, data_dir=DATA)
    print("\n" + table_middlebury(res))
    assert res["ours"]["bad_valid"] < res["opencv"]["bad_valid"]
