"""Ground-truth writers: per-frame JSON, instance and depth images, one COCO file.

Layout under ``RECORDING/gt/`` (documented in docs/ground_truth.md):

    scene.json              the recording: seed, config, objects, id scheme
    frames/NNNNNN.json      per frame: camera pose, targets, obstacles (written last)
    instances/NNNNNN.png    uint16 instance id per left pixel (0 = space)
    depth/NNNNNN.png        uint16 left-camera z in units of GT_DEPTH_SCALE (0 = none)
    coco.json               COCO ground truth for the whole recording
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from orbitsight.io.coco import coco_categories, coco_keypoints, encode_mask, mask_bbox
from orbitsight.io.recording import atomic_path, frame_name, write_json_atomic, write_png_atomic

#: Metres per unit of gt/depth: 0.1 mm, up to 6.5535 m; farther surfaces read 0.
GT_DEPTH_SCALE = 1e-4
TARGET_IDS = range(1, 100)
OBSTACLE_IDS = range(101, 200)


def depth_to_u16(depth_m: np.ndarray, scale: float) -> np.ndarray:
    """(H, W) metres (0 = none) -> uint16 in units of ``scale``; out of range -> 0."""
    q = np.rint(depth_m / scale)
    q[(q <= 0) | (q > 65535) | ~np.isfinite(q)] = 0
    return q.astype(np.uint16)


def _mat(T: np.ndarray) -> list:
    return np.round(np.asarray(T, dtype=np.float64), 9).tolist()


def _mask_fields(mask: np.ndarray) -> dict:
    """area, bbox (None when empty) and RLE segmentation of one visible mask."""
    return {"area": int(np.count_nonzero(mask)), "bbox": mask_bbox(mask),
            "segmentation": encode_mask(mask)}


def frame_record(fr, frame: int, time: float) -> dict:
    """Everything the ground truth says about one rendered frame, as JSON."""
    inst = fr.instances_left
    targets = []
    for t in fr.targets:
        targets.append(
            {
                "id": int(t.id),
                "class": t.class_name,
                "category_id": int(t.category_id),
                "params": {k: float(v) for k, v in t.params.items()},
                "T_cam_obj": _mat(t.T_cam_obj),
                "T_world_obj": _mat(t.T_world_obj),
                **_mask_fields(inst == t.id),
                "keypoints": [
                    [round(float(x), 4), round(float(y), 4), int(v)]
                    for (x, y), v in zip(t.keypoints_image, t.keypoints_visibility, strict=True)
                ],
                "keypoints_cam": np.round(t.keypoints_cam, 6).tolist(),
            }
        )
    obstacles = []
    for o in fr.obstacles:
        obstacles.append({"id": int(o.id), "kind": o.kind, "T_world_obj": _mat(o.T_world_obj),
                          **_mask_fields(inst == o.id)})
    return {
        "frame": frame,
        "time": time,
        "T_world_cam": _mat(fr.T_world_cam),
        "targets": targets,
        "obstacles": obstacles,
    }


def write_frame_gt(root: Path, fr, frame: int, time: float) -> dict:
    """Write one frame's ground truth; the JSON goes last, so it marks the frame done."""
    gt = Path(root) / "gt"
    name = frame_name(frame)
    write_png_atomic(gt / "instances" / name, fr.instances_left.astype(np.uint16))
    write_png_atomic(gt / "depth" / name, depth_to_u16(fr.depth_left, GT_DEPTH_SCALE))
    rec = frame_record(fr, frame, time)
    write_json_atomic(gt / "frames" / name.replace(".png", ".json"), rec)
    return rec


def build_coco(records: list[dict], image_size: tuple[int, int]) -> dict:
    """One COCO ground-truth dict from per-frame records (image_id = frame number)."""
    w, h = image_size
    images, annotations = [], []
    for rec in records:
        f = rec["frame"]
        images.append({"id": f, "file_name": f"left/{frame_name(f)}", "width": w, "height": h})
        for t in rec["targets"]:
            if t["area"] == 0:
                continue  # wholly hidden or out of view: nothing to detect
            kp = np.asarray(t["keypoints"], dtype=np.float64).reshape(-1, 3)
            flat, n = coco_keypoints(kp[:, :2], kp[:, 2].astype(int))
            annotations.append(
                {
                    "id": len(annotations) + 1,
                    "image_id": f,
                    "category_id": t["category_id"],
                    "instance_id": t["id"],
                    "segmentation": t["segmentation"],
                    "area": t["area"],
                    "bbox": t["bbox"],
                    "iscrowd": 0,
                    "keypoints": flat,
                    "num_keypoints": n,
                }
            )
    return {
        "info": {"description": "orbitsight synthetic recording", "version": "1"},
        "images": images,
        "annotations": annotations,
        "categories": coco_categories(),
    }


def read_frame_records(root: Path) -> list[dict]:
    frames_dir = Path(root) / "gt" / "frames"
    return [json.loads(p.read_text()) for p in sorted(frames_dir.glob("*.json"))]



def _motion(o) -> dict:
    return {
        "T_world_obj_t0": _mat(o.T_world_obj),
        "velocity_world": np.round(o.velocity_world, 9).tolist(),
        "omega_world": np.round(o.omega_world, 9).tolist(),
    }


def scene_description(scene, gt_dir: Path) -> dict:
    """``gt/scene.json``: the static facts of a recording; obstacle and structure meshes
    are written beside it as PLY in their object frames.

    Objects move as T_world_obj(t) = translate(v t) * T0 with spin ``omega_world``
    about the object origin (synth.trajectory.moved_pose); most are still (zeros).
    """
    gt_dir = Path(gt_dir)
    targets, obstacles, structure = [], [], []
    for o in scene.objects:
        entry = {"id": int(o.id)}
        if o.kind == "target":
            entry.update(class_name=o.name, category_id=int(o.category_id),
                         params={k: float(v) for k, v in o.params.items()}, lod=int(o.lod),
                         mounted=bool(o.mounted), keypoint_names=list(o.keypoint_names))
            entry.update(_motion(o))
            targets.append(entry)
            continue
        folder = "obstacles" if o.kind == "obstacle" else "structure"
        mesh_path = gt_dir / folder / f"{o.id}.ply"
        mesh_path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(mesh_path) as tmp:
            o.mesh().export(tmp, file_type="ply")
        entry.update(kind=o.name, mesh=f"{folder}/{o.id}.ply")
        entry.update(_motion(o))
        (obstacles if o.kind == "obstacle" else structure).append(entry)
    for t in targets:
        t["class"] = t.pop("class_name")
    return {
        "background": scene.background,
        "fps": float(scene.fps),
        "sun_dir_world": np.round(scene.sun_dir_world, 9).tolist(),
        "earth": {"dir_world": np.round(scene.sky.earth_dir_world, 9).tolist(),
                  "visible": bool(scene.sky.earth_visible)},
        "instance_ids": {"space": 0, "targets": "1-99", "obstacles": "101-199",
                         "structure": "201-"},
        "targets": targets,
        "obstacles": obstacles,
        "structure": structure,
    }
