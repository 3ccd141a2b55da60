"""rig.json: round trip, the default rectified rig, and every calibration error."""

import json

import numpy as np
import pytest

from orbitsight.camera import pixel_rays, project
from orbitsight.errors import CalibrationError
from orbitsight.io.rig import default_rig, load_rig, rig_from_json


def test_default_rig_is_rectified_horizontal():
    rig = default_rig()
    assert rig.image_size == (640, 480)
    np.testing.assert_array_equal(rig.T_right_left[:3, :3], np.eye(3))
    np.testing.assert_allclose(rig.T_right_left[:3, 3], [-0.12, 0, 0])
    assert rig.baseline == pytest.approx(0.12)
    assert not rig.is_distorted
    # 60 degrees horizontal field of view
    assert 2 * np.degrees(np.arctan(320 / rig.K_left[0, 0])) == pytest.approx(60.0)


def test_round_trip(tmp_path):
    rig = default_rig(0.2, (320, 240), dist=(-0.1, 0.01, 0.0, 0.0, 0.0))
    rig.save(tmp_path / "rig.json")
    back = load_rig(tmp_path / "rig.json")
    for a, b in [(rig.K_left, back.K_left), (rig.dist_right, back.dist_right),
                 (rig.T_right_left, back.T_right_left)]:
        np.testing.assert_array_equal(a, b)
    assert back.image_size == (320, 240)


@pytest.mark.parametrize("dist", [None, (-0.12, 0.03, 0.0008, -0.0005, 0.0)])
def test_rays_and_projection_agree(dist):
    rig = default_rig(dist=dist)
    rays = pixel_rays(rig.K_left, rig.dist_left, rig.image_size)
    uv = project(rig.K_left, rig.dist_left, rays.reshape(-1, 3) * 1.7)
    u, v = np.meshgrid(np.arange(640.0), np.arange(480.0))
    np.testing.assert_allclose(uv, np.stack([u.ravel(), v.ravel()], 1), atol=1e-6)


def _good():
    return default_rig().to_json()


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.pop("left"), "missing field 'left'"),
        (lambda d: d.update(image_size=[640]), "image_size"),
        (lambda d: d["left"].update(K=[[1, 0], [0, 1]]), "left.K: expected shape"),
        (lambda d: d["right"]["K"][0].__setitem__(0, -5.0), "focal lengths must be positive"),
        (lambda d: d["left"]["K"][0].__setitem__(2, 5000.0), "principal point"),
        (lambda d: d["left"]["K"][1].__setitem__(1, float("nan")), "NaN"),
        (lambda d: d["left"].update(dist=[0.1, 0.2, 0.3]), "left.dist"),
        (lambda d: d["T_right_left"][0].__setitem__(0, 2.0), "not a proper rotation"),
        (lambda d: d.update(depth_scale=0), "depth_scale"),
    ],
)
def test_bad_calibration_is_named(tmp_path, mutate, message):
    data = _good()
    mutate(data)
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match=message) as err:
        load_rig(path)
    assert str(path) in str(err.value)


def test_missing_and_malformed_file(tmp_path):
    with pytest.raises(CalibrationError, match="no such file"):
        load_rig(tmp_path / "rig.json")
    (tmp_path / "rig.json").write_text("{ not json")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        load_rig(tmp_path / "rig.json")
    with pytest.raises(CalibrationError, match="expected a JSON object"):
        rig_from_json([1, 2])


def test_bad_default_arguments():
    with pytest.raises(CalibrationError, match="baseline"):
        default_rig(baseline=0)
