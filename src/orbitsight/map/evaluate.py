"""The fused map scored against a generated recording's ground truth (issue 5's targets).

Reads only files: the recording's ``gt/`` (scene.json, frames/, obstacles/*.ply)
and the run's ``scene.json``, ``frames.jsonl`` and ``detections.json``.

- Fused against single-frame: median translation (world frame, m), rotation
  (symmetry-aware, degrees) and parameter (%) errors of the map objects against
  the medians over every single-frame estimate of the same recording.  A moving
  target's truth is its pose at the map object's last frame.
- Targets: a true target is in the workspace when it is visible (at least
  ``min_area_px`` pixels) in ``min_observations`` processed frames at a camera
  distance within the workspace range, and *mappable* when at least
  ``min_observations`` frames gave it an estimate.  Each should map to exactly one
  map object (same class, centre within max(0.1 m, half the model's diagonal)); the
  report counts both, so targets that stage 4 never places are counted as missed.
- Obstacles: a true obstacle is in the workspace when it is visible (at least
  ``min_area_px`` pixels) in ``min_observations`` processed frames at a camera
  distance within the workspace range; it is found when a map obstacle's oriented
  box has IoU >= 0.3 with its box, or >= 70 % of its surface is within 2 cm of
  obstacle points.  A map obstacle whose points mostly lie within 2 cm of a true
  target's surface is a target reported as an obstacle; one whose points mostly lie
  within 2 cm of a true obstacle's surface is on an obstacle (the rest, and the share of
  all map obstacle points near none, are the obstacle layer's false alarms: hull,
  targets' fringes, stereo's phantoms).
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from orbitsight.catalog import get_template
from orbitsight.errors import OrbitsightError
from orbitsight.eval.matching import match_frame
from orbitsight.eval.pose_error import param_error_pct, rotation_error_deg
from orbitsight.eval.shape import model_surface, sample_surface
from orbitsight.io.coco import decode_mask
from orbitsight.io.recording import frame_name
from orbitsight.io.results import read_frames_jsonl
from orbitsight.map.fusion import object_diagonal
from orbitsight.map.obstacle_map import oriented_box


@dataclass(frozen=True)
class MapEvalConfig:
    """Thresholds of the map evaluation (the issue's)."""

    min_observations: int = 2
    """Frames needed before a target or obstacle is expected in the map."""
    min_area_px: int = 100
    """Visible pixels for a target or obstacle to count as seen in a frame."""
    z_range_m: tuple[float, float] = (0.3, 3.5)
    """Workspace: camera distance of a target's or obstacle's centre."""
    box_iou: float = 0.3
    """Oriented-box IoU that finds an obstacle ..."""
    surface_fraction: float = 0.7
    """... or this share of its surface ..."""
    surface_m: float = 0.02
    """... within this distance of map obstacle points."""
    target_fraction: float = 0.5
    """A map obstacle with this share of points near a true target is that target."""
    obstacle_fraction: float = 0.5
    """A map obstacle with this share of points near a true obstacle's surface is on one
    (the precision of the obstacle layer: the rest are hull, targets or phantoms)."""
    samples: int = 2000
    """Surface samples per true model."""


def _load_json(path: Path):
    if not path.is_file():
        raise OrbitsightError(f"{path}: no such file")
    try:
        return read_frames_jsonl(path) if path.suffix == ".jsonl" else json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise OrbitsightError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None


def box_iou(T_a: np.ndarray, size_a: np.ndarray, T_b: np.ndarray, size_b: np.ndarray,
            n: int = 20000, seed: int = 0) -> float:
    """IoU of two oriented boxes ((4, 4) pose of the centre, (3,) sides), Monte Carlo."""
    rng = np.random.default_rng(seed)
    va, vb = float(np.prod(size_a)), float(np.prod(size_b))
    if va <= 0 or vb <= 0:
        return 0.0
    u = (rng.random((n, 3)) - 0.5) * size_a
    p = u @ T_a[:3, :3].T + T_a[:3, 3]
    q = (p - T_b[:3, 3]) @ T_b[:3, :3]
    inter = va * float(np.all(np.abs(q) <= np.asarray(size_b) / 2, axis=1).mean())
    return inter / (va + vb - inter)


def _gt_frames(rec: Path, frames: list[int]) -> dict[int, dict]:
    return {f: _load_json(rec / "gt" / "frames" / frame_name(f).replace(".png", ".json"))
            for f in frames}


def single_frame_errors(rec: Path, res: Path, gt_frames: dict[int, dict]) -> list[dict]:
    """Every single-frame estimate matched to its true target: errors, world frame."""
    frames = _load_json(res / "frames.jsonl")
    by_frame = defaultdict(list)
    for d in _load_json(res / "detections.json"):
        by_frame[d["image_id"]].append(d)
    rows = []
    for fr in frames:
        f = fr["frame"]
        targets = [t for t in gt_frames[f]["targets"] if t["area"] > 0]
        dets = [{**d, "mask": decode_mask(d["segmentation"]),
                 "extra": {"gt_instance_id": d.get("gt_instance_id")}} for d in by_frame[f]]
        m = match_frame(dets, targets)
        det_to_gt = {p: targets[g] for p, g in m.pairs}
        for obj in fr["objects"]:
            g = det_to_gt.get(obj["detection"])
            if g is None or g["class"] != obj["class"]:
                continue
            rows.append({"frame": f, "target": g["id"], **_errors(obj["class"], obj["params"],
                         np.asarray(obj["T_world_obj"]), g["params"],
                         np.asarray(g["T_world_obj"]))})
    return rows


def _errors(cls: str, params: dict, T: np.ndarray, params_gt: dict, T_gt: np.ndarray) -> dict:
    return {"trans_m": float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3])),
            "rot_deg": rotation_error_deg(T[:3, :3], T_gt[:3, :3], get_template(cls).symmetries),
            "param_pct": float(np.mean(list(param_error_pct(params, params_gt, cls).values())))}


