"""`orbitsight run` / `eval` on a folder of scene_* recordings, and the
obstacle-reported-as-target count."""

import json

import numpy as np
import pytest

from orbitsight.cli import main
from orbitsight.eval.report import evaluate, format_report
from orbitsight.io.coco import encode_mask
from orbitsight.synth.generate import GenerateOptions, generate


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("scenes")
    generate(root / "rec", GenerateOptions(frames=1, scenes=2, seed=404, depth=True,
                                           progress=False))
    assert main(["run", str(root / "rec"), "--out", str(root / "res"), "--detector", "oracle",
                 "--no-map", "--quiet"]) == 0
    return root / "rec", root / "res"


def test_scenes_are_run_and_pooled(scenes):
    rec, res = scenes
    assert (res / "scene_00000" / "detections.json").is_file()
    assert (res / "scene_00001" / "frames.jsonl").is_file()
    report = evaluate(rec, res)
    assert report["frames"] == 2 and report["scenes"] == 2
    n_gt = sum(v["n_gt"] for v in report["mask_ap"]["per_class"].values())
    n_true = sum(len([t for t in json.loads(p.read_text())["targets"] if t["area"] > 0])
                 for p in rec.glob("scene_*/gt/frames/*.json"))
    assert n_gt == n_true
    assert report["mask_ap"]["AP50"] > 0.9     # clean oracle, refined masks
    assert report["obstacle_as_target_frames"] == 0
    assert "in 2 scenes" in format_report(report)


def test_a_detection_on_an_obstacle_is_counted(scenes, tmp_path):
    import shutil

    rec_src, res_src = scenes
    rec, res = tmp_path / "rec", tmp_path / "res"
    shutil.copytree(rec_src / "scene_00000", rec)
    shutil.copytree(res_src / "scene_00000", res)
    gt_path = rec / "gt" / "frames" / "000000.json"
    gt = json.loads(gt_path.read_text())
    mask = np.zeros((480, 640), bool)
    mask[400:460, 20:120] = True   # a made-up obstacle in a corner
    gt["obstacles"] = [{"id": 150, "kind": "debris", "area": int(mask.sum()),
                        "segmentation": encode_mask(mask)}]
    gt_path.write_text(json.dumps(gt))
    assert evaluate(rec, res)["obstacle_as_target_frames"] == 0
    dets = json.loads((res / "detections.json").read_text())
    dets.append({"image_id": 0, "category_id": 1, "score": 0.9, "bbox": [20, 400, 100, 60],
                 "segmentation": encode_mask(mask), "keypoints": [0.0] * 33})
    (res / "detections.json").write_text(json.dumps(dets))
    assert evaluate(rec, res)["obstacle_as_target_frames"] == 1
