"""The ``orbitsight`` command.

Every user error (bad flag, missing file, bad calibration) ends in one line,
``orbitsight: error: ...``, and exit status 2; nothing already written is lost.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from orbitsight.errors import OrbitsightError


def _shard(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)/(\d+)", text)
    if not m:
        raise argparse.ArgumentTypeError(f"expected i/n (e.g. 0/4), got {text!r}")
    i, n = int(m.group(1)), int(m.group(2))
    if n < 1 or i >= n:
        raise argparse.ArgumentTypeError(f"shard {text}: need 0 <= i < n")
    return i, n


def _size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)x(\d+)", text)
    if not m:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT (e.g. 640x480), got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if w < 32 or h < 32 or w > 8192 or h > 8192:
        raise argparse.ArgumentTypeError(f"image size {text}: each side must be 32..8192")
    return w, h


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def _add_generate(sub) -> None:
    p = sub.add_parser("generate", help="make a synthetic stereo recording with ground truth",
                       description="Render a synthetic orbital stereo recording (formats.md) "
                       "with exact ground truth under OUT/gt/.")
    p.add_argument("--out", required=True, type=Path, help="recording folder to create")
    p.add_argument("--frames", type=int, default=30, help="frames per recording (default 30)")
    p.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    p.add_argument("--depth", action="store_true", help="also write depth/ like an RGB-D sensor")
    p.add_argument("--scenes", type=int, default=1,
                   help="number of recordings; above 1, OUT holds scene_NNNNN/ (default 1)")
    p.add_argument("--shard", type=_shard, default=(0, 1), metavar="I/N",
                   help="make only scenes s with s %% N == I (split across machines)")
    p.add_argument("--workers", type=int, default=1, help="parallel render processes")
    p.add_argument("--baseline", type=_positive_float, default=0.12, help="metres (default 0.12)")
    p.add_argument("--size", type=_size, default=(640, 480), metavar="WxH",
                   help="image size (default 640x480)")
    p.add_argument("--distortion", action="store_true",
                   help="random mild lens distortion, written into rig.json")
    p.add_argument("--moving", type=int, default=0, help="objects that move (default 0)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _run_generate(a) -> int:
    from orbitsight.synth.generate import GenerateOptions, generate

    opts = GenerateOptions(
        frames=a.frames, seed=a.seed, depth=a.depth, scenes=a.scenes, shard=a.shard,
        workers=a.workers, baseline=a.baseline, image_size=a.size, distortion=a.distortion,
        moving=a.moving, overwrite=a.overwrite, progress=not a.quiet,
    )
    for path in generate(a.out, opts):
        print(path)
        if a.moving:
            _note_moving(Path(path), a.moving)
    return 0


def _note_moving(path: Path, asked: int) -> None:
    """Say so when fewer objects move than ``--moving`` asked: only free-floating ones
    move, and only where a motion keeps them apart and in range."""
    scene = json.loads((path / "gt" / "scene.json").read_text())
    moving = sum(any(o.get("velocity_world", ())) or any(o.get("omega_world", ()))
                 for o in (*scene["targets"], *scene["obstacles"]))
    if moving < asked:
        print(f"orbitsight: note: {path}: {moving} object{'s' * (moving != 1)} move, not "
              f"{asked} (only free-floating ones move, where a motion keeps them apart and "
              "in range)", file=sys.stderr)


def _run_sheet(a) -> int:
    from orbitsight.viz import contact_sheet

    print(contact_sheet(a.recording, a.out, n=a.n))
    return 0


def _run_demo(a) -> int:
    from orbitsight.detect.oracle import DEGRADED, OracleDetector
    from orbitsight.eval.report import evaluate, format_report
    from orbitsight.net.runtime import DEFAULT_MODEL, NetworkDetector
    from orbitsight.pipeline import run_recording
    from orbitsight.synth.generate import GenerateOptions, generate
    from orbitsight.viz import contact_sheet, estimates_sheet

    out: Path = a.out
    rec = out / "recording"
    print("1/4 generating a synthetic stereo recording with ground truth", flush=True)
    generate(rec, GenerateOptions(frames=a.frames, seed=a.seed, workers=2, overwrite=True))
    sheet = contact_sheet(rec, out / "contact_sheet.png", n=6)
    runs = []   # (label, detector, results folder)
    if not a.oracle and DEFAULT_MODEL.is_file():
        runs.append(("the shipped network", NetworkDetector(), out / "results"))
    # The degraded oracle too: the shipped network is weak (its model card), and
    # this run shows stages 3-5 on detections of the quality they are built for.
    runs.append(("oracle detections with network-like noise", OracleDetector(rec, DEGRADED),
                 out / ("results-oracle" if runs else "results")))
    tables = []
    for n, (what, detector, res_dir) in enumerate(runs, 1):
        print(f"2/4 pipeline run {n}/{len(runs)}: stereo depth, {what}, min-cut, fitting, "
              "the map", flush=True)
        res = run_recording(rec, res_dir, detector)
        print("3/4 scoring against the ground truth", flush=True)
        tables.append(f"## {what} ({res.name}/)\n\n" + format_report(evaluate(rec, res)))
    (out / "eval.md").write_text("\n\n".join(tables) + "\n")
    print("4/4 drawing the fitted replacing models", flush=True)
    fitted = estimates_sheet(rec, res, out / "estimates.png", n=4)
    print("\n\n".join(tables))
    print(f"\nrecording:      {rec}")
    print(f"ground truth:   {rec / 'gt'}  (coco.json, frames/, instances/, depth/)")
    for what, _, res_dir in runs:
        print(f"results:        {res_dir}  ({what}: detections.json, frames.jsonl, "
              "scene.json, scene.glb, planning_scene.yaml, scene.scene, occupancy.npz)")
    print(f"contact sheet:  {sheet}")
    print(f"fitted models:  {fitted}  (from {res.name}/)")
    print(f"scores:         {out / 'eval.md'}")
    return 0


def _run_templates(a) -> int:
    from orbitsight.catalog import load_catalog, load_template

    templates = [load_template(p) for p in a.files] if a.files else list(load_catalog().values())
    for t in templates:
        params = ", ".join(f"{n} [{lo:g}, {hi:g}]" for n, (lo, hi) in t.param_ranges.items())
        print(f"{t.category_id} {t.name}: {len(t.part_names)} parts, "
              f"{len(t.keypoint_names)} keypoints, params {params}")
    return 0


STEREO_HELP = ("stereo matcher (docs/stereo.md): default, two SGBM passes with a "
               "mirrored left-right check; fast, one pass with OpenCV's own check, about "
               "half the time for a little less accuracy; bm, OpenCV's block matcher in "
               "one pass, about a third of the default's time (docs/benchmarks.md)")
STEREO_PRESETS = ["default", "fast", "bm"]


def _stereo_cfg(a):
    from orbitsight.stereo import PRESETS

    return PRESETS[a.stereo]


def _note_gaps(rec) -> None:
    note = rec.gap_note()
    if note:
        print(f"orbitsight: note: {note}", file=sys.stderr)


def _run_depth(a) -> int:
    from orbitsight.io.recording import Recording
    from orbitsight.stereo import run_depth

    _note_gaps(Recording(a.recording))
    print(run_depth(a.recording, a.out, _stereo_cfg(a), progress=not a.quiet,
                    overwrite=a.overwrite))
    return 0


def _detector(a, recording: Path):
    from orbitsight.io.recording import Recording

    _note_gaps(Recording(recording))  # a missing or malformed recording is named first
    if a.detector == "oracle":
        from orbitsight.detect.oracle import DEGRADED, OracleConfig, OracleDetector

        cfg = DEGRADED if a.degrade else OracleConfig()
        return OracleDetector(recording, cfg)
    from orbitsight.net.runtime import NetworkDetector

    return NetworkDetector(a.model)


def _frames_arg(a, recording: Path) -> list[int] | None:
    """The frames ``run`` processes: the first ``--max-frames``, every ``--every``-th."""
    if a.max_frames is None and a.every == 1:
        return None
    if a.max_frames is not None:
        frames = list(range(a.max_frames))
    else:
        from orbitsight.io.recording import Recording

        frames = Recording(recording).frames
    return list(frames)[:: a.every]


def _run_run(a) -> int:
    from orbitsight.fit import FitConfig
    from orbitsight.map import MapConfig
    from orbitsight.pipeline import PipelineConfig, run_recording

    if a.every < 1:
        raise OrbitsightError(f"--every must be 1 or more, got {a.every}")
    map_cfg = None if a.no_map else MapConfig(voxel_map=not a.no_voxel)
    fit = {"classes": FitConfig(), "all": FitConfig(cloud_only=True, cloud_only_sensor=True),
           "off": FitConfig(cloud_only=False, cloud_only_sensor=False)}[a.cloud_fit]
    cfg = PipelineConfig(stereo=_stereo_cfg(a), fit=fit, map=map_cfg)
    pairs = [(a.recording, a.out)]
    if not (a.recording / "rig.json").is_file() and any(a.recording.glob("scene_*/rig.json")):
        from orbitsight.eval.report import scene_pairs  # a folder of scenes: one run each

        pairs = scene_pairs(a.recording, a.out)
    detector = None
    for rec, out in pairs:
        if detector is None or a.detector == "oracle":  # the network loads once
            detector = _detector(a, rec)
        print(run_recording(rec, out, detector, cfg, frames=_frames_arg(a, rec),
                            progress=not a.quiet, lod=a.lod))
    return 0


def _run_eval(a) -> int:
    from orbitsight.eval.report import evaluate, format_report

    report = evaluate(a.recording, a.results)
    table = format_report(report)
    print(table)
    map_table = None
    if (a.results / "scene.json").is_file():  # the run wrote a map: score it too
        from orbitsight.map.evaluate import evaluate_map, format_map_report

        report["map"] = evaluate_map(a.recording, a.results)
        map_table = format_map_report(report["map"])
        print("\n" + map_table)
    if a.md:
        from datetime import UTC, datetime

        from orbitsight.bench import machine_line, write_block

        head = (f"`orbitsight eval {a.recording} {a.results}` ({a.label}), "
                f"{datetime.now(UTC).strftime('%Y-%m-%d')}, {machine_line()}\n\n")
        write_block(a.md, head + table, f"eval-{a.label}")
        if map_table is not None:
            write_block(a.md, head + map_table, f"map-{a.label}")
    if a.json:
        import json

        a.json.write_text(json.dumps(report, indent=2))
    return 0


def _need_torch(what: str) -> None:
    try:
        import torch  # noqa: F401
    except ImportError:
        raise OrbitsightError(f"{what} needs PyTorch: pip install -e '.[train]'") from None


def _run_train(a) -> int:
    _need_torch("orbitsight train")
    from orbitsight.net.train import TrainConfig, train

    cfg = TrainConfig(data=[str(d) for d in a.data], out=str(a.out),
                      val=str(a.val) if a.val else None, val_frames=a.val_frames,
                      epochs=a.epochs, batch=a.batch, lr=a.lr, seed=a.seed, workers=a.workers,
                      resume=not a.no_resume, max_steps=a.max_steps, threads=a.threads)
    print(train(cfg, progress=not a.quiet))
    return 0


def _run_export(a) -> int:
    if a.int8_from is None:
        _need_torch("orbitsight export")
        from orbitsight.net.export import export_onnx

        if a.checkpoint is None:
            raise OrbitsightError("export: give the checkpoint to export (best.pt)")
        print(export_onnx(a.checkpoint, a.out, torch_out=a.pt))
    if a.int8 is not None:
        from orbitsight.net.export import quantize_int8

        if not a.calib:
            raise OrbitsightError("--int8 needs --calib RECORDING (generated frames)")
        src = a.int8_from or a.out
        print(quantize_int8(src, a.int8, a.calib, frames=a.calib_frames))
    return 0


def _add_net(sub) -> None:
    p = sub.add_parser("train", help="train the network on generated recordings")
    p.add_argument("--data", type=Path, nargs="+", required=True,
                   help="recordings, or folders of scene_* recordings")
    p.add_argument("--out", type=Path, default=Path("runs/net"), help="run folder")
    p.add_argument("--val", type=Path, default=None, help="held-out recording scored each epoch")
    p.add_argument("--val-frames", type=int, default=40)
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=0,
                   help="data-loading processes (default 0: in the training process)")
    p.add_argument("--threads", type=int, default=0,
                   help="PyTorch CPU threads (default: PyTorch's choice)")
    p.add_argument("--max-steps", type=int, default=None, help="stop after N steps (smoke)")
    p.add_argument("--no-resume", action="store_true", help="ignore OUT/last.pt")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p = sub.add_parser("export", help="a training checkpoint to ONNX (and INT8)")
    p.add_argument("checkpoint", type=Path, nargs="?", help="best.pt or last.pt of a run")
    p.add_argument("--out", type=Path, required=True, help="FP32 ONNX file to write")
    p.add_argument("--pt", type=Path, default=None,
                   help="also write the bare PyTorch weights (for the eager benchmark)")
    p.add_argument("--int8", type=Path, default=None, help="also write a static INT8 model")
    p.add_argument("--int8-from", type=Path, default=None,
                   help="quantise this existing FP32 ONNX instead of exporting")
    p.add_argument("--calib", type=Path, nargs="*", default=[],
                   help="recordings whose frames calibrate INT8")
    p.add_argument("--calib-frames", type=int, default=64)


def _run_bench(a) -> int:
    from orbitsight.bench import run_benchmarks

    run_benchmarks(out_md=a.out, frames=a.frames)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="orbitsight", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _add_generate(sub)
    _add_net(sub)
    p = sub.add_parser("sheet", help="contact sheet of a recording with its ground truth")
    p.add_argument("recording", type=Path)
    p.add_argument("--out", type=Path, required=True, help="PNG to write")
    p.add_argument("-n", type=int, default=6, help="frames to show (default 6)")
    p = sub.add_parser("demo", help="a synthetic recording through the pipeline, with pictures")
    p.add_argument("--out", type=Path, default=Path("out/demo"))
    p.add_argument("--frames", type=int, default=12)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--oracle", action="store_true",
                   help="degraded ground truth instead of the network as the detector")
    p = sub.add_parser("templates", help="validate template files (default: the catalog)")
    p.add_argument("files", nargs="*", type=Path, help="template JSON files to check")
    p = sub.add_parser("depth", help="stereo depth of a recording, written as an RGB-D recording")
    p.add_argument("recording", type=Path)
    p.add_argument("--out", type=Path, required=True,
                   help="folder to write (depth/, left/, rig.json)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    p.add_argument("--stereo", choices=STEREO_PRESETS, default="default", help=STEREO_HELP)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p = sub.add_parser("run", help="the pipeline on a recording: detections.json, frames.jsonl")
    p.add_argument("recording", type=Path)
    p.add_argument("--out", type=Path, required=True, help="results folder")
    p.add_argument("--detector", choices=["oracle", "network"], default="network",
                   help="where the 2-D detections come from (default network)")
    p.add_argument("--model", type=Path, default=None,
                   help="network only: ONNX model (default the shipped one)")
    p.add_argument("--degrade", action="store_true",
                   help="oracle only: keypoint noise 2 px, degraded masks, dropped keypoints")
    p.add_argument("--cloud-fit", choices=["classes", "all", "off"], default="classes",
                   help="objects with fewer than 3 keypoints with depth: fit them from "
                   "their point cloud for the classes where that is reliable (default: "
                   "box, grapple fixture, handrail, fuel tank, and the antenna dish where "
                   "its cloud shows its face), for all classes, or skip them")
    p.add_argument("--stereo", choices=STEREO_PRESETS, default="default", help=STEREO_HELP)
    p.add_argument("--max-frames", type=int, default=None, help="process only the first N")
    p.add_argument("--every", type=int, default=1, metavar="K",
                   help="process every K-th frame only (default 1: all): a quick screen "
                   "of a change to stages 1-4 with --no-map and `orbitsight eval`; the map "
                   "sees the frames K apart")
    p.add_argument("--lod", type=int, choices=[0, 1, 2], default=2,
                   help="level of detail of the exported map's models (default 2)")
    p.add_argument("--no-map", action="store_true",
                   help="no map: skip fusion and obstacles, write no scene files")
    p.add_argument("--no-voxel", action="store_true",
                   help="map without the occupancy voxel map (free space)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p = sub.add_parser("eval", help="score a results folder against a recording's ground truth")
    p.add_argument("recording", type=Path)
    p.add_argument("results", type=Path)
    p.add_argument("--json", type=Path, default=None, help="also write the numbers as JSON")
    p.add_argument("--md", type=Path, default=None,
                   help="also write the table into a marked block of this markdown file")
    p.add_argument("--label", default="oracle", help="name of that block (default oracle)")
    p = sub.add_parser("bench", help="benchmarks; prints a table and writes it to --out")
    p.add_argument("--out", type=Path, default=None, help="markdown file to (re)write")
    p.add_argument("--frames", type=int, default=40, help="frames to time (default 40)")
    return parser


COMMANDS = {
    "generate": _run_generate, "sheet": _run_sheet, "demo": _run_demo,
    "templates": _run_templates, "depth": _run_depth, "run": _run_run, "eval": _run_eval,
    "bench": _run_bench, "train": _run_train, "export": _run_export,
}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except OrbitsightError as e:
        print(f"orbitsight: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("orbitsight: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