def _truth_at(gt_frames: dict[int, dict], frame: int, key: str, oid: int) -> dict | None:
    fr = gt_frames.get(frame) or gt_frames[max(gt_frames)]
    return next((t for t in fr[key] if t["id"] == oid), None)


def _match_targets(objects: list[dict], mappable: list[int], gt_frames, cls_of) -> dict:
    """Map objects against true targets: counts within the gate and a 1:1 assignment."""
    C = np.full((len(mappable), len(objects)), np.inf)
    for i, tid in enumerate(mappable):
        for j, o in enumerate(objects):
            if o["class"] != cls_of[tid]:
                continue
            g = _truth_at(gt_frames, o["last_frame"], "targets", tid)
            gate = max(0.1, 0.5 * object_diagonal(o["class"], g["params"]))
            d = np.linalg.norm(np.asarray(o["T_world_obj"])[:3, 3]
                               - np.asarray(g["T_world_obj"])[:3, 3])
            if d <= gate:
                C[i, j] = d
    counts = np.isfinite(C).sum(axis=1)
    pairs = []
    if C.size:
        rows, cols = linear_sum_assignment(np.where(np.isfinite(C), C, 1e6))
        pairs = [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if np.isfinite(C[r, c])]
    # one to one: the assignment gives the target a map object within its gate, and no
    # map object left unassigned lies within that gate (a duplicate of it).  One map
    # object between two alike targets stands for one of them; two alike targets side
    # by side, each mapped, are no duplicates of each other.
    matched = np.zeros(len(mappable), bool)
    matched[[r for r, _ in pairs]] = True
    free = np.ones(len(objects), bool)
    free[[c for _, c in pairs]] = False
    extra = (np.isfinite(C) & free[None, :]).any(axis=1)
    return {"counts": counts, "pairs": pairs, "C": C, "matched": matched, "extra": extra,
            "one": matched & ~extra}


def _frames_seen(gt_frames: dict[int, dict], key: str, oid: int, cfg: MapEvalConfig) -> int:
    """Processed frames in which the true ``key`` ('targets' or 'obstacles') ``oid`` shows
    at least ``min_area_px`` pixels with its centre in the workspace's distance range."""
    seen = 0
    for f in sorted(gt_frames):
        g = _truth_at(gt_frames, f, key, oid)
        if g is None or g["area"] < cfg.min_area_px:
            continue
        T_cw = np.linalg.inv(np.asarray(gt_frames[f]["T_world_cam"]))
        z = (T_cw @ np.asarray(g["T_world_obj"]))[2, 3]
        seen += cfg.z_range_m[0] <= z <= cfg.z_range_m[1]
    return seen


