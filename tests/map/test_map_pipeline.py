"""The map end to end: a tiny generated recording through `run_recording`, the scene
files, the map evaluation and `orbitsight eval`'s map table."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from orbitsight.cli import main
from orbitsight.detect.oracle import OracleDetector
from orbitsight.errors import OrbitsightError
from orbitsight.io.results import read_frames_jsonl
from orbitsight.map.evaluate import evaluate_map, format_map_report
from orbitsight.pipeline import PipelineConfig, run_recording
from orbitsight.synth.generate import GenerateOptions, generate

SCENE = {"n_targets": (2, 2), "n_obstacles": (1, 1), "p_occluder": 0.0}


def _script(name: str, monkeypatch=None):
    """scripts/NAME.py as a module (registered in sys.modules while the test runs when
    ``monkeypatch`` is given: a dataclass of the script looks its module up)."""
    import importlib.util
    import sys
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        name, Path(__file__).parents[2] / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    if monkeypatch is not None:
        monkeypatch.setitem(sys.modules, name, module)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    root = tmp_path_factory.mktemp("map")
    rec = generate(root / "rec", GenerateOptions(frames=3, seed=5, depth=True,
                                                 image_size=(320, 240), progress=False,
                                                 scene_overrides=SCENE))[0]
    out = run_recording(rec, root / "res", OracleDetector(rec), progress=False, lod=1)
    return rec, out


def test_run_writes_the_map_beside_the_per_frame_files(mapped):
    _, out = mapped
    for name in ("detections.json", "frames.jsonl", "scene.json", "scene.glb"):
        assert (out / name).is_file(), name
    frames = read_frames_jsonl(out / "frames.jsonl")
    assert all(set(f["timing_ms"]) == {"depth", "network", "refine", "fit", "map"}
               for f in frames)
    scene = json.loads((out / "scene.json").read_text())
    assert scene["frame_of_reference"] == "world" and scene["frames_processed"] == 3
    assert scene["lod"] == 1
    assert sorted((o["class"], o["observations"]) for o in scene["objects"]) == [
        ("fuel_tank", 3), ("handrail", 3)]
    assert len(scene["obstacles"]) >= 1
    ids = [o["id"] for o in scene["objects"] + scene["obstacles"]]
    assert len(ids) == len(set(ids))
    # the voxel map travels beside it, so a planner in another process has it too
    from orbitsight.map.export import read_scene
    from orbitsight.map.query import MapQuery

    back = read_scene(out / "scene.json")
    assert (out / "occupancy.npz").is_file() and back.free_space.n_voxels > 0
    assert len(back.free_space.occupied_points()) > 0
    q = MapQuery(back, lod=1, occupancy=True)
    assert np.isfinite(q.distance(np.zeros((1, 3)))).all()


def test_map_evaluation_finds_the_target_and_the_obstacle(mapped):
    rec, out = mapped
    r = evaluate_map(rec, out)
    assert r["mappable_targets"] == 2 and r["one_to_one"] == 2 and r["duplicates"] == 0
    assert sorted(t["class"] for t in r["targets"]) == ["fuel_tank", "handrail"]
    for t in r["targets"]:
        assert t["trans_m"] < 0.03 and t["rot_deg"] < 3, t
    assert r["obstacles_found_fraction"] == 1.0 and r["targets_as_obstacles"] == []
    # both targets are in view in every frame; with sensor depth stage 4 places both
    # (the tank from its cloud and the rays of its keypoints, docs/fitting.md section 7)
    assert r["workspace_targets"] == 2 and r["workspace_one_to_one"] == 2
    red = r["per_target_reduction"]["trans_m"]
    assert red == pytest.approx(float(np.median(
        [1 - t["trans_m"] / t["single_trans_m"] for t in r["targets"]])))
    text = format_map_report(r)
    assert "in the workspace mapped to exactly one map object | 2/2 (100 %)" in text
    assert "placed in ≥ 2 single frames (association alone) | 2/2 (100 %)" in text
    assert f"translation {100 * red:.0f} %" in text
    assert "workspace obstacles found | 1/1" in text


def test_a_target_stage_4_skips_counts_as_missed_not_as_out_of_scope(mapped, tmp_path):
    from orbitsight.fit import FitConfig

    rec, _ = mapped
    off = PipelineConfig(fit=FitConfig(cloud_only=False, cloud_only_sensor=False))
    out = run_recording(rec, tmp_path / "res", OracleDetector(rec), off, progress=False)
    r = evaluate_map(rec, out)
    # without the cloud-only fit only the handrail is placed; the tank, in view in
    # every frame, is a workspace target the map misses
    assert [t["class"] for t in r["targets"]] == ["handrail"]
    assert r["workspace_targets"] == 2 and r["workspace_one_to_one"] == 1
    text = format_map_report(r)
    assert "in the workspace mapped to exactly one map object | 1/2 (50 %)" in text
    assert "placed in ≥ 2 single frames (association alone) | 1/1 (100 %)" in text


def test_a_map_object_of_a_target_no_frame_placed_is_one_to_one_and_no_false_object(
        mapped, tmp_path):
    """A map object that only shells made (``Skip.shell``) stands for a workspace target
    with no single-frame estimate: it counts one-to-one over the workspace and is no
    map object without a target (it was, when the objects were matched to the targets
    placed in two frames only)."""
    import shutil

    rec, out = mapped
    res = tmp_path / "res"
    shutil.copytree(out, res)
    frames = read_frames_jsonl(res / "frames.jsonl")
    r = evaluate_map(rec, res)
    assert r["workspace_one_to_one"] == r["workspace_targets"] == 2
    tank = next(t for t in r["targets"] if t["class"] == "fuel_tank")["map_id"]
    # the tank's estimates are gone from frames.jsonl; its map object stays
    for f in frames:
        f["objects"] = [o for o in f["objects"] if o["class"] != "fuel_tank"]
    (res / "frames.jsonl").write_text("".join(json.dumps(f) + "\n" for f in frames))
    r = evaluate_map(rec, res)
    assert [t["class"] for t in r["targets"]] == ["handrail"]
    assert r["workspace_one_to_one"] == 2 and r["one_to_one"] == 1
    assert r["false_objects"] == 0, r["false_objects"]
    assert any(o["id"] == tank for o in json.loads((res / "scene.json").read_text())["objects"])


def test_an_obstacle_missed_just_under_its_lines_does_not_read_as_on_them(mapped):
    # f3997101's tool: 0.697 of its surface within 2 cm, IoU 0.22, not found, was shown
    # as "70 %" beside "no"; a missed obstacle's numbers are shown rounded down
    rec, out = mapped
    r = evaluate_map(rec, out)
    row = dict(r["obstacles"][0], best_iou=0.2996, coverage=0.697, found=False)
    hit = dict(row, id=row["id"] + 1, coverage=0.704, found=True)
    text = format_map_report(dict(r, obstacles=[row, hit]))
    assert f"| {row['id']} | {row['kind']} | {row['frames_seen']} | 0.29 | 69 % | no |" in text
    assert f"| {hit['id']} | {hit['kind']} | {hit['frames_seen']} | 0.30 | 70 % | yes |" in text


def test_eval_command_prints_and_writes_the_map_table(mapped, tmp_path, capsys):
    rec, out = mapped
    md = tmp_path / "bench.md"
    assert main(["eval", str(rec), str(out), "--md", str(md), "--label", "t"]) == 0
    printed = capsys.readouterr().out
    assert "map: 3 frames" in printed and "mask AP" in printed
    text = md.read_text()
    assert "<!-- map-t:start -->" in text and "<!-- eval-t:start -->" in text


def test_no_map_writes_no_scene_and_a_bad_lod_is_refused(mapped, tmp_path):
    rec, _ = mapped
    out = run_recording(rec, tmp_path / "nomap", OracleDetector(rec),
                        replace(PipelineConfig(), map=None), frames=[0], progress=False)
    assert not (out / "scene.json").exists()
    assert "map" not in read_frames_jsonl(out / "frames.jsonl")[0]["timing_ms"]
    with pytest.raises(OrbitsightError, match="lod must be 0, 1 or 2"):
        run_recording(rec, tmp_path / "bad", OracleDetector(rec), lod=3, progress=False)
    with pytest.raises(OrbitsightError, match="scene.json: no such file"):
        evaluate_map(rec, out)


def test_a_malformed_scene_is_named(mapped, tmp_path):
    rec, out = mapped
    bad = tmp_path / "bad"
    bad.mkdir()
    for name in ("frames.jsonl", "detections.json"):
        (bad / name).write_bytes((out / name).read_bytes())
    (bad / "scene.json").write_text('{"objects": {}, "obstacles": []}')
    with pytest.raises(OrbitsightError, match=r"scene.json: 'objects' must be a list"):
        evaluate_map(rec, bad)
    (bad / "scene.json").write_text("{not json")
    with pytest.raises(OrbitsightError, match="scene.json: not valid JSON"):
        evaluate_map(rec, bad)


def test_map_evaluation_counts_map_obstacles_on_no_true_obstacle(mapped, tmp_path):
    import shutil

    rec, out = mapped
    r = evaluate_map(rec, out)
    assert r["map_obstacles_on_obstacle"] >= 1
    assert r["map_obstacles_on_obstacle"] <= r["map_obstacles"]
    # a phantom: a cluster of points 1 m from anything in the scene
    fake = tmp_path / "fake"
    shutil.copytree(out, fake)
    scene = json.loads((fake / "scene.json").read_text())
    far = np.asarray(scene["obstacles"][0]["points"]).mean(axis=0) + [0.0, 0.0, 1.0]
    pts = far + np.random.default_rng(0).normal(0, 0.01, (50, 3))
    ghost = dict(scene["obstacles"][0], id=9999, points=pts.tolist())
    scene["obstacles"].append(ghost)
    (fake / "scene.json").write_text(json.dumps(scene))
    g = evaluate_map(rec, fake)
    assert g["map_obstacles"] == r["map_obstacles"] + 1
    assert g["map_obstacles_on_obstacle"] == r["map_obstacles_on_obstacle"]
    n = sum(len(o["points"]) for o in scene["obstacles"])
    assert g["map_obstacle_points_on_obstacle"] == pytest.approx(
        (r["map_obstacle_points_on_obstacle"] * (n - 50)) / n)
    line = (f"on a true obstacle (half their points within 2 cm) | "
            f"{r['map_obstacles_on_obstacle']}/{r['map_obstacles'] + 1}")
    assert line in format_map_report(g)


def test_map_totals_reads_the_checks_of_eval_reports(mapped, tmp_path, capsys, monkeypatch):
    """scripts/map_totals.py sums `orbitsight eval`'s map checks over runs; it parses the
    report text, so this ties it to the report's real format."""

    totals = _script("map_totals", monkeypatch)

    rec, out = mapped
    r = evaluate_map(rec, out)
    assert main(["eval", str(rec), str(out)]) == 0
    report = capsys.readouterr().out
    runs = tmp_path / "eval-map"
    runs.mkdir()
    (runs / "t_eval.txt").write_text(report)
    (runs / "td_eval.txt").write_text(report)  # its RGB-D twin, by name
    checks = totals.read_report(runs / "t_eval.txt")
    assert checks.one_to_one == (r["workspace_one_to_one"], r["workspace_targets"])
    found = sum(row["found"] for row in r["obstacles"])
    assert checks.obstacles == (found, len(r["obstacles"]))
    assert checks.targets_as_obstacles == len(r["targets_as_obstacles"]) == 0
    red = r["per_target_reduction"]  # the report rounds to whole per cent
    assert checks.fusion_obj == all(round(100 * red[k]) >= 30 for k in ("trans_m", "param_pct"))
    assert totals.main([str(runs)]) == 0
    table = capsys.readouterr().out
    assert "| RGB-D | 1 |" in table and "| both | 2 |" in table
    n, d = checks.one_to_one
    assert f"| {2 * n}/{2 * d} (" in table.splitlines()[-1]

    (runs / "x_eval.txt").write_text(report.split("map:")[0])  # no map table
    assert totals.main([str(runs)]) == 1
    assert "x_eval.txt: no map table" in capsys.readouterr().err


