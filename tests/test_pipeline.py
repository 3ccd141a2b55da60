"""The pipeline end to end on a small generated recording, and its scorer."""

import json

import numpy as np
import pytest
from pycocotools.coco import COCO

from orbitsight.detect.oracle import OracleDetector
from orbitsight.errors import OrbitsightError
from orbitsight.eval.report import evaluate, format_report
from orbitsight.io.results import read_frames_jsonl
from orbitsight.pipeline import run_recording
from orbitsight.synth.generate import GenerateOptions, generate


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("pipe")
    rec = generate(root / "rec", GenerateOptions(frames=2, seed=21, depth=True,
                                                 progress=False))[0]
    out = run_recording(rec, root / "res", OracleDetector(rec), progress=False)
    return rec, out


def test_outputs_follow_formats_md(run):
    rec, out = run
    dets = json.loads((out / "detections.json").read_text())
    frames = read_frames_jsonl(out / "frames.jsonl")
    assert [f["frame"] for f in frames] == [0, 1]
    coco = COCO(str(rec / "gt" / "coco.json"))
    res = coco.loadRes(dets)  # pycocotools reads the results file
    assert len(res.anns) == len(dets) > 0
    for f in frames:
        n = sum(d["image_id"] == f["frame"] for d in dets)
        used = {o["detection"] for o in f["objects"]} | {s["detection"] for s in f["skipped"]}
        assert used == set(range(n))  # every detection has an estimate or a reason
        assert set(f["timing_ms"]) >= {"depth", "network", "refine", "fit"}
        for o in f["objects"]:
            T_world = np.asarray(o["T_world_obj"])
            assert T_world.shape == (4, 4) and np.allclose(T_world[3], [0, 0, 0, 1])
            assert set(o["params"])  # the template's parameters


def test_clean_oracle_with_sensor_depth_scores_well(run):
    rec, out = run
    report = evaluate(rec, out)
    text = format_report(report)
    assert "mask AP" in text and "Chamfer model" in text
    assert report["mask_ap"]["AP"] > 0.8
    s = report["summary_all"]["all"]
    assert s["n"] >= 1
    assert s["rot_deg"] < 5 and s["trans_pct"] < 2
    assert s["chamfer_model_m"] < s["chamfer_direct_m"]


def test_refuses_to_write_into_the_recording(run):
    rec, _ = run
    with pytest.raises(OrbitsightError, match="must not be the recording"):
        run_recording(rec, rec, OracleDetector(rec), progress=False)
