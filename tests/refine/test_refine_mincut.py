"""Min-cut refinement: degraded masks get better, clean masks stay, degenerate inputs."""

from __future__ import annotations

import numpy as np
import pytest
import scenes as S

from orbitsight.refine import lift_keypoints, refine_mask
from orbitsight.structures import DepthFrame, Detection


def _run(cls, seed, mode):
    fr, _, _ = S.scene(cls, seed)
    det = S.detection(fr, np.random.default_rng(seed), mask_mode=mode)
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth)
    return fr, det, refine_mask(det, depth, lifted)


# The background penalty is set for whole scenes (0.15 with an outside-mask prior):
# a lower weight keeps long parts far from the keypoints (a grapple shaft seen from
# the side) at the cost of this one case, a handrail whose mask bleeds onto the hull
# it stands on.  Measured: IoU 0.349 -> 0.758 (the penalty at 1.0 reached 0.99).
BLEED_CASES = [
    pytest.param(c, s, marks=pytest.mark.xfail(
        strict=True, reason="handrail bleeding onto its own hull: IoU 0.349 -> 0.758 < 0.95"))
    if (c, s) == ("handrail", 1) else (c, s)
    for c in S.CLASSES for s in (0, 1)
]


@pytest.mark.parametrize("cls, seed", BLEED_CASES)
def test_bleeding_mask_gets_better(cls, seed):
    fr, det, ref = _run(cls, seed, "bleed")
    true = fr.instances_left == 1
    before, after = S.iou(det.mask, true), S.iou(ref.mask, true)
    assert after > before + 0.05 and after > 0.95, (before, after)
    assert len(ref.points_cam) == int((ref.mask & np.isfinite(fr.depth_left)
                                       & (fr.depth_left > 0)).sum())


@pytest.mark.parametrize("cls", S.CLASSES)
@pytest.mark.parametrize("seed", [0, 1])
def test_clean_mask_is_kept(cls, seed):
    fr, det, ref = _run(cls, seed, "clean")
    true = fr.instances_left == 1
    assert S.iou(ref.mask, true) >= S.iou(det.mask, true) - 0.01


@pytest.mark.parametrize("cls", ["oru_box", "solar_panel", "fuel_tank"])
def test_eroded_and_shifted_masks_get_better(cls):
    for mode in ("erode", "shift"):
        fr, det, ref = _run(cls, 0, mode)
        true = fr.instances_left == 1
        assert S.iou(ref.mask, true) > S.iou(det.mask, true), mode


def test_noisy_depth_with_holes_still_improves():
    fr, _, _ = S.scene("oru_box", 1)
    rng = np.random.default_rng(3)
    det = S.detection(fr, rng, mask_mode="bleed")
    depth = S.depth_frame(fr.depth_left, rng, noise=0.002, holes=0.05)
    ref = refine_mask(det, depth, lift_keypoints(det, depth))
    true = fr.instances_left == 1
    assert S.iou(ref.mask, true) > S.iou(det.mask, true) + 0.05


def test_empty_mask_and_no_depth_give_empty_result():
    fr, det, _ = _run("handrail", 0, "clean")
    depth = S.depth_frame(fr.depth_left)
    lifted = lift_keypoints(det, depth)
    empty = Detection(6, "handrail", 1.0, np.zeros_like(det.mask), det.keypoints)
    ref = refine_mask(empty, depth, lifted)
    assert not ref.mask.any() and ref.points_cam.shape == (0, 3)
    nan = np.full(depth.depth.shape, np.nan, np.float32)
    blind = DepthFrame(depth=nan, points_cam=np.full((*nan.shape, 3), np.nan, np.float32))
    ref = refine_mask(det, blind, lift_keypoints(det, blind))
    assert not ref.mask.any() and ref.points_cam.shape == (0, 3)


def test_mask_without_depth_inside_a_valid_neighbourhood_is_empty():
    # depth everywhere except on the object (e.g. a textureless part): no seed exists
    z = np.full((40, 60), 1.5, np.float32)
    v, u = np.mgrid[0:40, 0:60].astype(np.float32)
    mask = np.zeros((40, 60), bool)
    mask[10:30, 20:40] = True
    z[mask] = np.nan
    pts = np.stack([(u - 30) * z / 500, (v - 20) * z / 500, z], axis=-1)
    depth = DepthFrame(depth=z, points_cam=pts)
    det = Detection(4, "grapple_fixture", 1.0, mask, np.zeros((6, 3)))
    ref = refine_mask(det, depth, lift_keypoints(det, depth))
    assert not ref.mask.any() and ref.points_cam.shape == (0, 3)