def test_obstacle_visibility_bounds_the_maps_coverage(mapped, tmp_path, capsys):
    """scripts/obstacle_visibility.py: the share of an obstacle's surface the ground-truth
    depth shows in any frame bounds what the map covers of it (the map's points come from
    that depth here), and the script joins it with the run's map report."""

    vis = _script("obstacle_visibility")

    rec, out = mapped
    r = evaluate_map(rec, out)
    shown = vis.visible_surface(rec)
    assert len(shown) == len(r["obstacles"]) == 1
    for row in r["obstacles"]:
        kind, frames, share = shown[row["id"]]
        assert kind == row["kind"] and frames == 3
        assert 0.0 < share < 1.0  # seen from one side: never the whole surface
        assert row["coverage"] <= share + 0.02
    assert main(["eval", str(rec), str(out)]) == 0
    (tmp_path / f"{rec.name}_eval.txt").write_text(capsys.readouterr().out)
    assert vis.main([str(rec), "--reports", str(tmp_path)]) == 0
    table = capsys.readouterr().out
    row = r["obstacles"][0]
    found = "yes" if row["found"] else "no"
    assert (f"| {rec.name} | {row['id']} | {row['kind']} | 3 | {100 * share:.0f} % | "
            f"{row['best_iou']:.2f} | {100 * row['coverage']:.0f} % | {found} |") in table
    assert "| RGB-D |" not in table and "| stereo | 1 |" in table  # its twin has no report
    assert vis.main([str(tmp_path)]) == 1  # not a recording
    assert "no ground truth" in capsys.readouterr().err


