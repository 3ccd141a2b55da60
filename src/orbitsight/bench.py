"""``make bench``: timing tables for the pipeline's stages on this machine.

Each benchmark returns a markdown table; the run prints them and rewrites the
bench block of docs/benchmarks.md (other sections, such as evaluation tables,
are kept) with the machine they ran on.  Tests never time anything.
"""

from __future__ import annotations

import os
import platform
import shutil
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path


def machine_line() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB RAM"
    except (OSError, ValueError, IndexError):
        pass
    return f"{cpu}, {os.cpu_count()} cores{mem}, Python {platform.python_version()}"


def bench_generation(frames: int = 40) -> str:
    """Generation speed at 640x480: both views, ground truth and PNG writing.

    Timed through ``generate``, as ``orbitsight generate`` runs it, in this process
    (the renderer already imported, its kernels loaded): one recording of ``frames``
    frames with 1 and with 2 workers, then a small dataset (4 recordings of
    ``frames // 2``) with 2 workers.
    The first 2-worker run includes starting the helpers' forkserver (its import of
    the renderer); the dataset run finds that server running, as every later recording
    of a ``--scenes`` run does.
    """
    import orbitsight.synth.render  # noqa: F401  (imports and compiled kernels: not timed)
    from orbitsight.synth.generate import GenerateOptions, generate

    runs = [("1 recording", 1, 1, frames, "helpers: none"),
            ("1 recording", 2, 1, frames, "helper server started in the run"),
            ("4 recordings", 2, 4, frames // 2, "helper server already running")]
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="orbitsight-bench-"))
    try:
        for k, (what, workers, scenes, n, note) in enumerate(runs):
            opts = GenerateOptions(frames=n, seed=1234, workers=workers, scenes=scenes,
                                   progress=False)
            t0 = time.perf_counter()
            generate(tmp / f"run{k}", opts)
            dt = time.perf_counter() - t0
            rows.append((what, workers, scenes * n, dt, scenes * n / dt, note))
            shutil.rmtree(tmp / f"run{k}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    lines = [
        "| job | workers | frames | wall time (s) | stereo frames/s | note |",
        "| --- | ---: | ---: | ---: | ---: | --- |",
    ]
    lines += [f"| {what} | {w} | {n} | {dt:.2f} | {fps:.2f} | {note} |"
              for what, w, n, dt, fps, note in rows]
    lines += ["", f"(Speed check of the machine in the same run: {ray_cast_reference_ms():.1f} ms "
              "for Open3D to cast the 307,200 primary rays of one view of the benchmark scene on "
              "one thread, best of 5. The VM's speed drifts by 10-15 %; this number moves with "
              "it, so runs can be compared.)"]
    return "\n".join(lines)


def ray_cast_reference_ms(repeats: int = 5) -> float:
    """Best time, ms, of one fixed ray cast: frame 1's left-view primary rays of the
    benchmark scene (seed 1234, 640x480), one thread.  The code path is Open3D's
    alone, so it only changes when the machine does."""
    import numpy as np
    import open3d.core as o3c

    from orbitsight.io.rig import default_rig
    from orbitsight.synth import kernels, render
    from orbitsight.synth.scene import SceneConfig, sample_scene

    rig = default_rig(image_size=(640, 480))
    scene = sample_scene(1234, SceneConfig(), 2, rig)
    T = scene.T_world_cam[1]
    rays, _ = kernels.primary_rays(render.camera_rays(rig.K_left, rig.dist_left, rig.image_size),
                                   T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32))
    rc = render._raycasting_scene(scene.objects, [ob.pose(scene.time(1)) for ob in scene.objects])
    rays = o3c.Tensor.from_numpy(rays)
    rc.cast_rays(rays, nthreads=1)  # builds the BVH
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        rc.cast_rays(rays, nthreads=1)
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best


def bench_depth_stage(frames: int = 20) -> str:
    from orbitsight.stereo.bench import bench_depth

    return bench_depth(frames=min(frames, 5))


def bench_stereo_accuracy(frames: int = 20) -> str:
    """Stage 1 accuracy: Middlebury Cones (ours vs OpenCV default, same run) and
    bad-1px on three generated scenes never used in tuning (seeds 90011-90013), with
    the default preset and with ``bm``."""
    from orbitsight.stereo.config import PRESETS
    from orbitsight.stereo.evaluate import (
        bad_pixel_rate_generated,
        middlebury_cones,
        table_generated,
        table_middlebury,
    )
    from orbitsight.synth.generate import GenerateOptions, generate_recording

    parts = ["Middlebury 2003 Cones, non-occluded pixels:", "", table_middlebury(
        middlebury_cones()), ""]
    rows = {}
    tmp = Path(tempfile.mkdtemp(prefix="orbitsight-bench-"))
    try:
        for seed in (90011, 90012, 90013):
            rec = generate_recording(tmp / f"s{seed}", seed,
                                     GenerateOptions(frames=1, seed=seed, progress=False))
            rows[f"seed {seed}"] = bad_pixel_rate_generated(rec)
            rows[f"seed {seed}, bm"] = bad_pixel_rate_generated(rec, PRESETS["bm"])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    parts += ["Generated recordings (targets: catalog objects' pixels with ground-truth depth; "
              "bad-1px over the valid ones; target 10 %):", "", table_generated(rows)]
    return "\n".join(parts)