def _obstacle_scores(scene: dict, rec: Path, gt_frames: dict[int, dict], gt_scene: dict,
                     cfg: MapEvalConfig) -> dict:
    import trimesh

    processed = sorted(gt_frames)
    last = processed[-1]
    obs = scene["obstacles"]
    all_pts = np.vstack([np.asarray(o["points"]) for o in obs]) if obs else np.zeros((0, 3))
    tree = cKDTree(all_pts) if len(all_pts) else None
    rows, true_surfaces = [], []
    for o in gt_scene.get("obstacles", []):
        mesh = trimesh.load(rec / "gt" / o["mesh"], force="mesh", process=False)
        T = np.asarray(_truth_at(gt_frames, last, "obstacles", o["id"])["T_world_obj"])
        surf = sample_surface(mesh, cfg.samples, 0) @ T[:3, :3].T + T[:3, 3]
        true_surfaces.append(surf)
        seen = _frames_seen(gt_frames, "obstacles", o["id"], cfg)
        if seen < cfg.min_observations:
            continue
        Tb, sb = oriented_box(np.asarray(mesh.vertices) @ T[:3, :3].T + T[:3, 3])
        ious = [box_iou(Tb, sb, np.asarray(m["obb"]["T_world_box"]), np.asarray(m["obb"]["size"]))
                for m in obs]
        cover = 0.0
        if tree is not None:
            d, _ = tree.query(surf, k=1)
            cover = float((d <= cfg.surface_m).mean())
        best = max(ious, default=0.0)
        rows.append({"id": o["id"], "kind": o["kind"], "frames_seen": int(seen),
                     "best_iou": best, "coverage": cover,
                     "found": best >= cfg.box_iou or cover >= cfg.surface_fraction})
    # targets reported as obstacles
    surfaces = []
    for t in gt_scene["targets"]:
        g = _truth_at(gt_frames, last, "targets", t["id"])
        if g is not None:
            surfaces.append(model_surface(g["class"], g["params"], np.asarray(g["T_world_obj"]),
                                          2, cfg.samples, 0))
    as_target = []
    if surfaces:
        ttree = cKDTree(np.vstack(surfaces))
        for m in obs:
            d, _ = ttree.query(np.asarray(m["points"]), k=1)
            if (d <= cfg.surface_m).mean() >= cfg.target_fraction:
                as_target.append(int(m["id"]))
    # precision: map obstacles (and their points) on a true obstacle, at its last pose
    on_share = np.zeros(len(obs))
    n_on_points = 0
    if true_surfaces and obs:
        otree = cKDTree(np.vstack(true_surfaces))
        for k, m in enumerate(obs):
            near = otree.query(np.asarray(m["points"]), k=1)[0] <= cfg.surface_m
            on_share[k], n_on_points = near.mean(), n_on_points + int(near.sum())
    return {"rows": rows, "targets_as_obstacles": as_target, "n_map": len(obs),
            "on_obstacle": int((on_share >= cfg.obstacle_fraction).sum()),
            "points_on_obstacle": n_on_points / len(all_pts) if len(all_pts) else float("nan")}


def _median(rows: list[dict], key: str) -> float:
    v = [r[key] for r in rows if np.isfinite(r[key])]
    return float(np.median(v)) if v else float("nan")


@dataclass
class _Inputs:
    """What both the map's score and the per-target listing start from."""

    scene: dict
    gt_scene: dict
    processed: list[int]
    gt_frames: dict[int, dict]
    single: list[dict]
    per_target: dict[int, list[dict]]
    cls_of: dict[int, str]
    mappable: list[int]
    """Targets placed in ``min_observations`` frames or more."""
    seen: dict[int, int]
    """Per true target, the processed frames that show it in the workspace."""
    workspace: list[int]


def _inputs(rec: Path, res: Path, cfg: MapEvalConfig) -> _Inputs:
    scene = _load_json(res / "scene.json")
    gt_scene = _load_json(rec / "gt" / "scene.json")
    for key in ("objects", "obstacles"):
        if not isinstance(scene.get(key), list):
            raise OrbitsightError(f"{res / 'scene.json'}: '{key}' must be a list")
    processed = [fr["frame"] for fr in _load_json(res / "frames.jsonl")]
    if not processed:
        raise OrbitsightError(f"{res / 'frames.jsonl'}: no frames")
    gt_frames = _gt_frames(rec, processed)
    single = single_frame_errors(rec, res, gt_frames)
    per_target = defaultdict(list)
    for r in single:
        per_target[r["target"]].append(r)
    cls_of = {t["id"]: t["class"] for t in gt_scene["targets"]}
    mappable = sorted(t for t, rs in per_target.items()
                      if len({r["frame"] for r in rs}) >= cfg.min_observations)
    seen = {t["id"]: _frames_seen(gt_frames, "targets", t["id"], cfg)
            for t in gt_scene["targets"]}
    workspace = sorted({t for t, n in seen.items() if n >= cfg.min_observations}
                       | set(mappable))
    return _Inputs(scene, gt_scene, processed, gt_frames, single, per_target, cls_of,
                   mappable, seen, workspace)


