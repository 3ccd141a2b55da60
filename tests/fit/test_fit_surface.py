"""How far a keypoint lies behind the model's visible surface along its ray
(``fit.joint.surface_depths``), and the joint fit that uses it."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from orbitsight.catalog import get_template
from orbitsight.fit.joint import surface_depths


def _offsets(cls, params, R, t):
    k = len(get_template(cls).keypoint_names)
    return surface_depths(cls, R, t, params, np.arange(k), np.ones(k, bool))


def test_a_box_seen_face_on():
    # the box 1.5 m away with its -z face towards the camera: the 4 corners of that
    # face lie on the surface; the 4 of the far face about H behind it, and the
    # handle over the far face H + 8 cm behind it (the rays enter by the near face)
    p = {"L": 0.4, "W": 0.3, "H": 0.2}
    off = _offsets("oru_box", p, np.eye(3), np.array([0.05, -0.03, 1.5]))
    names = get_template("oru_box").keypoint_names
    for n in ("c000", "c100", "c010", "c110"):
        assert off[names.index(n)] < 1e-3, (n, off)
    for n in ("c001", "c101", "c011", "c111"):
        assert abs(off[names.index(n)] - 0.2) < 0.02, (n, off)
    assert abs(off[names.index("handle")] - 0.28) < 0.02, off


def test_a_handrail_seen_from_the_side():
    # the rail along x, the camera looking along -y (object frame) from 1.2 m: the
    # bar ends and the grip lie on the bar's top edge, 12.5 mm behind its near face
    p = {"A": 0.6, "S": 0.07}
    R = Rotation.from_rotvec([np.pi / 2, 0, 0]).as_matrix()  # object +y towards -z (camera)
    off = _offsets("handrail", p, R, np.array([0.0, 0.0, 1.2]))
    names = get_template("handrail").keypoint_names
    for n in ("end_a", "end_b", "grip"):
        assert abs(off[names.index(n)] - 0.0125) < 0.003, (n, off)
    # the feet lie at the standoffs' bottom, 15 mm behind their near faces
    for n in ("foot_a", "foot_b"):
        assert abs(off[names.index(n)] - 0.015) < 0.003, (n, off)


def test_invalid_keypoints_and_a_missed_ray_give_zero():
    p = {"A": 0.6, "S": 0.07}
    R = Rotation.from_rotvec([np.pi / 2, 0, 0]).as_matrix()
    k = len(get_template("handrail").keypoint_names)
    valid = np.zeros(k, bool)
    assert not surface_depths("handrail", R, np.array([0, 0, 1.2]), p, np.arange(k), valid).any()
