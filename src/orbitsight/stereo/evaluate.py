"""Disparity metrics of stage 1: bad-pixel rates and density.

Plain functions returning numbers, plus ``table`` helpers that format them as
markdown.  Bad-N: the share of scored pixels whose disparity error exceeds N px.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from orbitsight.errors import RecordingError
from orbitsight.io.recording import Recording, frame_name
from orbitsight.stereo.config import PRESETS, StereoConfig
from orbitsight.stereo.depth import compute_depth
from orbitsight.stereo.matcher import match

#: Metres per unit of the generator's gt/depth images (synth.groundtruth.GT_DEPTH_SCALE).
GT_DEPTH_SCALE = 1e-4
TARGET_IDS = (1, 99)
#: The shared real data, beside the repository (data/README.md).
SHARED_DATA = Path(__file__).resolve().parents[3].parent / "shared" / "data"
CONES = "stereo/middlebury2003_cones_pandora"
#: Search range used for Cones when the config does not override it.
CONES_NUM_DISPARITIES = 64


def bad_pixel_rate(
    d_est: np.ndarray, d_gt: np.ndarray, mask: np.ndarray, threshold_px: float,
    invalid_is_bad: bool,
) -> tuple[float, float]:
    """(bad rate, density) of (H, W) disparities over the (H, W) bool ``mask``.

    d_est: NaN where invalid. With ``invalid_is_bad`` the rate is over all of
    ``mask`` and invalid pixels count as bad; otherwise over valid pixels only.
    Density: share of ``mask`` with a valid estimate.
    """
    valid = np.isfinite(d_est) & mask
    n_mask = int(mask.sum())
    if n_mask == 0:
        return float("nan"), float("nan")
    with np.errstate(invalid="ignore"):
        wrong = valid & (np.abs(d_est - d_gt) > threshold_px)
    n_valid = int(valid.sum())
    density = n_valid / n_mask
    if invalid_is_bad:
        return (int(wrong.sum()) + n_mask - n_valid) / n_mask, density
    return (int(wrong.sum()) / n_valid if n_valid else float("nan")), density


def _read_gt(root: Path, sub: str, frame: int) -> np.ndarray:
    path = root / "gt" / sub / frame_name(frame)
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RecordingError(f"{path}: missing or unreadable ground truth (a generated recording?)")
    return img


def bad_pixel_rate_generated(
    recording_dir: str | Path,
    cfg: StereoConfig | None = None,
    frames: list[int] | None = None,
    threshold_px: float = 1.0,
) -> dict:
    """Bad-1px of stereo depth on a generated recording, over VALID pixels.

    Disparity d = f * b / z in the left original grid for both estimate and
    ground truth (gt/depth). Returns {'bad_target', 'density_target' (share of
    target pixels, instances 1..99 with GT depth, that are valid), 'bad_all',
    'density_all' (all pixels with GT depth), 'frames', 'target_pixels'}.
    """
    cfg = cfg or StereoConfig()
    root = Path(recording_dir)
    rec = Recording(root)
    f, b = float(rec.rig.K_left[0, 0]), rec.rig.baseline
    frames = rec.frames if frames is None else list(frames)
    sums = np.zeros(6)  # wrong_t, valid_t, n_t, wrong_a, valid_a, n_a
    for fr in frames:
        df = compute_depth(rec.left(fr), rec.right(fr), rec.rig, cfg)
        z_gt = _read_gt(root, "depth", fr).astype(np.float32) * GT_DEPTH_SCALE
        inst = _read_gt(root, "instances", fr)
        has = z_gt > 0
        target = has & (inst >= TARGET_IDS[0]) & (inst <= TARGET_IDS[1])
        with np.errstate(divide="ignore", invalid="ignore"):
            d_gt = np.where(has, f * b / z_gt, np.nan)
            d_est = f * b / df.depth
        for k, m in enumerate((target, has)):
            v = m & np.isfinite(d_est)
            sums[3 * k:3 * k + 3] += (np.sum(np.abs(d_est[v] - d_gt[v]) > threshold_px),
                                      v.sum(), m.sum())

    def ratio(a, b):
        return float(a / b) if b else float("nan")

    return {
        "bad_target": ratio(sums[0], sums[1]),
        "density_target": ratio(sums[1], sums[2]),
        "bad_all": ratio(sums[3], sums[4]),
        "density_all": ratio(sums[4], sums[5]),
        "frames": len(frames),
        "target_pixels": int(sums[2]),
    }


def opencv_default_sgbm(num_disparities: int = 64, block_size: int = 5) -> cv2.StereoSGBM:
    """OpenCV StereoSGBM with textbook settings: P1 = 8 cn bs^2, P2 = 32 cn bs^2
    (cn = 1, grey), everything else OpenCV's defaults, no post-filter."""
    return cv2.StereoSGBM.create(
        minDisparity=0, numDisparities=num_disparities, blockSize=block_size,
        P1=8 * block_size**2, P2=32 * block_size**2,
    )