def test_fusion_replay_of_frames_jsonl_gives_the_runs_map_objects(mapped, tmp_path, capsys):
    """scripts/fusion_replay.py screens fusion changes by feeding a run's frames.jsonl to
    ObjectFusion again: the replay must give the map objects the run wrote, and a
    fusion that associates differently must show as a differing run."""

    replay = _script("fusion_replay")

    _, out = mapped
    fusion, parts = replay.replay(out)
    scene = json.loads((out / "scene.json").read_text())
    got = sorted((o.class_name, o.observations, *np.round(o.T_world_obj[:3, 3], 4))
                 for o in fusion.objects())
    want = sorted((o["class"], o["observations"], *np.round(np.asarray(o["T_world_obj"])[:3, 3], 4))
                  for o in scene["objects"])
    assert got == want and len(got) >= 1
    n = sum(len(f["objects"]) + sum("shell" in s for s in f["skipped"])
            for f in read_frames_jsonl(out / "frames.jsonl"))
    assert len(parts["tracks"]) == len(parts["objects"]) == n

    assert replay.main([str(out)]) == 0
    (tmp_path / "a.json").write_text(capsys.readouterr().out)
    _, apart = replay.replay(out, replace(replay.FusionConfig(), gate_min_m=1e-6,
                                          gate_size_factor=1e-6, merge_duplicates=False))
    assert apart["tracks"] != parts["tracks"]  # every estimate its own track
    (tmp_path / "b.json").write_text(json.dumps({str(out): apart}))
    assert replay.main(["--compare", str(tmp_path / "a.json"), str(tmp_path / "a.json")]) == 0
    assert capsys.readouterr().out == ""
    assert replay.main(["--compare", str(tmp_path / "a.json"), str(tmp_path / "b.json")]) == 0
    assert capsys.readouterr().out == f"{out}: tracks and objects differ\n"
    assert replay.main([str(tmp_path)]) == 1
    assert "frames.jsonl: no such file" in capsys.readouterr().err


