"""`orbitsight generate` end to end: formats, determinism, COCO, resume, errors.

Recordings here are small (160x120, a few frames) so the file runs in seconds.
"""

import json

import cv2
import numpy as np
import pytest
from pycocotools.coco import COCO

import orbitsight.synth.generate as gen
from orbitsight.cli import main
from orbitsight.errors import OrbitsightError
from orbitsight.eval.coco_ap import coco_ap, gt_as_results
from orbitsight.io.recording import Recording
from orbitsight.synth.generate import GenerateOptions, generate

SMALL = dict(frames=3, image_size=(160, 120), progress=False)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "rec"
    generate(out, GenerateOptions(seed=11, depth=True, **SMALL))
    return out


def test_layout_follows_formats_md(recording):
    for name in ["rig.json", "telemetry.jsonl", "gt/coco.json", "gt/scene.json"]:
        assert (recording / name).is_file(), name
    for folder in ["left", "right", "depth", "gt/frames", "gt/instances", "gt/depth"]:
        assert len(list((recording / folder).iterdir())) == 3, folder
    rec = Recording(recording)
    assert rec.frames == [0, 1, 2] and rec.rig.image_size == (160, 120)
    assert rec.left(0).shape == (120, 160, 3) and rec.right(2).dtype == np.uint8
    lines = (recording / "telemetry.jsonl").read_text().splitlines()
    assert [json.loads(x)["frame"] for x in lines] == [0, 1, 2]
    # the camera moves smoothly: frame-to-frame steps are small but non-zero
    steps = np.diff([rec.T_world_cam(f)[:3, 3] for f in rec.frames], axis=0)
    assert np.all(np.linalg.norm(steps, axis=1) > 0)
    assert not list(recording.parent.glob(".*partial"))


def test_depth_folders_agree(recording):
    rec = Recording(recording)
    depth = rec.depth_m(1)
    gt = cv2.imread(str(recording / "gt/depth/000001.png"), cv2.IMREAD_UNCHANGED) * 1e-4
    valid = np.isfinite(depth) & (gt > 0)
    assert valid.sum() > 100
    np.testing.assert_allclose(depth[valid], gt[valid], atol=0.0006)


def test_masks_and_instances_agree(recording):
    from orbitsight.io.coco import decode_mask, mask_bbox

    rec = json.loads((recording / "gt/frames/000000.json").read_text())
    inst = cv2.imread(str(recording / "gt/instances/000000.png"), cv2.IMREAD_UNCHANGED)
    assert 1 <= len(rec["targets"]) <= 6
    for t in rec["targets"]:
        m = decode_mask(t["segmentation"])
        np.testing.assert_array_equal(m, inst == t["id"])
        assert t["area"] == m.sum() and t["bbox"] == mask_bbox(m)
        assert len(t["keypoints"]) == len(t["keypoints_cam"])
        np.testing.assert_allclose(
            np.asarray(t["T_world_obj"]),
            np.asarray(rec["T_world_cam"]) @ np.asarray(t["T_cam_obj"]), atol=1e-6)


def test_coco_file_scores_one_against_itself(recording):
    coco = COCO(str(recording / "gt" / "coco.json"))
    assert coco.getCatIds() == [1, 2, 3, 4, 5, 6]
    gt = json.loads((recording / "gt" / "coco.json").read_text())
    assert gt["annotations"], "no targets visible in the test recording"
    for iou_type in ("segm", "keypoints"):
        res = coco_ap(gt, gt_as_results(gt), iou_type)
        assert res["AP"] == pytest.approx(1.0), (iou_type, res)


def test_same_seed_same_recording(recording, tmp_path):
    again = tmp_path / "again"
    generate(again, GenerateOptions(seed=11, depth=True, workers=2, **SMALL))
    for rel in ["left/000002.png", "right/000000.png", "gt/frames/000001.json",
                "gt/coco.json", "telemetry.jsonl", "rig.json"]:
        assert (again / rel).read_bytes() == (recording / rel).read_bytes(), rel
    other = tmp_path / "other"
    generate(other, GenerateOptions(seed=12, **SMALL))
    assert (other / "left/000000.png").read_bytes() != (recording / "left/000000.png").read_bytes()


