"""Pictures for people: a contact sheet of frames with their ground truth drawn."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from orbitsight.io.coco import decode_mask
from orbitsight.io.recording import Recording, frame_name, write_png_atomic

#: One colour per catalog category id (RGB), obstacles magenta-grey.
CLASS_COLOURS = {
    1: (255, 80, 80), 2: (80, 160, 255), 3: (80, 255, 120),
    4: (255, 220, 60), 5: (200, 120, 255), 6: (255, 150, 40),
}
OBSTACLE_COLOUR = (255, 0, 255)
VIS_COLOURS = {2: (0, 255, 0), 1: (255, 255, 0)}


def draw_ground_truth(image: np.ndarray, record: dict) -> np.ndarray:
    """Overlay masks, boxes, keypoints (green visible, yellow hidden) and labels on RGB."""
    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    layers = [(o, OBSTACLE_COLOUR, o["kind"]) for o in record["obstacles"]]
    layers += [(t, CLASS_COLOURS.get(t["category_id"], (255, 255, 255)), t["class"])
               for t in record["targets"]]
    for obj, colour, _ in layers:
        if obj["area"] == 0:
            continue
        m = decode_mask(obj["segmentation"])
        tint = np.array(colour, dtype=np.float32)
        out[m] = (0.55 * out[m] + 0.45 * tint).astype(np.uint8)
        contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, colour, 1)
    for obj, colour, label in layers:
        if obj["bbox"] is None:
            continue
        x, y, w, h = obj["bbox"]
        cv2.rectangle(out, (int(x), int(y)), (int(x + w - 1), int(y + h - 1)), colour, 1)
        cv2.putText(out, label, (int(x), max(10, int(y) - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    colour, 1, cv2.LINE_AA)
    for t in record["targets"]:
        for x, y, v in t["keypoints"]:
            if v in VIS_COLOURS:
                cv2.circle(out, (round(x), round(y)), 3, VIS_COLOURS[v], -1 if v == 2 else 1,
                           cv2.LINE_AA)
    return out


def _write_tiles(tiles: list[np.ndarray], columns: int, out_png: str | Path) -> Path:
    """Grid equal-sized RGB tiles row by row (blank tiles pad the last row); write PNG."""
    columns = max(1, min(columns, len(tiles)))
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i:i + columns], axis=1) for i in range(0, len(tiles), columns)]
    write_png_atomic(Path(out_png), np.concatenate(rows, axis=0))
    return Path(out_png)


def contact_sheet(recording: str | Path, out_png: str | Path, n: int = 6,
                  columns: int = 3, with_raw: bool = True) -> Path:
    """Tile ``n`` evenly spaced frames (left image | left image with ground truth)."""
    rec = Recording(recording)
    frames = rec.frames
    pick = sorted({frames[int(i)] for i in np.linspace(0, len(frames) - 1, min(n, len(frames)))})
    tiles = []
    for f in pick:
        gt = json.loads((rec.root / "gt" / "frames" / frame_name(f).replace(".png", ".json"))
                        .read_text())
        left = rec.left(f)
        left = left if left.ndim == 3 else cv2.cvtColor(left, cv2.COLOR_GRAY2RGB)
        drawn = draw_ground_truth(left, gt)
        tile = np.concatenate([left, drawn], axis=1) if with_raw else drawn
        cv2.putText(tile, f"frame {f}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    return _write_tiles(tiles, columns, out_png)


def draw_estimates(image: np.ndarray, objects: list[dict], K: np.ndarray,
                   dist: np.ndarray, lod: int = 1) -> np.ndarray:
    """Outline each fitted replacing model (a frames.jsonl ``objects`` list) on RGB.

    The model at ``lod`` is projected through the left camera; its silhouette is
    drawn in the class colour and its keypoints as white dots.
    """
    from orbitsight.camera import project, transform_points
    from orbitsight.catalog import get_template
    from orbitsight.refine.silhouette import model_silhouette

    out = image.copy() if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    h, w = out.shape[:2]
    for obj in objects:
        tpl = get_template(obj["class"])
        model = tpl.instantiate(obj["params"], lod=lod)
        T = np.asarray(obj["T_cam_obj"], dtype=np.float64)
        sil = model_silhouette(model, T, K, dist, (h, w))
        if sil is None:
            continue  # behind or at the camera: no meaningful outline
        contours, _ = cv2.findContours(sil.astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_SIMPLE)
        colour = CLASS_COLOURS.get(tpl.category_id, (255, 255, 255))
        cv2.drawContours(out, contours, -1, colour, 2, cv2.LINE_AA)
        kp = project(K, dist, transform_points(T, model.keypoints))
        for x, y in kp:
            if np.isfinite(x) and 0 <= x < w and 0 <= y < h:
                cv2.circle(out, (round(x), round(y)), 2, (255, 255, 255), -1, cv2.LINE_AA)
    return out


def estimates_sheet(recording: str | Path, results: str | Path, out_png: str | Path,
                    n: int = 4, columns: int = 2) -> Path:
    """Tile ``n`` frames with the fitted replacing models of a run drawn on them."""
    from orbitsight.io.results import read_frames_jsonl

    rec = Recording(recording)
    frames = read_frames_jsonl(Path(results) / "frames.jsonl")
    pick = [frames[int(i)] for i in np.linspace(0, len(frames) - 1, min(n, len(frames)))]
    tiles = []
    for fr in pick:
        tile = draw_estimates(rec.left(fr["frame"]), fr["objects"], rec.rig.K_left,
                              rec.rig.dist_left)
        label = f"frame {fr['frame']}: {len(fr['objects'])} models, {len(fr['skipped'])} skipped"
        cv2.putText(tile, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                    cv2.LINE_AA)
        tiles.append(tile)
    return _write_tiles(tiles, columns, out_png)