def test_fusion_replay_scores_a_replay_as_the_map_evaluation_does(mapped, tmp_path, capsys):
    """scripts/fusion_replay.py --score: the replay with the run's own FusionConfig scores
    as `evaluate_map` scores the run; an override changes the fused map; the recording
    is looked up beside the run (NAME for NAME_out)."""

    replay = _script("fusion_replay")

    rec, out = mapped
    want = evaluate_map(rec, out)
    got = replay.score(out, rec)
    # the same up to frames.jsonl's rounding (the report prints whole percent)
    for k in ("single", "fused"):
        assert got[k] == pytest.approx(want[k], rel=1e-4, nan_ok=True), k
    assert got["per_target_reduction"] == pytest.approx(want["per_target_reduction"],
                                                        abs=1e-3, nan_ok=True)
    assert got["one_to_one"] == want["one_to_one"]
    (tmp_path / "run").symlink_to(rec)
    (tmp_path / "run_out").symlink_to(out)
    assert replay.main(["--score", str(tmp_path / "run_out")]) == 0
    table = capsys.readouterr().out
    rw, obj = replay.gains(want)
    assert (f"| run | {1e3 * want['single']['trans_m']:.1f} → {1e3 * want['fused']['trans_m']:.1f}"
            in table)
    assert f"fusion gain met in {int(rw)} of 1 runs recording-wide, {int(obj)} per map" in table
    # one observation a track: nothing is averaged, so the fused map changes
    apart = replay.score(out, rec, replace(replay.FusionConfig(), min_observations=99))
    assert apart["map_objects"] == 0 < want["map_objects"]
    with pytest.raises(SystemExit, match="no_such_field=1"):
        replay.main(["--score", str(out), "--set", "no_such_field=1"])
    assert replay.main(["--score", str(out)]) == 1  # res has no recording "res" beside it
    assert "no recording" in capsys.readouterr().err