def workspace_targets(recording: str | Path, results: str | Path,
                      cfg: MapEvalConfig = MapEvalConfig()) -> list[dict]:
    """Each true target in the workspace (as ``evaluate_map`` counts them): 'target',
    'class', 'frames_seen' (processed frames showing it), 'frames_placed' (frames whose
    estimate matched it), 'map_objects' (map objects of its class within its gate),
    'matched' (the 1:1 assignment gave it one) and 'one_to_one' (matched, and no other
    map object within its gate)."""
    x = _inputs(Path(recording), Path(results), cfg)
    m = _match_targets(x.scene["objects"], x.workspace, x.gt_frames, x.cls_of)
    return [{"target": t, "class": x.cls_of[t], "frames_seen": x.seen.get(t, 0),
             "frames_placed": len({r["frame"] for r in x.per_target.get(t, [])}),
             "map_objects": int(m["counts"][i]), "matched": bool(m["matched"][i]),
             "one_to_one": bool(m["one"][i])} for i, t in enumerate(x.workspace)]


def evaluate_map(recording: str | Path, results: str | Path,
                 cfg: MapEvalConfig = MapEvalConfig()) -> dict:
    """Score ``results/scene.json`` against ``recording/gt``; JSON-ready numbers."""
    rec, res = Path(recording), Path(results)
    x = _inputs(rec, res, cfg)
    scene, gt_scene, processed, gt_frames = x.scene, x.gt_scene, x.processed, x.gt_frames
    single, per_target, cls_of = x.single, x.per_target, x.cls_of
    mappable, workspace = x.mappable, x.workspace
    objects = scene["objects"]
    m = _match_targets(objects, mappable, gt_frames, cls_of)
    m_ws = _match_targets(objects, workspace, gt_frames, cls_of)
    n_one_ws = int(m_ws["one"].sum())
    fused = []
    for i, j in m["pairs"]:
        o, tid = objects[j], mappable[i]
        g = _truth_at(gt_frames, o["last_frame"], "targets", tid)
        fused.append({"target": tid, "class": o["class"], "map_id": o["id"],
                      "observations": o["observations"], "moving": bool(o.get("moving", False)),
                      **_errors(o["class"], o["params"], np.asarray(o["T_world_obj"]),
                                g["params"], np.asarray(g["T_world_obj"])),
                      "single_trans_m": _median(per_target[tid], "trans_m"),
                      "single_param_pct": _median(per_target[tid], "param_pct"),
                      "single_rot_deg": _median(per_target[tid], "rot_deg")})
    # a map object stands for a true target when it is assigned to one in the workspace:
    # one only shells made (``Skip.shell``) stands for a target no frame gave an estimate
    matched_objects = {j for _, j in m_ws["pairs"]}
    # Each map object against its own target's single-frame median: the recording-wide
    # medians weight a target by how often stage 4 placed it, the fused ones once each.
    per_target = {k: _median([{"v": 1.0 - t[k] / t[f"single_{k}"]} for t in fused
                              if t[f"single_{k}"] > 0], "v") for k in ("trans_m", "param_pct")}
    obst = _obstacle_scores(scene, rec, gt_frames, gt_scene, cfg)
    n_one = int(m["one"].sum())
    return {
        "frames": len(processed),
        "single": {k: _median(single, k) for k in ("trans_m", "rot_deg", "param_pct")},
        "single_n": len(single),
        "fused": {k: _median(fused, k) for k in ("trans_m", "rot_deg", "param_pct")},
        "targets": fused,
        "per_target_reduction": per_target,
        "workspace_targets": len(workspace),
        "workspace_one_to_one": n_one_ws,
        "workspace_one_to_one_fraction": n_one_ws / len(workspace) if workspace else float("nan"),
        "mappable_targets": len(mappable),
        "one_to_one": n_one,
        "one_to_one_fraction": n_one / len(mappable) if mappable else float("nan"),
        "duplicates": int(m["extra"].sum()),
        "missed_targets": int((~m["matched"]).sum()),
        "false_objects": len(objects) - len(matched_objects),
        "map_objects": len(objects),
        "obstacles": obst["rows"],
        "obstacles_found_fraction": (float(np.mean([r["found"] for r in obst["rows"]]))
                                     if obst["rows"] else float("nan")),
        "map_obstacles": obst["n_map"],
        "targets_as_obstacles": obst["targets_as_obstacles"],
        "map_obstacles_on_obstacle": obst["on_obstacle"],
        "map_obstacle_points_on_obstacle": obst["points_on_obstacle"],
    }


