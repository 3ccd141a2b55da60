"""OKS against pycocotools 2.0.11 on real COCO / OCHuman ground truth.

Data: /work/shared/data/coco (mmpose test annotations, Apache-2.0; fixtures and
reference numbers from make_fixture.py there).  Keypoint fixtures use the
COCO-17 person sigmas ("coco17 default" in pycocotools_reference.json).
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from orbitsight.eval.oks import (
    COCO17_SIGMAS,
    keypoint_permutations,
    oks,
    oks_matrix,
    oks_symmetric,
)

# ../shared/data beside the clone (CI has the same layout)
DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "coco"
REF_PATH = DATA / "fixtures" / "pycocotools_reference.json"
pytestmark = pytest.mark.skipif(not REF_PATH.is_file(), reason="shared COCO fixtures missing")

STATS_KP = ["AP", "AP50", "AP75", "APm", "APl", "AR", "AR50", "AR75", "ARm", "ARl"]
STATS_SEG = ["AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm",
             "ARl"]


def _ref() -> dict:
    return json.loads(REF_PATH.read_text())


KP_FILES = [k for k, v in (_ref().items() if REF_PATH.is_file() else ())
            if v["iouType"] == "keypoints"]
ALL_FILES = list(_ref()) if REF_PATH.is_file() else []


def _evaluate(fixture: str):
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    ref = _ref()[fixture]
    sig = ref.get("sigmas", "coco17 default")
    res = json.loads((DATA / "fixtures" / fixture).read_text())
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(DATA / ref["gt"]))
        dt = gt.loadRes(copy.deepcopy(res))
        ev = COCOeval(gt, dt, ref["iouType"])
        if ref["iouType"] == "keypoints" and sig != "coco17 default":
            ev.params.kpt_oks_sigmas = np.array(sig)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return ev, ref


@pytest.mark.parametrize("fixture", KP_FILES)
def test_oks_matrix_equals_compute_oks(fixture):
    ev, ref = _evaluate(fixture)
    assert np.allclose(ev.params.kpt_oks_sigmas, COCO17_SIGMAS)
    n_checked = 0
    for (img, cat), gts in ev._gts.items():
        dts = ev._dts[img, cat]
        if not gts or not dts:
            continue
        order = np.argsort([-d["score"] for d in dts], kind="mergesort")
        dts = [dts[i] for i in order][: ev.params.maxDets[-1]]
        mine = oks_matrix(
            np.array([d["keypoints"] for d in dts]).reshape(len(dts), -1, 3),
            np.array([g["keypoints"] for g in gts]).reshape(len(gts), -1, 3),
            [g["area"] for g in gts],
            ev.params.kpt_oks_sigmas,
            bboxes_gt=[g["bbox"] for g in gts],
        )
        theirs = np.asarray(ev.computeOks(img, cat))
        np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-9)
        np.testing.assert_allclose(mine, ref["oks_matrices_by_image"][str(img)], atol=1e-6)
        n_checked += 1
    assert n_checked == len(ref["oks_matrices_by_image"]) > 0


@pytest.mark.parametrize("fixture", ALL_FILES)
def test_reference_stats_reproduced(fixture):
    ev, ref = _evaluate(fixture)
    names = STATS_KP if ref["iouType"] == "keypoints" else STATS_SEG
    got = dict(zip(names, (round(float(x), 6) for x in ev.stats), strict=True))
    assert got == ref["stats"]


def test_no_visible_gt_keypoint_uses_the_grown_box():
    # coco fixture: image 40083 holds a ground truth with num_keypoints == 0
    ev, _ = _evaluate("coco_kp_noise02_results.json")
    gts = ev._gts[40083, 1]
    assert any(g["num_keypoints"] == 0 for g in gts)
    g = next(g for g in gts if g["num_keypoints"] == 0)
    x, y, w, h = g["bbox"]
    inside = np.tile([x + w / 2, y + h / 2, 1.0], (17, 1))
    assert oks(inside, g["keypoints"], g["area"], COCO17_SIGMAS, g["bbox"]) == 1.0
    with pytest.raises(ValueError, match="bboxes_gt"):
        oks(inside, g["keypoints"], g["area"], COCO17_SIGMAS)


def test_catalog_formula_by_hand():
    area, sigma, d = 400.0, 0.05, 3.0
    gt = np.array([[10.0, 10.0, 2], [20.0, 20.0, 2], [30.0, 30.0, 0]])
    dt = gt[:, :2] + np.array([[d, 0.0], [0.0, 0.0], [500.0, 500.0]])  # hidden kp ignored
    want = (math.exp(-d**2 / (2 * area * (2 * sigma) ** 2)) + 1.0) / 2
    assert oks(dt, gt, area) == pytest.approx(want, abs=1e-12)


def test_handrail_swap_takes_the_better_order():
    perms = keypoint_permutations("handrail")
    assert [p.tolist() for p in perms] == [[0, 1, 2, 3, 4], [1, 0, 3, 2, 4]]
    assert len(keypoint_permutations("solar_panel")) == 1   # pose-only symmetry
    gt = np.array([[0, 0, 2], [100, 0, 2], [0, -20, 2], [100, -20, 2], [50, -20, 2]], float)
    swapped = gt[[1, 0, 3, 2, 4], :2]
    assert oks(swapped, gt, 2000.0) < 0.5
    assert oks_symmetric(swapped, gt, 2000.0, perms) == pytest.approx(1.0)
    m = oks_matrix(swapped[None], gt[None], [2000.0], permutations=perms)
    assert m.shape == (1, 1) and m[0, 0] == pytest.approx(1.0)


def test_bad_shapes_are_clear():
    with pytest.raises(ValueError, match="kp_gt"):
        oks(np.zeros((3, 2)), np.zeros((3, 2)), 10.0)
    with pytest.raises(ValueError, match="sigmas"):
        oks(np.zeros((3, 2)), np.ones((3, 3)), 10.0, sigmas=[0.1, 0.1])
    assert oks_matrix(np.zeros((0, 3, 3)), np.ones((2, 3, 3)), [1.0, 1.0]).shape == (0, 2)