def test_fusion_replay_differs_lists_the_runs_a_fusion_change_moves(mapped, capsys):
    """scripts/fusion_replay.py --differs: an override equal to the default moves nothing,
    one that reweights the observations moves the fused estimates from some frame on."""

    replay = _script("fusion_replay")

    _, out = mapped
    same = replace(replay.FusionConfig(), range_power=replay.FusionConfig().range_power)
    assert replay.first_difference(out, same) == (None, 0)
    first, changed = replay.first_difference(out, replace(replay.FusionConfig(), range_power=0.0))
    frames = [f["frame"] for f in read_frames_jsonl(out / "frames.jsonl")]
    assert first in frames and changed >= 1
    assert replay.main(["--differs", str(out), "--set", "range_power=0"]) == 0
    assert capsys.readouterr().out == (f"{out}: differs after frame {first}; {changed} final "
                                       f"map objects differ\n1 of 1 runs differ\n")
    assert replay.main(["--differs", str(out), "--set", "range_power=2"]) == 0
    assert capsys.readouterr().out == "0 of 1 runs differ\n"
    with pytest.raises(SystemExit):
        replay.main(["--differs", str(out)])  # nothing to compare against


def test_placed_with_truth_pairs_each_placed_object_with_its_detections_target(mapped):
    """The analysis scripts' join (scripts/measured_by_track.py, param_by_keypoint.py):
    every placed object of the oracle run, with the true target its detection came
    from, and the class filter."""
    import json

    from orbitsight.io.results import placed_with_truth, read_frames_jsonl

    rec, out = mapped
    pairs = list(placed_with_truth(rec, out))
    placed = sum(len(f["objects"]) for f in read_frames_jsonl(out / "frames.jsonl"))
    assert placed > 0 and len(pairs) == placed  # the oracle's detections all name one
    for frame, o, t in pairs:
        gt = json.loads((rec / "gt" / "frames" / f"{frame['frame']:06d}.json").read_text())
        assert t in gt["targets"] and t["class"] == o["class"]
    cls = pairs[0][1]["class"]
    assert all(o["class"] == cls for _, o, _ in placed_with_truth(rec, out, cls))
    assert not list(placed_with_truth(rec, out, "no_such_class"))


def test_fit_time_by_class_counts_every_detection_of_the_run(mapped, capsys, monkeypatch):
    """scripts/fit_time_by_class.py reads `orbitsight run`'s per-detection timings: one
    row per placed class and one for the skipped, counting every detection once."""
    import sys

    from orbitsight.io.results import read_frames_jsonl

    script = _script("fit_time_by_class")
    _, out = mapped
    monkeypatch.setattr(sys, "argv", ["fit_time_by_class.py", str(out)])
    assert script.main() == 0
    rows = [line.split("|")[1:3] for line in capsys.readouterr().out.splitlines()
            if line.startswith("| ") and not line.startswith(("| class", "| ---"))]
    counts = {name.strip(): int(n) for name, n in rows}
    frames = read_frames_jsonl(out / "frames.jsonl")
    assert sum(counts.values()) == sum(len(f["detection_timing_ms"]) for f in frames)
    placed = {o["class"] for f in frames for o in f["objects"]}
    assert placed and placed <= set(counts)


