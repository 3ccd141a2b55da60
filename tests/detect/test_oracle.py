"""The oracle detector: ground truth served as detections, degraded on request."""

import json

import numpy as np
import pytest

from orbitsight.detect.oracle import DEGRADED, OracleConfig, OracleDetector, degrade_mask
from orbitsight.errors import RecordingError
from orbitsight.io.coco import decode_mask
from orbitsight.synth.generate import GenerateOptions, generate


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("oracle") / "rec"
    generate(out, GenerateOptions(frames=1, seed=3, image_size=(320, 240), progress=False))
    return out


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_clean_oracle_is_the_ground_truth(recording):
    dets = OracleDetector(recording)(0)
    gt = json.loads((recording / "gt/frames/000000.json").read_text())
    big = [t for t in gt["targets"] if t["area"] >= 64]
    assert len(dets) == len(big) > 0
    for d, t in zip(dets, big, strict=True):
        assert d.extra["gt_instance_id"] == t["id"] and d.class_name == t["class"]
        np.testing.assert_array_equal(d.mask, decode_mask(t["segmentation"]))
        kp = np.asarray(t["keypoints"])
        vis = kp[:, 2] == 2
        np.testing.assert_array_equal(d.keypoints[:, 2], vis.astype(float))
        np.testing.assert_allclose(d.keypoints[vis, :2], kp[vis, :2])


def test_degraded_oracle_is_noisy_and_reproducible(recording):
    oracle = OracleDetector(recording, DEGRADED)
    a, b = oracle(0), oracle(0)
    clean = OracleDetector(recording)(0)
    for da, db, dc in zip(a, b, clean, strict=True):
        np.testing.assert_array_equal(da.mask, db.mask)
        np.testing.assert_array_equal(da.keypoints, db.keypoints)
        assert _iou(da.mask, dc.mask) < 1.0
        both = (da.keypoints[:, 2] > 0) & (dc.keypoints[:, 2] > 0)
        err = np.linalg.norm(da.keypoints[both, :2] - dc.keypoints[both, :2], axis=1)
        assert 0 < err.mean() < 6.0


@pytest.mark.parametrize("mode", ["erode", "dilate", "shift", "bleed"])
def test_mask_degradations(mode):
    m = np.zeros((60, 80), bool)
    m[20:40, 25:55] = True
    out = degrade_mask(m, mode, 3, np.random.default_rng(0))
    if mode == "erode":
        assert out.sum() < m.sum() and not (out & ~m).any()
    elif mode == "dilate":
        assert out.sum() > m.sum() and (out | m).sum() == out.sum()
    elif mode == "shift":
        assert abs(int(out.sum()) - int(m.sum())) <= 60 and _iou(out, m) < 0.9
    else:
        grown = out & ~m
        assert grown.any() and (out | m).sum() == out.sum()
        # one-sided: the spill lies on one side of the centroid
        ys, xs = np.nonzero(grown)
        assert min(abs(xs.mean() - 39.5), abs(ys.mean() - 29.5)) > 1.0


def test_errors(tmp_path):
    with pytest.raises(RecordingError, match="no ground truth here"):
        OracleDetector(tmp_path)
    with pytest.raises(ValueError, match="mask_mode"):
        OracleConfig(mask_mode="blur")