def _f(v: float, digits: int = 2, scale: float = 1.0) -> str:
    return "–" if not np.isfinite(v) else f"{v * scale:.{digits}f}"


def _pct(v: float) -> str:
    return "–" if not np.isfinite(v) else f"{100 * v:.0f} %"


def format_map_report(r: dict) -> str:
    """The markdown tables of the map evaluation."""
    s, fu = r["single"], r["fused"]

    def gain(a, b):
        ok = np.isfinite(a) and np.isfinite(b) and a > 0
        return f"{100 * (1 - b / a):.0f} %" if ok else "–"

    lines = [f"map: {r['frames']} frames, {r['map_objects']} map objects, "
             f"{r['map_obstacles']} map obstacles", "",
             "| error (median) | single-frame | fused map | reduction | target |",
             "| --- | ---: | ---: | ---: | ---: |",
             f"| translation (mm) | {_f(s['trans_m'], 1, 1e3)} | {_f(fu['trans_m'], 1, 1e3)} | "
             f"{gain(s['trans_m'], fu['trans_m'])} | ≥ 30 % |",
             f"| parameters (%) | {_f(s['param_pct'])} | {_f(fu['param_pct'])} | "
             f"{gain(s['param_pct'], fu['param_pct'])} | ≥ 30 % |",
             f"| rotation (°) | {_f(s['rot_deg'])} | {_f(fu['rot_deg'])} | "
             f"{gain(s['rot_deg'], fu['rot_deg'])} | |", "",
             "Reduction per map object, against its own target's single-frame median (median "
             f"over the matched objects): translation {_pct(r['per_target_reduction']['trans_m'])}"
             f", parameters {_pct(r['per_target_reduction']['param_pct'])}.", "",
             f"(single-frame: {r['single_n']} estimates; fused: {len(r['targets'])} map objects "
             "matched to true targets)", "",
             "| target | class | obs. | moving | trans single → fused (mm) | "
             "params single → fused (%) |", "| --- | --- | ---: | --- | ---: | ---: |"]
    for t in r["targets"]:
        lines.append(f"| {t['target']} | {t['class']} | {t['observations']} | "
                     f"{'yes' if t['moving'] else 'no'} | {_f(t['single_trans_m'], 1, 1e3)} → "
                     f"{_f(t['trans_m'], 1, 1e3)} | {_f(t['single_param_pct'])} → "
                     f"{_f(t['param_pct'])} |")
    frac, wfrac = r["one_to_one_fraction"], r["workspace_one_to_one_fraction"]
    ofrac = r["obstacles_found_fraction"]
    lines += ["", "| check | measured | target |", "| --- | ---: | ---: |",
              f"| true targets in the workspace mapped to exactly one map object | "
              f"{r['workspace_one_to_one']}/{r['workspace_targets']} ({_f(wfrac, 0, 100)} %) "
              "| ≥ 95 % |",
              f"| of those placed in ≥ 2 single frames (association alone) | {r['one_to_one']}/"
              f"{r['mappable_targets']} ({_f(frac, 0, 100)} %) | |",
              f"| duplicates / missed targets / map objects without a target | "
              f"{r['duplicates']} / {r['missed_targets']} / {r['false_objects']} | |",
              f"| workspace obstacles found | {sum(o['found'] for o in r['obstacles'])}/"
              f"{len(r['obstacles'])} ({_f(ofrac, 0, 100)} %) | ≥ 90 % |",
              f"| targets reported as obstacles | {len(r['targets_as_obstacles'])} | 0 |",
              f"| map obstacles on a true obstacle (half their points within 2 cm) | "
              f"{r['map_obstacles_on_obstacle']}/{r['map_obstacles']} | |",
              f"| map obstacle points within 2 cm of a true obstacle | "
              f"{_f(r['map_obstacle_points_on_obstacle'], 0, 100)} % | |"]
    if r["obstacles"]:
        lines += ["", "| obstacle | kind | frames seen | best box IoU | surface within 2 cm | "
                  "found |", "| --- | --- | ---: | ---: | ---: | --- |"]
        for o in r["obstacles"]:
            # a miss is below both lines: shown rounded down, so that 0.697 of the surface
            # does not read as 70 % beside "no"
            iou, cover = o["best_iou"], 100 * o["coverage"]
            if not o["found"]:
                iou, cover = np.floor(100 * iou) / 100, np.floor(cover)
            lines.append(f"| {o['id']} | {o['kind']} | {o['frames_seen']} | {iou:.2f} "
                         f"| {cover:.0f} % | {'yes' if o['found'] else 'no'} |")
    return "\n".join(lines)
