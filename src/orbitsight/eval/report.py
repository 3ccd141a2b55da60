"""``orbitsight eval RECORDING RESULTS``: one table scoring a run against ground truth.

Reads only files: the recording's ``gt/`` and the run's ``detections.json``,
``frames.jsonl`` and ``points/``, so any run written in the formats.md layout
can be scored.  Pose errors are computed in the left camera frame.
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from orbitsight.catalog import get_template
from orbitsight.errors import OrbitsightError
from orbitsight.eval.baselines import baseline_chamfers
from orbitsight.eval.coco_ap import coco_ap, pool_scenes
from orbitsight.eval.matching import match_frame
from orbitsight.eval.pose_error import (
    add_s,
    param_error_pct,
    rotation_error_deg,
    translation_error,
    translation_error_rel,
)
from orbitsight.eval.shape import model_chamfer, model_surface
from orbitsight.io.coco import decode_mask
from orbitsight.io.recording import frame_name, recording_dirs
from orbitsight.io.results import read_frames_jsonl

#: The issue's evaluation band of object distances (metres from the camera).
DISTANCE_RANGE_M = (0.4, 2.5)
#: Surface samples per model for Chamfer and ADD(-S).
N_SAMPLES = 1500


def _load(path: Path):
    if not path.is_file():
        raise OrbitsightError(f"{path}: no such file")
    try:
        if path.suffix == ".jsonl":
            return read_frames_jsonl(path)
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise OrbitsightError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None


def _subset(gt: dict, frames: set[int]) -> dict:
    return {**gt, "images": [i for i in gt["images"] if i["id"] in frames],
            "annotations": [a for a in gt["annotations"] if a["image_id"] in frames]}


def _object_errors(obj: dict, gt_t: dict, points: np.ndarray | None) -> dict:
    cls = gt_t["class"]
    tpl = get_template(cls)
    T_e = np.asarray(obj["T_cam_obj"], dtype=np.float64)
    T_g = np.asarray(gt_t["T_cam_obj"], dtype=np.float64)
    pts_obj = model_surface(cls, gt_t["params"], np.eye(4), 2, N_SAMPLES, 0)
    row = {
        "class": cls,
        "distance_m": float(np.linalg.norm(T_g[:3, 3])),
        "rot_deg": rotation_error_deg(T_e[:3, :3], T_g[:3, :3], tpl.symmetries),
        "trans_m": translation_error(T_e[:3, 3], T_g[:3, 3]),
        "trans_pct": 100 * translation_error_rel(T_e[:3, 3], T_g[:3, 3]),
        "adds_m": add_s(T_e[:3, :3], T_e[:3, 3], T_g[:3, :3], T_g[:3, 3], pts_obj,
                        tpl.symmetries),
        "param_pct": float(np.mean(list(param_error_pct(obj["params"], gt_t["params"],
                                                        cls).values()))),
        "chamfer_model_m": model_chamfer(cls, obj["params"], T_e, gt_t["params"], T_g,
                                         n=N_SAMPLES),
    }
    if points is not None and len(points) >= 10:
        b = baseline_chamfers(points.astype(np.float64), cls, gt_t["params"], T_g, N_SAMPLES)
        row["chamfer_direct_m"] = b["direct"]["chamfer"]
        row["chamfer_obb_m"] = b["obb"]["chamfer"]
    return row


def _score_recording(rec: Path, res: Path) -> dict:
    """The per-frame part of evaluate for one recording."""
    gt = _load(rec / "gt" / "coco.json")
    dets = _load(res / "detections.json")
    frames = _load(res / "frames.jsonl")
    done = {f["frame"] for f in frames}
    gt_sub = _subset(gt, done)
    by_frame: dict[int, list[dict]] = defaultdict(list)
    for d in dets:
        by_frame[d["image_id"]].append(d)

    rows, skipped, unmatched, obstacle_frames = [], Counter(), 0, 0
    for fr in frames:
        f = fr["frame"]
        gt_frame = _load(rec / "gt" / "frames" / frame_name(f).replace(".png", ".json"))
        fdets = [{**d, "mask": decode_mask(d["segmentation"]),
                  "extra": {"gt_instance_id": d.get("gt_instance_id")}} for d in by_frame[f]]
        targets = [t for t in gt_frame["targets"] if t["area"] > 0]
        m = match_frame(fdets, targets)
        det_to_gt = {p: targets[g] for p, g in m.pairs}
        obstacle_frames += _obstacle_as_target(fdets, det_to_gt, gt_frame)
        pts_file = res / "points" / frame_name(f).replace(".png", ".npz")
        pts = np.load(pts_file) if pts_file.is_file() else {}
        for s in fr.get("skipped", []):
            skipped[s["reason"]] += 1
        for obj in fr["objects"]:
            gt_t = det_to_gt.get(obj["detection"])
            if gt_t is None or gt_t["class"] != obj["class"]:
                unmatched += 1
                continue
            key = f"det_{obj['detection']}"
            rows.append(_object_errors(obj, gt_t, pts[key] if key in pts else None))
    return {"gt": gt_sub, "dets": dets, "rows": rows, "skipped": skipped,
            "unmatched": unmatched, "obstacle_frames": obstacle_frames, "frames": len(frames)}


def scene_pairs(recording: Path, results: Path) -> list[tuple[Path, Path]]:
    """(recording, results) pairs: the pair itself, or one per scene_* recording."""
    if (recording / "rig.json").is_file():
        return [(recording, results)]
    return [(s, results / s.name) for s in recording_dirs([recording])]


def evaluate(recording: str | Path, results: str | Path,
             distance_range: tuple[float, float] = DISTANCE_RANGE_M) -> dict:
    """Score a results folder; returns the numbers behind the table (JSON-ready).

    A folder of scene_* recordings is scored as one pool, its results read from
    the same scene_* names under ``results`` (as `orbitsight run` writes them)."""
    parts = [_score_recording(r, o) for r, o in scene_pairs(Path(recording), Path(results))]
    gt, dets = pool_scenes([(p["gt"], p["dets"]) for p in parts])
    rows = [r for p in parts for r in p["rows"]]
    lo, hi = distance_range
    in_band = [r for r in rows if lo <= r["distance_m"] <= hi]
    return {
        "frames": sum(p["frames"] for p in parts),
        "scenes": len(parts),
        "mask_ap": coco_ap(gt, dets, "segm"),
        "keypoint_ap": coco_ap(gt, dets, "keypoints"),
        "objects": rows,
        "summary_all": summarise(rows),
        "summary_band": summarise(in_band),
        "distance_range_m": list(distance_range),
        "skipped": dict(sum((p["skipped"] for p in parts), Counter())),
        "unmatched_estimates": sum(p["unmatched"] for p in parts),
        "obstacle_as_target_frames": sum(p["obstacle_frames"] for p in parts),
    }


#: A detection matched to no target is "an obstacle reported as a target" when
#: more than this fraction of its mask lies on ground-truth obstacle pixels.
OBSTACLE_OVERLAP = 0.5


def _obstacle_as_target(dets: list[dict], matched: dict, gt_frame: dict) -> bool:
    """Whether any unmatched detection of the frame lies mostly on an obstacle."""
    loose = [d for i, d in enumerate(dets) if i not in matched]
    if not loose or not gt_frame.get("obstacles"):
        return False
    obstacle = np.zeros_like(loose[0]["mask"])
    for o in gt_frame["obstacles"]:
        if o.get("area", 1) > 0:
            obstacle |= decode_mask(o["segmentation"])
    return any((d["mask"] & obstacle).sum() > OBSTACLE_OVERLAP * max(d["mask"].sum(), 1)
               for d in loose)


METRICS = ("rot_deg", "trans_pct", "param_pct", "adds_m", "chamfer_model_m",
           "chamfer_direct_m", "chamfer_obb_m")


def summarise(rows: list[dict]) -> dict:
    """Medians per class and over all rows."""
    groups = defaultdict(list)
    for r in rows:
        groups[r["class"]].append(r)
        groups["all"].append(r)
    out = {}
    for name, rs in groups.items():
        out[name] = {"n": len(rs)}
        for k in METRICS:
            v = [r[k] for r in rs if k in r and np.isfinite(r[k])]
            out[name][k] = float(np.median(v)) if v else float("nan")
    return out


def _fmt(v: float, scale: float = 1.0, digits: int = 2) -> str:
    return "–" if not np.isfinite(v) else f"{v * scale:.{digits}f}"


def format_report(report: dict) -> str:
    """The markdown tables `orbitsight eval` prints."""
    scenes = f" in {report['scenes']} scenes" if report.get("scenes", 1) > 1 else ""
    lines = [f"frames scored: {report['frames']}{scenes}", "",
             "| class | mask AP | mask AP50 | keypoint AP | GT instances |",
             "| --- | ---: | ---: | ---: | ---: |"]
    seg, kp = report["mask_ap"], report["keypoint_ap"]
    for name, v in seg["per_class"].items():
        k = kp["per_class"].get(name, {}).get("AP", float("nan"))
        lines.append(f"| {name} | {_fmt(v['AP'])} | {_fmt(v['AP50'])} | {_fmt(k)} | {v['n_gt']} |")
    lines.append(f"| **mean** | {_fmt(seg['AP'])} | {_fmt(seg['AP50'])} | {_fmt(kp['AP'])} | |")
    lo, hi = report["distance_range_m"]
    lines += ["", f"Pose and size, medians over objects {lo}–{hi} m from the camera "
              "(Chamfer: the fitted replacing model at lod 2, the observed points, and their "
              "oriented box, each to the true full model):", "",
              "| class | n | rot (°) | trans (% dist) | params (%) | ADD(-S) (mm) | "
              "Chamfer model (mm) | direct (mm) | OBB (mm) |",
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    summary = report["summary_band"]
    for name in sorted(summary, key=lambda n: (n == "all", n)):
        s = summary[name]
        label = "**all**" if name == "all" else name
        lines.append(
            f"| {label} | {s['n']} | {_fmt(s['rot_deg'])} | {_fmt(s['trans_pct'])} | "
            f"{_fmt(s['param_pct'])} | {_fmt(s['adds_m'], 1e3, 1)} | "
            f"{_fmt(s['chamfer_model_m'], 1e3, 1)} | {_fmt(s['chamfer_direct_m'], 1e3, 1)} | "
            f"{_fmt(s['chamfer_obb_m'], 1e3, 1)} |")
    n_all = report["summary_all"].get("all", {}).get("n", 0)
    n_obs = report.get("obstacle_as_target_frames", 0)
    lines += ["", f"frames with an obstacle reported as a target: {n_obs} of "
              f"{report['frames']} ({100 * n_obs / max(report['frames'], 1):.1f} %)"]
    lines += ["", f"objects with an estimate: {n_all} (all distances); "
              f"estimates without a matching target: {report['unmatched_estimates']}"]
    if report["skipped"]:
        reasons = ", ".join(f"{r}: {n}" for r, n in sorted(report["skipped"].items()))
        lines.append(f"skipped detections: {reasons}")
    return "\n".join(lines)
