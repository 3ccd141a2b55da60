"""Stereo depth on generated recordings: accuracy, sky, geometry, RGB-D output, errors."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from orbitsight.camera import pixel_rays
from orbitsight.errors import CalibrationError, OrbitsightError, RecordingError
from orbitsight.io.recording import Recording
from orbitsight.io.rig import Rig
from orbitsight.stereo import StereoConfig, compute_depth, depth_for_frame, run_depth
from orbitsight.stereo.evaluate import bad_pixel_rate_generated

#: The issue's target: bad-1px (disparity) over valid target pixels.
BAD1_TARGET = 0.10
#: Pixels this far (px) inside the sky are scored as sky: SGBM's edge fattening is excluded.
SKY_MARGIN_PX = 8
#: run_depth writes millimetres: rounding error is at most half of one.
MM_TOL_M = 1e-3


def _pooled(recordings, cfg=None):
    rows = [bad_pixel_rate_generated(r, cfg) for r in recordings]
    wv = [r["density_target"] * r["target_pixels"] for r in rows]
    bad = sum(r["bad_target"] * w for r, w in zip(rows, wv, strict=True)) / sum(wv)
    dens = sum(wv) / sum(r["target_pixels"] for r in rows)
    return bad, dens, rows


def _pooled_measured(eval_recordings, cfg=None):
    bad, dens, rows = _pooled(eval_recordings, cfg)
    print(f"bad-1px over valid target pixels {bad:.1%}, target density {dens:.1%}; per scene "
          + ", ".join(f"{r['bad_target']:.1%}@{r['density_target']:.0%}" for r in rows))
    return bad, dens


@pytest.mark.parametrize("preset", ["default", "bm"])
def test_bad1_on_targets_meets_issue_target(eval_recordings, preset):
    from orbitsight.stereo import PRESETS

    bad, dens = _pooled_measured(eval_recordings, PRESETS[preset])
    assert dens > 0.05, f"target density {dens:.1%}: the matcher returned (almost) nothing"
    assert bad <= BAD1_TARGET, f"bad-1px {bad:.1%} > {BAD1_TARGET:.0%} (density {dens:.1%})"


def test_block_matching_gives_the_sgbm_checks_the_same_kind_of_output(eval_recordings):
    """mode 'bm' goes through the same range, texture, edge and speckle checks: its valid
    pixels are accurate, and without the checks it returns more, worse pixels."""
    bm = StereoConfig(mode="bm", block_size=15, uniqueness_ratio=5, lr_check="internal")
    bad, dens, _ = _pooled(eval_recordings, bm)
    bare = bm.replace(texture_threshold=0.0, edge_margin_px=0, uniqueness_ratio=0,
                      speckle_window=0, lr_check="none")
    bad_bare, dens_bare, _ = _pooled(eval_recordings, bare)
    assert 0.2 < dens < dens_bare
    assert bad < 0.8 * bad_bare, f"checks: {bad:.1%} vs unchecked block matching {bad_bare:.1%}"


def test_checks_remove_wrong_disparities(eval_recordings):
    """The consistency, texture and edge checks must make valid pixels more accurate."""
    bad, dens, _ = _pooled(eval_recordings)
    raw = StereoConfig(lr_check="none", texture_threshold=0.0, edge_margin_px=0,
                       uniqueness_ratio=0, speckle_window=0)
    bad_raw, dens_raw, _ = _pooled(eval_recordings, raw)
    assert dens > 0.05
    assert bad < 0.8 * bad_raw, f"checks: {bad:.1%} vs unchecked SGBM {bad_raw:.1%}"
    assert dens < dens_raw


def _deep_sky(root, frame=0):
    inst = cv2.imread(str(root / "gt" / "instances" / f"{frame:06d}.png"), cv2.IMREAD_UNCHANGED)
    k = np.ones((2 * SKY_MARGIN_PX + 1,) * 2, np.uint8)
    return cv2.erode((inst == 0).astype(np.uint8), k) > 0


@pytest.mark.parametrize("preset", ["default", "fast", "bm"])
def test_black_sky_is_invalid(sky_recording, preset):
    from orbitsight.stereo import PRESETS

    rec = Recording(sky_recording)
    sky = _deep_sky(sky_recording)
    assert sky.sum() > 5000, "the fixture scene lost its sky"
    df = compute_depth(rec.left(0), rec.right(0), rec.rig, PRESETS[preset])
    assert np.isnan(df.depth[sky]).all()
    assert np.isnan(df.points_cam[sky]).all()
    # Without the texture mask the noisy sky does produce garbage: the mask matters.
    bare = compute_depth(rec.left(0), rec.right(0), rec.rig,
                         StereoConfig(texture_threshold=0.0, lr_check="none",
                                      uniqueness_ratio=0, speckle_window=0))
    assert np.isfinite(bare.depth[sky]).mean() > 0.05


@pytest.mark.parametrize("downscale", [1, 2])
def test_obstacle_layer_adds_the_depth_without_the_edge_band(sky_recording, downscale):
    from dataclasses import replace

    from orbitsight.stereo.evaluate import GT_DEPTH_SCALE

    rec = Recording(sky_recording)
    cfg = StereoConfig(downscale=downscale)
    plain = compute_depth(rec.left(0), rec.right(0), rec.rig, cfg)
    both = compute_depth(rec.left(0), rec.right(0), rec.rig, replace(cfg, obstacle_layer=True))
    assert plain.loose is None and both.loose is not None
    np.testing.assert_array_equal(both.depth, plain.depth)  # the default depth is untouched
    assert both.loose.valid.sum() > plain.valid.sum()
    # nothing from the range's far end, where a surface beyond it is matched
    f, b = rec.rig.K_left[0, 0], rec.rig.baseline
    lo, _ = cfg.disparity_range(f, b)
    assert np.nanmax(both.loose.depth) < f * b / (lo + cfg.obstacle_far_px - 0.5)
    if downscale == 1:  # still no sky (half resolution is not sky-safe, docs/stereo.md)
        assert np.isnan(both.loose.depth[_deep_sky(sky_recording)]).all()
    # denser, and still mostly right where the band had taken the depth away
    z_gt = cv2.imread(str(sky_recording / "gt" / "depth" / "000000.png"),
                      cv2.IMREAD_UNCHANGED) * GT_DEPTH_SCALE
    band = both.loose.valid & ~plain.valid & (z_gt > 0)
    assert np.median(np.abs(both.loose.depth[band] - z_gt[band])) < 0.02


def test_distorted_rig_depth_in_original_grid(distorted_recording):
    rec = Recording(distorted_recording)
    assert rec.rig.is_distorted
    df = compute_depth(rec.left(0), rec.right(0), rec.rig)
    h, w = rec.rig.height, rec.rig.width
    assert df.depth.shape == (h, w) and df.points_cam.shape == (h, w, 3)
    assert df.depth.dtype == np.float32 and df.points_cam.dtype == np.float32
    v = df.valid
    assert v.mean() > 0.05
    np.testing.assert_array_equal(np.isfinite(df.points_cam).all(-1), v)
    np.testing.assert_allclose(df.points_cam[..., 2][v], df.depth[v], rtol=1e-5)
    # Every point lies on its ORIGINAL pixel's ray (distortion included).
    rays = pixel_rays(rec.rig.K_left, rec.rig.dist_left, rec.rig.image_size)
    p = df.points_cam[v].astype(np.float64)
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    assert np.max(np.linalg.norm(p - rays[v], axis=1)) < 1e-4
    # And its depth matches the ground truth in the original grid.
    res = bad_pixel_rate_generated(distorted_recording, frames=[0])
    print("distorted rig:", res)
    assert res["bad_all"] < 0.15


def test_depth_for_frame_sensor_and_stereo(distorted_recording, tmp_path):
    rec = Recording(distorted_recording)
    assert depth_for_frame(rec, 0).source == "stereo"
    out = run_depth(distorted_recording, tmp_path / "rgbd", progress=False)
    sensor = depth_for_frame(Recording(out), 0)
    assert sensor.source == "sensor"
    v = sensor.valid
    np.testing.assert_allclose(sensor.points_cam[..., 2][v], sensor.depth[v], rtol=1e-5)


def test_run_depth_output_is_rgbd_recording(distorted_recording, tmp_path):
    out = run_depth(distorted_recording, tmp_path / "out", progress=False)
    assert not (tmp_path / ".out.partial").exists()
    src, rgbd = Recording(distorted_recording), Recording(out)
    assert rgbd.frames == src.frames and rgbd.has_depth
    assert json.loads((out / "rig.json").read_text())["depth_scale"] == 0.001
    assert (out / "telemetry.jsonl").read_bytes() == (
        distorted_recording / "telemetry.jsonl").read_bytes()
    for f in src.frames:
        assert (out / "left" / f"{f:06d}.png").read_bytes() == (
            distorted_recording / "left" / f"{f:06d}.png").read_bytes()
        ref = compute_depth(src.left(f), src.right(f), src.rig)
        got = rgbd.depth_m(f)
        np.testing.assert_array_equal(np.isfinite(got), ref.valid)
        assert np.nanmax(np.abs(got - ref.depth)) <= MM_TOL_M
    with pytest.raises(OrbitsightError, match="already exists"):
        run_depth(distorted_recording, out, progress=False)


# --- errors -------------------------------------------------------------------------------


def test_missing_right_image_names_the_file(sky_recording, tmp_path):
    rec_dir = tmp_path / "rec"
    shutil.copytree(sky_recording, rec_dir)
    (rec_dir / "right" / "000000.png").unlink()
    with pytest.raises(RecordingError, match=r"right/000000\.png"):
        depth_for_frame(Recording(rec_dir), 0)
    with pytest.raises(RecordingError, match=r"right/000000\.png"):
        run_depth(rec_dir, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists() and not (tmp_path / ".out.partial").exists()


def test_size_mismatch_is_clear(sky_recording):
    rec = Recording(sky_recording)
    left = rec.left(0)
    with pytest.raises(RecordingError, match="right image is 320x240 but the rig is 640x480"):
        compute_depth(left, np.zeros((240, 320), np.uint8), rec.rig)


def test_nan_image_is_clear(sky_recording):
    rec = Recording(sky_recording)
    bad = rec.right(0).astype(np.float32)
    bad[10, 10] = np.nan
    with pytest.raises(RecordingError, match="right image has 1 NaN pixels"):
        compute_depth(rec.left(0), bad, rec.rig)
    with pytest.raises(RecordingError, match="right image is missing"):
        compute_depth(rec.left(0), None, rec.rig)


def test_degenerate_rig_in_compute_depth(sky_recording):
    rec = Recording(sky_recording)
    r = rec.rig
    T = r.T_right_left.copy()
    T[:3, 3] = 0.0
    rig = Rig(r.image_size, r.K_left, r.dist_left, r.K_right, r.dist_right, T)
    with pytest.raises(CalibrationError, match="zero baseline"):
        compute_depth(rec.left(0), rec.right(0), rig)


def test_a_recording_whose_rig_cannot_be_rectified_names_its_rig_json(sky_recording, tmp_path):
    rec_dir = tmp_path / "rec"
    shutil.copytree(sky_recording, rec_dir)
    data = json.loads((rec_dir / "rig.json").read_text())
    data["T_right_left"] = np.eye(4).tolist()  # loads, but the cameras coincide
    (rec_dir / "rig.json").write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match=r"rig\.json: rig has a zero baseline") as err:
        depth_for_frame(Recording(rec_dir), 0)
    assert str(rec_dir / "rig.json") in str(err.value)


def test_config_rejects_bad_values():
    with pytest.raises(OrbitsightError, match="block_size"):
        StereoConfig(block_size=4)
    with pytest.raises(OrbitsightError, match="lr_check"):
        StereoConfig(lr_check="ximgproc")
    with pytest.raises(OrbitsightError, match="5-255 with mode 'bm'"):
        StereoConfig(mode="bm", block_size=3)
    with pytest.raises(OrbitsightError, match="mode must be one of"):
        StereoConfig(mode="census")


@pytest.mark.parametrize("preset", ["fast", "bm"])
def test_depth_command_takes_a_preset(distorted_recording, tmp_path, preset):
    from orbitsight.cli import main
    from orbitsight.stereo import PRESETS

    assert main(["depth", str(distorted_recording), "--out", str(tmp_path / preset),
                 "--stereo", preset, "--quiet"]) == 0
    src, rgbd = Recording(distorted_recording), Recording(tmp_path / preset)
    f = src.frames[0]
    chosen = compute_depth(src.left(f), src.right(f), src.rig, PRESETS[preset])
    default = compute_depth(src.left(f), src.right(f), src.rig)
    assert not np.array_equal(chosen.valid, default.valid)  # the presets differ here
    np.testing.assert_array_equal(np.isfinite(rgbd.depth_m(f)), chosen.valid)
