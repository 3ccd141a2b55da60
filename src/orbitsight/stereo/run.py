"""``orbitsight depth RECORDING --out DIR``: a stereo recording to an RGB-D one.

OUT gets ``rig.json`` (depth_scale 0.001), ``left/`` (byte copies),
``depth/`` (16-bit millimetres in the left camera's original grid, 0 = invalid)
and ``telemetry.jsonl`` when the input has one, so ``Recording(OUT)`` reads it
as a sensor recording.  OUT is built in a hidden ``.NAME.partial`` folder and
renamed at the end: an interrupted run never leaves a complete-looking OUT.
"""

from __future__ import annotations

import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from orbitsight.errors import OrbitsightError
from orbitsight.io.recording import Recording, atomic_dir, frame_name, write_png_atomic
from orbitsight.stereo.config import StereoConfig
from orbitsight.stereo.depth import depth_for_frame

#: Metres per unit of the depth images written.
OUT_DEPTH_SCALE = 0.001
_U16_MAX = np.iinfo(np.uint16).max


def depth_to_mm_u16(depth_m: np.ndarray, scale: float = OUT_DEPTH_SCALE) -> np.ndarray:
    """(H, W) float32 metres, NaN invalid -> (H, W) uint16 units of ``scale``, 0 invalid.

    Depths that do not fit (<= 0 or beyond 65535 units) become 0, not a clipped value.
    """
    with np.errstate(invalid="ignore"):
        units = np.rint(depth_m / scale)
        ok = np.isfinite(units) & (units >= 1) & (units <= _U16_MAX)
    return np.where(ok, units, 0).astype(np.uint16)


def run_depth(
    recording_dir: str | Path,
    out_dir: str | Path,
    cfg: StereoConfig | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> Path:
    """Compute depth for every frame of a recording and write it as an RGB-D recording.

    Frames with a sensor ``depth/`` image keep it (re-encoded in millimetres).
    Returns OUT. Raises OrbitsightError if OUT exists and ``overwrite`` is False.
    """
    cfg = cfg or StereoConfig()
    rec = Recording(recording_dir)
    out = Path(out_dir)
    if out.resolve() == rec.root.resolve():
        raise OrbitsightError(f"{out}: the output folder must differ from the recording")
    if out.exists() and not overwrite:
        raise OrbitsightError(
            f"{out}: already exists; remove it or write elsewhere (overwrite=True)"
        )
    with atomic_dir(out) as partial:
        replace(rec.rig, depth_scale=OUT_DEPTH_SCALE).save(partial / "rig.json")
        tel = rec.root / "telemetry.jsonl"
        if tel.is_file():
            shutil.copyfile(tel, partial / "telemetry.jsonl")
        (partial / "left").mkdir()
        frames = rec.frames
        if progress:
            from tqdm import tqdm

            frames = tqdm(frames, desc="depth", unit="frame", file=sys.stderr)
        for fr in frames:
            name = frame_name(fr)
            df = depth_for_frame(rec, fr, cfg)
            write_png_atomic(partial / "depth" / name, depth_to_mm_u16(df.depth))
            # The left image is copied byte for byte: same pixels, no re-encoding.
            shutil.copyfile(rec.root / "left" / name, partial / "left" / name)
    return out