@pytest.mark.parametrize("cls", ["oru_box", "solar_panel", "fuel_tank"])
def test_stereo_holes_on_lit_faces_keep_their_label_and_the_dark_sky_is_cut(cls):
    # Stereo finds no depth on a textureless face: here a band across the object has
    # none, running out to the sky, which has no depth either.  Given the image, the
    # band's lit pixels keep the mask's label, and the mask's dilation into the black
    # sky is still cut; without the image the band is lost.
    import dataclasses

    from orbitsight.refine.mincut import MinCutConfig

    fr, _, _ = S.scene(cls, 0, neighbour=False)
    true = fr.instances_left == 1
    det = S.detection(fr, np.random.default_rng(0), mask_mode="dilate")
    ys, _ = np.nonzero(true)
    rows = np.arange(true.shape[0])[:, None]
    band = true & (np.abs(rows - np.median(ys)) < 0.15 * (ys.max() - ys.min()))
    depth = dataclasses.replace(S.depth_frame(np.where(band, 0.0, fr.depth_left)),
                                source="stereo")
    lifted = lift_keypoints(det, depth)
    cut_only = MinCutConfig(snap="off")  # the cut's rule alone (the snap follows it)
    with_image = refine_mask(det, depth, lifted, cut_only, image=fr.left_rgb)
    without = refine_mask(det, depth, lifted, cut_only)
    lit_band = band & (fr.left_rgb.max(axis=2) > 8)
    assert lit_band.sum() > 0.5 * band.sum() and with_image.mask[lit_band].all()
    # the dilation lies on the dark sky: the image keeps none of it
    assert not (with_image.mask & ~without.mask & ~true).any()
    assert S.iou(with_image.mask, true) > 0.95 > S.iou(without.mask, true)
    snapped = refine_mask(det, depth, lifted, image=fr.left_rgb)
    assert S.iou(snapped.mask, true) > 0.95
    # sensor depth: a hole is no return, so the image changes nothing
    sensor = S.depth_frame(np.where(band, 0.0, fr.depth_left))
    assert np.array_equal(refine_mask(det, sensor, lifted, image=fr.left_rgb).mask,
                          refine_mask(det, sensor, lifted).mask)


@pytest.mark.parametrize("source", ["stereo", "sensor"])
def test_an_image_of_another_size_is_refused(source):
    fr, _, _ = S.scene("oru_box", 0)
    det = S.detection(fr, np.random.default_rng(0), mask_mode="clean")
    import dataclasses

    depth = dataclasses.replace(S.depth_frame(fr.depth_left), source=source)
    with pytest.raises(ValueError, match="image shape"):
        refine_mask(det, depth, lift_keypoints(det, depth), image=fr.left_rgb[:-1])


def test_a_keypoint_on_a_part_apart_from_the_body_does_not_cut_the_body(tmp_path):
    # Generated scene seed 12, exact depth: the antenna dish's only confident keypoint
    # lies on its feed, which few core nodes are 3-D connected to.  Seeding just
    # those cut the clean mask down to IoU 0.04; the whole core must seed instead.
    from orbitsight.detect.oracle import OracleDetector
    from orbitsight.io.recording import Recording
    from orbitsight.stereo import depth_for_frame
    from orbitsight.synth.generate import GenerateOptions, generate_recording

    path = generate_recording(tmp_path / "rec", 12, GenerateOptions(frames=1, seed=12,
                                                                    depth=True, progress=False))
    rec = Recording(path)
    depth = depth_for_frame(rec, 0)
    dish = [d for d in OracleDetector(path)(0) if d.class_name == "antenna_dish"]
    assert len(dish) == 1
    det = dish[0]
    lifted = lift_keypoints(det, depth, K=rec.rig.K_left, dist=rec.rig.dist_left)
    assert lifted.valid.sum() == 1
    assert S.iou(refine_mask(det, depth, lifted).mask, det.mask) > 0.95



def test_the_rim_of_a_plate_on_a_receding_surface_keeps_its_label(tmp_path):
    # Generated scene seed 90021, exact depth: a grapple fixture's base plate lies on a
    # hull seen at a grazing angle, so over one graph stride the hull's depth changes
    # more than the plate is thick.  Labelling each pixel by the node nearest in depth
    # gave the plate's rim to the hull and the hull's edge to the plate (IoU 0.963,
    # 118 px lost); nearest in 3-D gives 0.978 and 84 px.
    from orbitsight.detect.oracle import OracleDetector
    from orbitsight.io.recording import Recording
    from orbitsight.stereo import depth_for_frame
    from orbitsight.synth.generate import GenerateOptions, generate_recording

    path = generate_recording(tmp_path / "rec", 90021, GenerateOptions(
        frames=1, seed=90021, depth=True, progress=False))
    rec = Recording(path)
    depth = depth_for_frame(rec, 0)
    det = max((d for d in OracleDetector(path)(0) if d.class_name == "grapple_fixture"),
              key=lambda d: d.mask.sum())
    lifted = lift_keypoints(det, depth, K=rec.rig.K_left, dist=rec.rig.dist_left)
    assert S.iou(refine_mask(det, depth, lifted).mask, det.mask) > 0.972