@pytest.mark.parametrize("workers", [1, 2])
def test_interrupted_run_looks_incomplete_then_resumes(recording, tmp_path, monkeypatch, workers):
    # With 2 workers this process renders too and always draws the first frame (the
    # helper takes a second to start), so its first frame fails; the helper's may land.
    out = tmp_path / "rec"
    real = gen._render_one
    calls = []
    fail_at = 2 if workers == 1 else 0

    def flaky(frame):
        if len(calls) == fail_at:
            raise KeyboardInterrupt
        calls.append(frame)
        return real(frame)

    monkeypatch.setattr(gen, "_render_one", flaky)
    with pytest.raises(KeyboardInterrupt):
        generate(out, GenerateOptions(seed=11, depth=True, workers=workers, **SMALL))
    import multiprocessing as mp

    assert not [p for p in mp.active_children() if p.name == "orbitsight-helper"]
    assert not out.exists()
    assert (tmp_path / ".rec.partial").is_dir()
    monkeypatch.setattr(gen, "_render_one", real)
    generate(out, GenerateOptions(seed=11, depth=True, **SMALL))
    assert not (tmp_path / ".rec.partial").exists()
    for rel in ["left/000002.png", "gt/coco.json", "telemetry.jsonl"]:
        assert (out / rel).read_bytes() == (recording / rel).read_bytes(), rel


def test_existing_output_is_kept(recording):
    before = (recording / "gt/coco.json").read_bytes()
    with pytest.raises(OrbitsightError, match="already exists"):
        generate(recording, GenerateOptions(seed=11, **SMALL))
    assert (recording / "gt/coco.json").read_bytes() == before


def test_shards_are_disjoint_and_reproducible(tmp_path):
    opts = dict(frames=1, image_size=(96, 72), progress=False, scenes=3, seed=5)
    a = generate(tmp_path / "ds", GenerateOptions(shard=(0, 2), **opts))
    b = generate(tmp_path / "ds", GenerateOptions(shard=(1, 2), **opts))
    assert [p.name for p in a] == ["scene_00000", "scene_00002"]
    assert [p.name for p in b] == ["scene_00001"]
    whole = generate(tmp_path / "whole", GenerateOptions(**opts))
    for p in whole:
        assert (p / "left/000000.png").read_bytes() == \
            (tmp_path / "ds" / p.name / "left/000000.png").read_bytes()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--frames", "0"], "--frames must be at least 1"),
        (["--shard", "3/2"], "shard 3/2"),
        (["--shard", "0/2"], "--scenes must be at least 2"),
        (["--size", "640by480"], "WIDTHxHEIGHT"),
        (["--baseline", "-1"], "positive number"),
        (["--workers", "0"], "--workers must be at least 1"),
    ],
)
def test_bad_arguments_give_one_clear_line(tmp_path, capsys, argv, message):
    try:
        rc = main(["generate", "--out", str(tmp_path / "x"), "--quiet", *argv])
    except SystemExit as e:  # argparse errors
        rc = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert message in err[-1]
    assert not (tmp_path / "x").exists()


def test_helpers_kept_across_recordings_give_the_same_dataset(tmp_path):
    # One set of helper processes serves every recording of a --scenes run: each
    # recording must come out as a one-process run makes it.
    opts = dict(frames=3, image_size=(160, 120), progress=False, scenes=3, seed=5)
    one = generate(tmp_path / "one", GenerateOptions(workers=1, **opts))
    two = generate(tmp_path / "two", GenerateOptions(workers=2, **opts))
    assert [p.name for p in one] == [p.name for p in two] == [
        "scene_00000", "scene_00001", "scene_00002"]
    for a, b in zip(one, two, strict=True):
        for rel in ["left/000000.png", "right/000002.png", "gt/frames/000001.json",
                    "gt/coco.json", "telemetry.jsonl"]:
            assert (a / rel).read_bytes() == (b / rel).read_bytes(), (a.name, rel)
    assert not list((tmp_path / "two").glob(".*partial"))