def mincut_iou(recording: Path, oracle_cfg, cfg=None,
               stereo=None) -> tuple[int, float, float, float]:
    """(n, mean IoU of the detector's masks, after the min-cut, after the restore inside
    the fitted model) against the truth, the masks as `orbitsight run` makes them;
    ``cfg``: the MinCutConfig (None: the default); ``stereo``: the StereoConfig (None:
    the default preset)."""
    import numpy as np

    from orbitsight.detect.oracle import OracleDetector
    from orbitsight.io.recording import Recording
    from orbitsight.pipeline import PipelineConfig, process_frame
    from orbitsight.refine.mincut import MinCutConfig

    rec = Recording(recording)
    truth, degraded = OracleDetector(recording), OracleDetector(recording, oracle_cfg)
    pipe = PipelineConfig(mincut=cfg or MinCutConfig(), map=None,
                          **({} if stereo is None else {"stereo": stereo}))

    def iou(a, b):
        return (a & b).sum() / max((a | b).sum(), 1)

    rows = []
    for f in rec.frames:
        gt = {d.extra["gt_instance_id"]: d.mask for d in truth(f)}
        dets = degraded(f)
        res = process_frame(rec, f, lambda _frame, _image, dets=dets: dets, pipe)
        for det, cut, final in zip(dets, res.cut_masks, res.masks, strict=True):
            g = gt[det.extra["gt_instance_id"]]
            rows.append((iou(det.mask, g), iou(cut, g), iou(final, g)))
    before, after_cut, after = np.mean(rows, axis=0) if rows else (np.nan,) * 3
    return len(rows), float(before), float(after_cut), float(after)


def bench_mincut(frames: int = 20) -> str:
    """Mask IoU before and after the min-cut and after the restore inside the fitted
    model, clean and degraded oracle masks, stereo and sensor depth, on seed 90021
    (held out until the restore was built on it; docs/fitting.md section 2 has it on
    unseen seeds)."""
    from orbitsight.detect.oracle import DEGRADED, OracleConfig
    from orbitsight.synth.generate import GenerateOptions, generate_recording

    lines = ["| depth | masks | n | IoU before | after min-cut | after restore | change | target |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- |"]
    tmp = Path(tempfile.mkdtemp(prefix="orbitsight-bench-"))
    try:
        for label, depth in (("stereo", False), ("sensor", True)):
            rec = generate_recording(tmp / label, 90021, GenerateOptions(
                frames=min(frames, 4), seed=90021, depth=depth, progress=False))
            for name, cfg, target in (("clean", OracleConfig(), ">= -0.01"),
                                      ("degraded", DEGRADED, ">= +0.05")):
                n, b, c, a = mincut_iou(rec, cfg)
                lines.append(f"| {label} | {name} | {n} | {b:.3f} | {c:.3f} | {a:.3f} | "
                             f"{a - b:+.3f} | {target} |")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return "\n".join(lines)


def bench_pipeline(frames: int = 20) -> str:
    """Per-object times of stages 3-4 inside `orbitsight run` (degraded oracle) on a
    fresh generated RGB-D recording, so every visible object reaches the fit; stage 1
    has its own table."""
    import numpy as np

    from orbitsight.detect.oracle import DEGRADED, OracleDetector
    from orbitsight.io.results import read_frames_jsonl
    from orbitsight.pipeline import run_recording
    from orbitsight.synth.generate import GenerateOptions, generate_recording

    recs = []
    tmp = Path(tempfile.mkdtemp(prefix="orbitsight-bench-"))
    try:
        for seed in (101, 202, 303, 404):  # several scenes: one may show few keypoints
            rec = generate_recording(tmp / f"rec{seed}", seed,
                                     GenerateOptions(frames=2, seed=seed, depth=True,
                                                     progress=False))
            res = run_recording(rec, tmp / f"res{seed}", OracleDetector(rec, DEGRADED),
                                progress=False)
            recs += read_frames_jsonl(res / "frames.jsonl")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    fitted = [(d["refine"], d["fit"]) for r in recs for d in r["detection_timing_ms"]
              if d["detection"] in {o["detection"] for o in r["objects"]}]
    n_det = sum(len(r["detection_timing_ms"]) for r in recs)
    ref, fit = np.array(fitted).reshape(-1, 2).T
    lines = ["| stage | unit | median ms | target |", "| --- | --- | ---: | ---: |",
             f"| lift + min-cut | fitted object | {np.median(ref):.1f} | |",
             f"| pose + size fit | fitted object | {np.median(fit):.1f} | |",
             f"| min-cut + fit | fitted object | {np.median(ref + fit):.1f} | 10 |",
             "",
             f"({len(recs)} frames, {n_det} detections of which {len(fitted)} got a model; "
             "skipped detections are cheaper and left out)"]
    return "\n".join(lines)


