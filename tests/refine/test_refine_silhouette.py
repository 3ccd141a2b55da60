"""The fitted model's silhouette, and the detector's pixels restored inside it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import scenes as S

from orbitsight.catalog import get_template
from orbitsight.refine.silhouette import RestoreConfig, model_silhouette, restore_in_model
from orbitsight.structures import ObjectEstimate


def _estimate(cls, params, T_cam_obj):
    tpl = get_template(cls)
    return ObjectEstimate(cls, tpl.category_id, 1.0, dict(params), T_cam_obj, T_cam_obj, 0)


@pytest.mark.parametrize("cls", S.CLASSES)
def test_the_silhouette_is_the_ray_cast_mask(cls):
    fr, params, T = S.scene(cls, 0, neighbour=False)
    model = get_template(cls).instantiate(params, lod=2)
    sil = model_silhouette(model, T, S.RIG.K_left, S.RIG.dist_left, fr.instances_left.shape)
    assert S.iou(sil, fr.instances_left == 1) > 0.98


def test_no_silhouette_for_a_model_reaching_behind_the_camera():
    _, params, T = S.scene("oru_box", 0, neighbour=False)
    T = T.copy()
    T[2, 3] = 0.1  # the box's far half is in front of the camera, its near half behind
    model = get_template("oru_box").instantiate(params, lod=2)
    assert model_silhouette(model, T, S.RIG.K_left, S.RIG.dist_left, (480, 640)) is None


def _patches(true):
    """Two disjoint 12 x 12 patches inside the true mask (rows of its bounding box)."""
    ys, xs = np.nonzero(true)
    cy, cx = int(np.median(ys)), int(np.median(xs))
    a = np.zeros_like(true)
    b = np.zeros_like(true)
    a[cy - 14:cy - 2, cx - 6:cx + 6] = True
    b[cy + 2:cy + 14, cx - 6:cx + 6] = True
    return a & true, b & true


def test_pixels_without_depth_or_on_the_surface_come_back_the_rest_stays_cut():
    fr, params, T = S.scene("oru_box", 0)
    true = fr.instances_left == 1
    hole, wrong = _patches(true)
    z = fr.depth_left.astype(np.float64).copy()
    z[hole] = 0.0                    # no depth: a stereo hole
    z[wrong] = z[wrong] + 0.4        # depth 40 cm behind the face: a wrong match
    depth = S.depth_frame(z)
    det = S.detection(fr, np.random.default_rng(0), mask_mode="bleed")
    spill = det.mask & ~true
    assert spill.sum() > 200 and (spill & (fr.instances_left == 2)).any()
    ys, xs = np.nonzero(true)
    on_face = np.zeros_like(true)
    on_face[ys[::7], xs[::7]] = True  # pixels with exact depth the cut dropped
    cut = true & ~hole & ~wrong & ~on_face
    out = restore_in_model(det.mask, cut, _estimate("oru_box", params, T), depth,
                           S.RIG.K_left, S.RIG.dist_left)
    assert np.all(out[cut])                       # nothing the cut kept is taken away
    assert np.all(out[hole])                      # no depth, inside the model
    assert out[on_face & ~hole & ~wrong].mean() > 0.98  # depth on the model's surface
    assert not out[wrong].any()                   # depth away from the surface
    near_outline = cv2.dilate(true.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert not out[spill & ~near_outline].any()   # the spill onto the sky and the box
    assert not out[spill & (fr.instances_left == 2)].any()


def test_an_occluder_in_front_inside_the_silhouette_stays_cut():
    fr, params, T = S.scene("solar_panel", 0, neighbour=False)
    true = fr.instances_left == 1
    band, _ = _patches(true)
    z = fr.depth_left.astype(np.float64).copy()
    z[band] -= 0.3  # something 30 cm nearer the camera covers the patch
    depth = S.depth_frame(z)
    out = restore_in_model(true, true & ~band, _estimate("solar_panel", params, T), depth,
                           S.RIG.K_left, S.RIG.dist_left)
    assert not out[band].any()
    looser = restore_in_model(true, true & ~band, _estimate("solar_panel", params, T), depth,
                              S.RIG.K_left, S.RIG.dist_left, RestoreConfig(near_m=0.5))
    assert looser[band].all()  # the tolerance is what keeps it out


def test_a_model_off_its_object_gives_back_nothing_outside_its_silhouette():
    fr, params, T = S.scene("grapple_fixture", 0, neighbour=False)
    true = fr.instances_left == 1
    depth = S.depth_frame(np.zeros_like(fr.depth_left))  # no depth anywhere
    T_off = T.copy()
    T_off[0, 3] += 1.0  # a metre to the side: its silhouette misses the mask
    out = restore_in_model(true, np.zeros_like(true), _estimate("grapple_fixture", params,
                                                                 T_off),
                           depth, S.RIG.K_left, S.RIG.dist_left)
    assert not out.any()


def test_masks_and_depth_of_other_sizes_are_refused():
    fr, params, T = S.scene("oru_box", 0, neighbour=False)
    true = fr.instances_left == 1
    depth = S.depth_frame(fr.depth_left)
    with pytest.raises(ValueError, match=r"refined mask \(10, 10\)"):
        restore_in_model(true, np.zeros((10, 10), bool), _estimate("oru_box", params, T),
                         depth, S.RIG.K_left, S.RIG.dist_left)


def test_what_the_cut_added_outside_the_detectors_mask_stays_only_inside_the_model():
    fr, params, T = S.scene("oru_box", 0)
    true = fr.instances_left == 1
    depth = S.depth_frame(fr.depth_left)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
    eroded = cv2.erode(true.astype(np.uint8), k).astype(bool)   # the detector's mask
    grown = cv2.dilate(true.astype(np.uint8), k).astype(bool)   # the cut, grown past it
    est = _estimate("oru_box", params, T)
    out = restore_in_model(eroded, grown, est, depth, S.RIG.K_left, S.RIG.dist_left)
    assert S.iou(out, true) > 0.99 > S.iou(grown, true) + 0.05  # the rim kept, the rest not
    kept = restore_in_model(eroded, grown, est, depth, S.RIG.K_left, S.RIG.dist_left,
                            RestoreConfig(trim=False))
    assert np.array_equal(kept, grown)