def load_cones(data_dir: Path | None = None) -> dict[str, np.ndarray]:
    """Middlebury 2003 Cones (Scharstein & Szeliski, CVPR 2003; via CNES Pandora):
    'left', 'right' (375, 450) uint8, 'gt' (375, 450) float32 px (0 unknown),
    'nonocc' (375, 450) bool."""
    d = (data_dir or SHARED_DATA) / CONES
    names = {"left": "Cones_LEFT.tif", "right": "Cones_RIGHT.tif", "gt": "Cones_LEFT_GT.tif",
             "nonocc": "Occlusion_LEFT.png"}
    out = {}
    for key, name in names.items():
        img = cv2.imread(str(d / name), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise RecordingError(f"{d / name}: missing or unreadable")
        out[key] = img
    nonocc = out["nonocc"]
    out["nonocc"] = (nonocc if nonocc.ndim == 2 else nonocc[..., 0]) > 127
    return out


def middlebury_cones(cfg: StereoConfig | None = None, data_dir: Path | None = None,
                     threshold_px: float = 2.0) -> dict:
    """Bad-2px on Cones' non-occluded pixels (GT > 0 and the occlusion mask).

    Scores OUR matcher (``cfg``, default the 'middlebury' preset: disparities
    0-64) and OpenCV's default-style StereoSGBM (numDisparities 64, blockSize 5,
    P1 = 8 bs^2, P2 = 32 bs^2) in the same run. INVALID pixels count as BAD
    for both; density (share of scored pixels with a disparity) is reported
    beside. Returns {'ours': {'bad', 'density'}, 'opencv': {...}, 'pixels'}.
    """
    cfg = cfg or PRESETS["middlebury"]
    c = load_cones(data_dir)
    mask = (c["gt"] > 0) & c["nonocc"]
    # No metric calibration: the range must be given in pixels (Cones spans 0-60 px).
    lo = cfg.min_disparity if cfg.min_disparity is not None else 0
    num = 16 * -(-(cfg.num_disparities or CONES_NUM_DISPARITIES) // 16)
    ours = match(c["left"], c["right"], cfg, (lo, num)).disparity
    raw = opencv_default_sgbm().compute(c["left"], c["right"])
    ocv = np.where(raw >= 0, raw.astype(np.float32) / 16, np.float32(np.nan))
    out = {"pixels": int(mask.sum())}
    for name, d in (("ours", ours), ("opencv", ocv)):
        bad, dens = bad_pixel_rate(d, c["gt"], mask, threshold_px, invalid_is_bad=True)
        # Accuracy where each method answers, for the reader (not the headline).
        bad_valid, _ = bad_pixel_rate(d, c["gt"], mask, threshold_px, invalid_is_bad=False)
        out[name] = {"bad": bad, "density": dens, "bad_valid": bad_valid}
    return out


def table_generated(rows: dict[str, dict]) -> str:
    """Markdown table of bad_pixel_rate_generated results, one row per name."""
    lines = ["| run | bad-1px targets | density targets | bad-1px all | density all | frames |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['bad_target']:.1%} | {r['density_target']:.1%} | "
                     f"{r['bad_all']:.1%} | {r['density_all']:.1%} | {r['frames']} |")
    return "\n".join(lines)


def table_middlebury(result: dict) -> str:
    """Markdown table of a middlebury_cones result."""
    lines = ["| matcher | bad-2px (invalid = bad) | density | bad-2px of valid |",
             "| --- | ---: | ---: | ---: |"]
    for name, label in (("ours", "orbitsight SGBM"), ("opencv", "OpenCV SGBM default")):
        r = result[name]
        lines.append(f"| {label} | {r['bad']:.1%} | {r['density']:.1%} | {r['bad_valid']:.1%} |")
    return "\n".join(lines)


def table(result: dict) -> str:
    """Markdown table for either result kind."""
    if "ours" in result:
        return table_middlebury(result)
    return table_generated({"recording": result} if "bad_target" in result else result)
