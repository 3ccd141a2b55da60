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


def test_a_failed_run_leaves_the_earlier_runs_outputs_as_they_were(run, tmp_path):
    """A corrupt image in the second frame stops the run after the first frame was
    processed; the earlier run in the same folder keeps every file, points/ too."""
    import shutil

    from orbitsight.errors import RecordingError
    from orbitsight.pipeline import PipelineConfig

    rec, done = run
    out = tmp_path / "res"
    shutil.copytree(done, out)
    (out / "points" / "000000.npz").write_bytes(b"an earlier run's")  # not this run's bytes

    def snapshot():
        return {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*"))
                if p.is_file()}

    before = snapshot()
    assert any(str(p).startswith("points/") for p in before) and "scene.json" in map(str, before)
    bad = tmp_path / "rec"
    shutil.copytree(rec, bad)
    (bad / "left" / "000001.png").write_bytes(b"not a png")
    with pytest.raises(RecordingError, match="000001.png"):
        run_recording(bad, out, OracleDetector(bad), progress=False)
    assert snapshot() == before  # nothing added, nothing half-written

    # a failed run into a folder that did not exist leaves none behind
    fresh = tmp_path / "new" / "res"
    with pytest.raises(RecordingError, match="000001.png"):
        run_recording(bad, fresh, OracleDetector(bad), progress=False)
    assert not fresh.exists()

    # a run without the map removes the earlier run's map: it is not this run's
    from dataclasses import replace

    run_recording(rec, out, OracleDetector(rec), replace(PipelineConfig(), map=None),
                  frames=[0], progress=False)
    left = {str(p) for p in snapshot()}
    assert not left & {"scene.json", "scene.glb", "planning_scene.yaml", "scene.scene",
                       "occupancy.npz"}
    assert sorted(p for p in left if p.startswith("points/")) == ["points/000000.npz"]
    assert [f["frame"] for f in read_frames_jsonl(out / "frames.jsonl")] == [0]


def test_run_names_the_frames_a_recording_lacks_and_steps_over_them(run, tmp_path, capsys):
    import shutil

    from orbitsight.cli import main

    rec, _ = run
    gap = tmp_path / "rec"
    shutil.copytree(rec, gap)
    for view in ("left", "right", "depth"):
        (gap / view / "000000.png").unlink(missing_ok=True)
    assert main(["run", str(gap), "--out", str(tmp_path / "res"), "--detector", "oracle",
                 "--no-map", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"orbitsight: note: {gap / 'left'}: 1 of frames 0-1 missing (0), stepped over" in err
    assert [f["frame"] for f in read_frames_jsonl(tmp_path / "res" / "frames.jsonl")] == [1]


def test_run_every_kth_frame_processes_those_only(run, tmp_path, capsys):
    from orbitsight.cli import main

    rec, _ = run
    assert main(["run", str(rec), "--out", str(tmp_path / "res"), "--detector", "oracle",
                 "--no-map", "--every", "2", "--quiet"]) == 0
    assert [f["frame"] for f in read_frames_jsonl(tmp_path / "res" / "frames.jsonl")] == [0]
    assert main(["run", str(rec), "--out", str(tmp_path / "bad"), "--detector", "oracle",
                 "--every", "0", "--quiet"]) == 2
    assert "--every must be 1 or more, got 0" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_final_masks_are_the_cut_with_the_detectors_pixels_restored_inside_the_model(run):
    """The restore only adds the detector's own pixels to the cut's mask and trims only
    what the cut grew beyond that mask, and only where a model was fitted; without it
    the final masks are the cut's."""
    from dataclasses import replace

    from orbitsight.detect.oracle import DEGRADED
    from orbitsight.io.recording import Recording
    from orbitsight.pipeline import PipelineConfig, process_frame

    rec_dir, _ = run
    rec = Recording(rec_dir)
    det = OracleDetector(rec_dir, DEGRADED)
    res = process_frame(rec, 0, det, replace(PipelineConfig(), map=None))
    dets = det(0)
    fitted = {o.detection for o in res.objects}
    assert fitted and len(res.masks) == len(res.cut_masks) == len(dets)
    added = 0
    for i, (d, cut, final) in enumerate(zip(dets, res.cut_masks, res.masks, strict=True)):
        # the cut's pixels inside the detector's mask stay, and nothing is added
        # outside it: what the cut grew beyond it may be trimmed
        assert np.all(final[cut & d.mask]) and np.all(cut[final & ~d.mask])
        if i not in fitted:
            assert np.array_equal(final, cut)
        added += int((final & ~cut).sum())
    assert added > 0  # the degraded masks' cut drops some of the object's pixels
    off = process_frame(rec, 0, det, replace(PipelineConfig(), map=None, restore=None))
    for cut, final, cut_off in zip(res.cut_masks, off.masks, off.cut_masks, strict=True):
        assert np.array_equal(final, cut_off) and np.array_equal(cut_off, cut)


def test_the_map_takes_the_cuts_masks_not_the_restored_ones(run):
    from dataclasses import replace

    from orbitsight.detect.oracle import DEGRADED
    from orbitsight.io.recording import Recording
    from orbitsight.pipeline import PipelineConfig, process_frame, update_map

    rec_dir, _ = run
    rec = Recording(rec_dir)
    res = process_frame(rec, 0, OracleDetector(rec_dir, DEGRADED),
                        replace(PipelineConfig(), map=None))
    assert any((m != c).any() for m, c in zip(res.masks, res.cut_masks, strict=True))

    class Builder:
        def update(self, frame, T_world_cam, depth, target_masks, *rest):
            self.got = (frame, target_masks)
            return {}

    b = Builder()
    update_map(b, rec, res)
    assert b.got[0] == 0 and b.got[1] is res.cut_masks