def bench_map(frames: int = 20) -> str:
    """Stage 5 cost per frame: fusion (association and filtering), the residual layer's
    obstacles, the voxel map, on a fresh generated RGB-D recording with hull, targets and
    obstacles (seed 91009), degraded oracle detections."""
    import numpy as np

    from orbitsight.detect.oracle import DEGRADED, OracleDetector
    from orbitsight.io.recording import Recording
    from orbitsight.map import MapBuilder
    from orbitsight.pipeline import process_frame, update_map
    from orbitsight.synth.generate import GenerateOptions, generate_recording

    n = min(frames, 12)
    tmp = Path(tempfile.mkdtemp(prefix="orbitsight-bench-"))
    try:
        path = generate_recording(tmp / "rec", 91009, GenerateOptions(
            frames=n, seed=91009, depth=True, progress=False))
        rec, det = Recording(path), OracleDetector(path, DEGRADED)
        builder = MapBuilder(rec.rig.K_left, rec.rig.dist_left)
        rows = []
        for f in rec.frames:
            res = process_frame(rec, f, det)
            t = update_map(builder, rec, res)
            rows.append((t["fusion"], t["obstacles"], t["voxel"], len(res.objects),
                         len(builder.last.obstacles)))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    a = np.array(rows[1:])  # the first frame pays Open3D's import
    scene = builder.scene()
    names = ("association + filter", "obstacles (residual layer, planes, DBSCAN)",
             "voxel map integrate")
    lines = ["| step | median ms | max ms |", "| --- | ---: | ---: |"]
    lines += [f"| {name} | {np.median(a[:, i]):.1f} | {a[:, i].max():.1f} |"
              for i, name in enumerate(names)]
    total = a[:, :3].sum(axis=1)
    lines += [f"| **map, total** | {np.median(total):.1f} | {total.max():.1f} |", "",
              f"({len(a)} frames timed after the first; {np.mean(a[:, 3]):.1f} fitted objects "
              f"and {np.mean(a[:, 4]):.1f} obstacle clusters per frame; final map "
              f"{len(scene.objects)} objects, {len(scene.obstacles)} obstacles, "
              f"{builder.voxels.n_voxels} voxels of {builder.cfg.voxel.voxel_m * 100:.0f} cm)"]
    return "\n".join(lines)


def _bench_network(frames: int = 40) -> str:
    from orbitsight.net.bench import bench_network

    return bench_network(frames)


BENCHMARKS = {
    "Synthetic recording generation (640x480, both views + ground truth, "
    "including scene set-up, PNG writing and the COCO file)": bench_generation,
    "Stage 1, stereo depth (640x480, median ms per frame)": bench_depth_stage,
    "Stage 1 accuracy (same run)": bench_stereo_accuracy,
    "Stage 3, min-cut refinement: mask IoU against the truth (same run)": bench_mincut,
    "Stages 3-4 per object inside `orbitsight run` (sensor depth, degraded oracle)":
        bench_pipeline,
    "Stage 5, the map: cost per frame (640x480 sensor depth, degraded oracle)": bench_map,
    "Stage 2, the network: PyTorch eager, ONNX Runtime FP32 and INT8 (same frames)":
        _bench_network,
}


def replace_block(text: str, block: str, name: str = "bench") -> str:
    """Put ``block`` between the ``<!-- NAME:start/end -->`` markers, keeping the rest."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    wrapped = f"{start}\n{block}\n{end}"
    if start in text and end in text:
        head, rest = text.split(start, 1)
        return head + wrapped + rest.split(end, 1)[1]
    return (text.rstrip() + "\n\n" if text.strip() else "# Benchmarks\n\n") + wrapped + "\n"


def write_block(path: Path, block: str, name: str) -> None:
    """Rewrite one marked block of a markdown file (created if missing)."""
    path = Path(path)
    old = path.read_text() if path.exists() else ""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(replace_block(old, block, name))


def run_benchmarks(out_md: Path | None = None, frames: int = 40) -> str:
    """Run every benchmark, print its table, and rewrite the bench block of ``out_md``."""
    parts = [
        "Speed, written by `make bench` (`orbitsight bench --out docs/benchmarks.md`).",
        "",
        f"- machine: {machine_line()}",
        f"- date: {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}",
        "",
    ]
    for title, fn in BENCHMARKS.items():
        table = fn(frames)
        parts += [f"### {title}", "", table, ""]
        print(f"\n{title}\n{table}", flush=True)
    block = "\n".join(parts)
    if out_md is not None:
        write_block(out_md, block, "bench")
    return block
