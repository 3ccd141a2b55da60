"""The run-time detector (ONNX Runtime): clear errors for bad images and bad model
files, and the shipped model's interface."""

import numpy as np
import pytest

from orbitsight.errors import OrbitsightError
from orbitsight.net.config import NetConfig
from orbitsight.net.runtime import DEFAULT_MODEL, ModelError, NetworkDetector, check_image

NET = NetConfig()


@pytest.mark.parametrize("image, message", [
    (np.zeros((480, 640, 3), np.float32), "uint8"),
    (np.zeros((480, 640, 4), np.uint8), r"\(H, W, 3\)"),
    (np.zeros((240, 320, 3), np.uint8), "320x240 but the model serves 640x480"),
    ([[0, 1]], "NumPy array"),
])
def test_bad_images_are_named(image, message):
    with pytest.raises(OrbitsightError, match=message):
        check_image(image, NET)


def test_grey_images_are_accepted():
    assert check_image(np.zeros((480, 640), np.uint8), NET).shape == (480, 640, 3)


def test_missing_model_file(tmp_path):
    with pytest.raises(ModelError, match="no such model file"):
        NetworkDetector(tmp_path / "nope.onnx")


def test_corrupt_model_file(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x08\x07 this is not a protobuf" * 10)
    with pytest.raises(ModelError, match="bad.onnx: not a loadable ONNX model"):
        NetworkDetector(bad)


def test_foreign_onnx_model_is_refused(tmp_path):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])
    model = helper.make_model(helper.make_graph([helper.make_node("Identity", ["x"], ["y"])],
                                                "g", [x], [y]),
                              opset_imports=[helper.make_opsetid("", 17)])
    path = tmp_path / "foreign.onnx"
    onnx.save(model, str(path))
    with pytest.raises(ModelError, match="not exported by `orbitsight export`"):
        NetworkDetector(path)


@pytest.mark.skipif(not DEFAULT_MODEL.is_file(), reason="no shipped model yet")
def test_shipped_model_detects_on_a_generated_frame(tiny_recording):
    from orbitsight.io.recording import Recording

    det = NetworkDetector()
    assert det.net.image_size == (640, 480)
    assert DEFAULT_MODEL.stat().st_size <= 20 * 2**20
    out = det(0, Recording(tiny_recording).left(0))
    for d in out:
        assert d.mask.shape == (480, 640) and d.mask.any()
        assert d.keypoints.shape == (NET.keypoint_counts[d.category_id - 1], 3)
        assert 0 <= d.score <= 1
