"""scripts/disparity_bias.py: the signed sub-pixel error of stage 1's disparity by class."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest


def _script():
    spec = importlib.util.spec_from_file_location(
        "disparity_bias", Path(__file__).parents[2] / "scripts" / "disparity_bias.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_disparity_bias_is_sub_pixel_and_follows_the_config(eval_recordings, capsys):
    bias = _script()
    root = Path(eval_recordings[0])
    default = bias.disparity_errors(root, bias.StereoConfig(), step=1, inset=2.0)
    assert default, "no target pixels with depth"
    for cls, e in default.items():
        assert e.size > 0 and abs(float(e.mean())) < 1.0, cls  # errors over 3 px are out
    # another P1 gives other disparities, so the statistics follow --set
    other = bias.disparity_errors(root, bias.StereoConfig(p1_scale=2.0), step=1, inset=2.0)
    assert any(e.size != other[c].size or not (e == other[c]).all()
               for c, e in default.items() if c in other)
    assert bias.main([str(root), "--step", "1", "--inset", "2", "--set", "p1_scale=2.0"]) == 0
    out = capsys.readouterr().out
    assert "stereo p1_scale=2.0; 1 recordings" in out
    assert all(f"| {c} | {other[c].size} |" in out for c in other)


def test_disparity_bias_names_a_bad_override_and_a_folder_without_ground_truth(tmp_path,
                                                                              capsys):
    bias = _script()
    with pytest.raises(SystemExit, match="p1=4: expected FIELD=VALUE"):
        bias.main([str(tmp_path), "--set", "p1=4"])
    assert bias.main([str(tmp_path)]) == 1
    assert str(tmp_path) in capsys.readouterr().err