def test_target_misses_names_each_target_not_mapped_one_to_one_and_why(mapped, tmp_path,
                                                                       capsys):
    """scripts/target_misses.py: a target whose map object is gone is 'not in the map',
    one with a second map object beside it 'duplicated', each with its detections' skip
    reasons read from frames.jsonl; a run that maps every target lists nothing."""
    import shutil

    from orbitsight.map.evaluate import workspace_targets

    script = _script("target_misses")

    rec, out = mapped
    rows = workspace_targets(rec, out)
    assert len(rows) == 2 and all(r["one_to_one"] and r["frames_placed"] == 3 for r in rows)
    runs = tmp_path / "runs"
    runs.mkdir()
    for name in ("a", "b", "c"):
        (runs / name).symlink_to(rec)
        shutil.copytree(out, runs / f"{name}_out")
    # a: the first map object dropped, and its target skipped in frame 0 instead
    scene = json.loads((out / "scene.json").read_text())
    gone = scene["objects"][0]
    (runs / "a_out" / "scene.json").write_text(json.dumps({**scene,
                                                           "objects": scene["objects"][1:]}))
    frames = read_frames_jsonl(out / "frames.jsonl")
    obj = next(o for o in frames[0]["objects"] if o["class"] == gone["class"])
    frames[0]["objects"].remove(obj)
    frames[0]["skipped"].append({"detection": obj["detection"],
                                 "reason": "too few points with depth (3 < 20)"})
    (runs / "a_out" / "frames.jsonl").write_text("".join(json.dumps(f) + "\n" for f in frames))
    # b: a second map object on the first one's place
    twin = {**gone, "id": 1 + max(o["id"] for o in scene["objects"] + scene["obstacles"])}
    (runs / "b_out" / "scene.json").write_text(json.dumps({**scene,
                                                           "objects": scene["objects"] + [twin]}))
    got = script.misses(runs)
    assert [(r["run"], r["class"], r["cause"], r["frames_placed"]) for r in got] == [
        ("a", gone["class"], "not in the map", 2), ("b", gone["class"], "duplicated", 3)]
    assert got[0]["reasons"] == [("too few points with depth (3 < 20)", 1)]
    assert got[1]["reasons"] == [] and got[1]["map_objects"] == 2

    assert script.main([str(runs)]) == 0
    text = capsys.readouterr().out
    assert (f"| a | {got[0]['target']} | {gone['class']} | 3 | 2 | not in the map | "
            "too few points with depth (3 < 20) (1) |") in text
    assert f"- {gone['class']}, duplicated: 1" in text
    assert script.main([str(tmp_path / "nowhere")]) == 1
    assert "no such folder" in capsys.readouterr().err


def test_fusion_replay_fuses_the_shells_of_skipped_detections(tmp_path):
    """A skipped detection's shell (``Skip.shell``: a solar panel seen with no keypoint,
    its hinge side a guess) is written in its ``skipped`` entry of frames.jsonl and fused
    by the map; the replay reads it there too, and its map object keeps the turn
    undecided."""
    from orbitsight.io.results import object_record
    from orbitsight.structures import ObjectEstimate

    replay = _script("fusion_replay")
    T = np.eye(4)
    T[:3, 3] = (0.2, 0.0, 2.0)
    lines = []
    for f in range(3):
        shell = ObjectEstimate("solar_panel", 2, 0.9, {"L": 1.2, "W": 0.7, "T": 0.03}, T, T, 0,
                               extra={"undecided": "hinge side"})
        lines.append({"frame": f, "time": 0.1 * f, "objects": [],
                      "skipped": [{"detection": 0, "reason": "no keypoint seen",
                                   "shell": object_record(shell)}], "timing_ms": {}})
    (tmp_path / "frames.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    assert lines[0]["skipped"][0]["shell"]["undecided"] == "hinge side"
    fusion, parts = replay.replay(tmp_path)
    (obj,) = fusion.objects()
    assert obj.undecided == "hinge side" and obj.observations == 3
    assert np.allclose(obj.T_world_obj, T) and parts["tracks"] == [0, 0, 0]