def test_helpers_that_cannot_start_do_not_hang_the_run(tmp_path):
    # A program read from stdin cannot be re-imported by the forkserver's children, so
    # no helper is started: this process renders every frame and says so.
    import subprocess
    import sys

    script = (
        "from orbitsight.synth.generate import GenerateOptions, generate\n"
        f"generate({str(tmp_path / 'rec')!r}, GenerateOptions(frames=3, scenes=2, seed=3, "
        "image_size=(96, 72), workers=2, progress=False))\n")
    # stderr to a file, not a pipe: a process left behind holding the pipe would make
    # subprocess.run wait for it even after the timeout.
    log = tmp_path / "stderr.txt"
    with open(log, "w") as err:
        run = subprocess.run([sys.executable, "-"], input=script.encode(), stdout=err,
                             stderr=err, timeout=240)
    stderr = log.read_text()
    assert run.returncode == 0, stderr[-2000:]
    assert "rendering in this process alone: helper processes cannot import" in stderr
    assert stderr.count("rendering in this process alone") == 1  # said once, not per scene
    for scene in ("scene_00000", "scene_00001"):
        assert len(list((tmp_path / "rec" / scene / "gt" / "frames").glob("*.json"))) == 3


def test_a_helper_that_dies_fails_the_run_at_once(tmp_path, monkeypatch):
    # The helper is killed (as the kernel's OOM killer would) right after drawing a
    # frame: the run must fail with a clear error as soon as this process has
    # rendered the rest, not wait for a frame that never comes.
    import multiprocessing as mp
    import os
    import signal
    import time

    real = gen._render_one
    killed = []

    def render_one(frame):
        if not killed:
            nxt = gen._W["shared"][0]
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not killed:
                with nxt.get_lock():  # the helper cannot be holding it while we do
                    if nxt.value >= 2:  # it drew frame 1 and is rendering it
                        for p in mp.active_children():
                            if p.name == "orbitsight-helper":
                                os.kill(p.pid, signal.SIGKILL)
                                killed.append(p.pid)
                time.sleep(0.01)
            assert killed, "the helper never drew a frame"
        return real(frame)

    monkeypatch.setattr(gen, "_render_one", render_one)
    t0 = time.monotonic()
    with pytest.raises(OrbitsightError, match="the helpers exited"):
        generate(tmp_path / "rec", GenerateOptions(seed=4, frames=4, image_size=(96, 72),
                                                   workers=2, progress=False))
    assert time.monotonic() - t0 < gen.HELPER_STALL_S
    assert not (tmp_path / "rec").exists()
    assert (tmp_path / ".rec.partial").is_dir()


def test_a_short_run_says_nothing_about_helpers_still_starting(tmp_path, capsys):
    # One small frame is done long before a helper could start: nothing failed, so
    # nothing is said.
    generate(tmp_path / "rec", GenerateOptions(seed=2, frames=2, image_size=(64, 48),
                                               workers=2, progress=False))
    assert "alone" not in capsys.readouterr().err
    assert len(list((tmp_path / "rec" / "gt" / "frames").glob("*.json"))) == 2


def test_a_helpers_error_is_raised_here(tmp_path):
    # A helper that fails (here: the scene file it loads is not a pickle) sends its
    # error back; this process raises it, with the helper's traceback as a note.
    import pickle
    import time

    from orbitsight.io.rig import default_rig

    (tmp_path / gen.SCENE_FILE).write_bytes(b"not a pickle")
    helpers = gen._Helpers(2)
    try:
        epoch = helpers.next_recording(default_rig(0.12, (96, 72)), tmp_path, False, [0, 1])
        deadline = time.monotonic() + 120
        with pytest.raises(pickle.UnpicklingError) as err:
            while time.monotonic() < deadline:
                helpers.check(epoch)
                time.sleep(0.02)
        assert any("in a helper process" in n for n in err.value.__notes__)
    finally:
        helpers.close()
    assert helpers.alive() == []


def test_helpers_load_open3d_without_its_plotly_viewer():
    # The helpers' boot module keeps dash out (half a second of every helper start);
    # Open3D must still import and cast rays with the stand-in in place.
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import orbitsight.synth._helper_boot\n"
        "import numpy as np, open3d as o3d\n"
        "assert 'dash' not in sys.modules and 'plotly' not in sys.modules\n"
        "rc = o3d.t.geometry.RaycastingScene()\n"
        "rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy("
        "o3d.geometry.TriangleMesh.create_box()))\n"
        "r = o3d.core.Tensor(np.array([[0.5, 0.5, -1, 0, 0, 1]], np.float32))\n"
        "print(rc.cast_rays(r)['t_hit'].numpy()[0])\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert float(run.stdout.split()[-1]) == pytest.approx(1.0)