def test_a_part_cut_off_by_an_occluder_in_front_keeps_its_label(tmp_path):
    # Generated scene seed 13, stereo depth, clean mask: a handrail crosses in front
    # of a fuel tank whose one confident keypoint lies above it.  The tank below the
    # rail is not 3-D connected to the keypoint (the rail's edges have no stereo
    # depth), so only the part above seeded, and the cut took a third of the tank
    # (IoU 0.653); seeding a part that something in front cuts off keeps it.
    from dataclasses import replace

    from orbitsight.detect.oracle import OracleDetector
    from orbitsight.io.recording import Recording
    from orbitsight.refine.mincut import MinCutConfig
    from orbitsight.stereo import depth_for_frame
    from orbitsight.synth.generate import GenerateOptions, generate_recording

    path = generate_recording(tmp_path / "rec", 13, GenerateOptions(frames=1, seed=13,
                                                                    progress=False))
    rec = Recording(path)
    depth = depth_for_frame(rec, 0)
    (det,) = [d for d in OracleDetector(path)(0) if d.class_name == "fuel_tank"]
    lifted = lift_keypoints(det, depth, K=rec.rig.K_left, dist=rec.rig.dist_left)
    image = rec.left(0)
    assert S.iou(refine_mask(det, depth, lifted, image=image).mask, det.mask) > 0.9
    off = replace(MinCutConfig(), occluded_parts=False)
    assert S.iou(refine_mask(det, depth, lifted, off, image=image).mask, det.mask) < 0.7

def _square(h=80, w=90, box=(20, 60, 25, 70), level=180.0, noise=0.0, seed=0):
    grey = np.full((h, w), 20.0, np.float32)
    y0, y1, x0, x1 = box
    grey[y0:y1, x0:x1] = level
    if noise:
        grey += np.random.default_rng(seed).normal(0, noise, grey.shape).astype(np.float32)
    true = np.zeros((h, w), bool)
    true[y0:y1, x0:x1] = True
    return grey, true


@pytest.mark.parametrize("grow", [2, -2, 4])
def test_snap_moves_a_fattened_or_eroded_outline_onto_the_image_edge(grow):
    from orbitsight.refine.mincut import MinCutConfig, _snap_to_edges

    grey, true = _square(noise=4.0)
    y0, y1, x0, x1 = 20 - grow, 60 + grow, 25 - grow, 70 + grow
    label = np.zeros_like(true)
    label[y0:y1, x0:x1] = True
    region = np.ones_like(true)
    out = _snap_to_edges(label, region, grey, MinCutConfig())
    assert S.iou(label, true) < 0.93 and S.iou(out, true) > 0.99, (S.iou(label, true),
                                                                   S.iou(out, true))


def test_snap_leaves_labels_beyond_its_band_and_outside_the_region():
    import cv2

    from orbitsight.refine.mincut import MinCutConfig, _snap_to_edges

    grey, true = _square()
    label = np.zeros_like(true)
    label[10:70, 15:80] = True  # 10 px too large: the edge lies beyond the 5-px band
    region = np.ones_like(true)
    region[:, :20] = False
    out = _snap_to_edges(label, region, grey, MinCutConfig())
    lab8 = label.astype(np.uint8)
    d = np.where(label, cv2.distanceTransform(lab8, cv2.DIST_L2, 3),
                 cv2.distanceTransform(1 - lab8, cv2.DIST_L2, 3))
    far = d > MinCutConfig().snap_band_px + 1
    assert np.array_equal(out[far & region], label[far & region])
    assert not out[~region].any()
    assert S.iou(out, true) < 0.8  # the square's edge was out of reach


def test_snap_keeps_a_thin_part():
    from orbitsight.refine.mincut import MinCutConfig, _snap_to_edges

    grey = np.full((40, 80), 30.0, np.float32)  # no edge at all: only the labels speak
    label = np.zeros((40, 80), bool)
    label[18:22, 10:70] = True  # a 4-px bar
    out = _snap_to_edges(label, np.ones_like(label), grey, MinCutConfig())
    assert S.iou(out, label) > 0.9


def test_snap_runs_with_stereo_depth_only():
    from dataclasses import replace

    from orbitsight.refine.mincut import MinCutConfig

    fr, _, _ = S.scene("grapple_fixture", 0)
    det = S.detection(fr, np.random.default_rng(0), mask_mode="dilate")
    image = fr.left_rgb[..., ::-1]  # BGR, as Recording.left gives it
    for source in ("stereo", "sensor"):
        depth = replace(S.depth_frame(fr.depth_left), source=source)
        lifted = lift_keypoints(det, depth)
        on = refine_mask(det, depth, lifted, image=image)
        off = refine_mask(det, depth, lifted, replace(MinCutConfig(), snap="off"), image=image)
        assert np.array_equal(on.mask, off.mask) == (source == "sensor")
