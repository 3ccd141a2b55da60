"""The network's part of ``make bench``: PyTorch eager, ONNX Runtime FP32 and
ONNX Runtime INT8 side by side in one run, on the same held-out generated frames:
time per frame of network plus decoding (preprocessing included) and mask /
keypoint AP straight from the network's masks."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from orbitsight.net.runtime import DEFAULT_MODEL, NetworkDetector, TorchDetector
from orbitsight.net.validate import score_detector

#: Held-out bench recordings: seeds never used for training (training used 20000+,
#: validation 30000+).
BENCH_SEED = 96001
INT8_MODEL = DEFAULT_MODEL.with_name(DEFAULT_MODEL.stem + "_int8.onnx")
TORCH_WEIGHTS = DEFAULT_MODEL.with_suffix(".pt")


def _backends() -> list[tuple[str, object]]:
    out = []
    try:
        import torch

        from orbitsight.net.export import load_checkpoint

        torch.set_num_threads(2)
        module, net, _ = load_checkpoint(TORCH_WEIGHTS)
        out.append(("PyTorch eager (FP32)", TorchDetector(module, net)))
    except ImportError:
        out.append(("PyTorch eager (FP32)", None))
    out.append(("ONNX Runtime FP32", NetworkDetector(DEFAULT_MODEL)))
    out.append(("ONNX Runtime INT8 (static, QDQ)",
                NetworkDetector(INT8_MODEL) if INT8_MODEL.is_file() else None))
    return out


def _time_per_frame(det, images: list[np.ndarray]) -> float:
    det.raw(images[0])  # warm-up
    ts = []
    for img in images:
        t0 = time.perf_counter()
        det.raw(img)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) * 1e3


def bench_network(frames: int = 40) -> str:
    """One table: backend, ms per frame, mask AP / AP50, keypoint AP."""
    from orbitsight.io.recording import Recording
    from orbitsight.synth.generate import GenerateOptions, generate

    if not DEFAULT_MODEL.is_file():
        return f"(no shipped model at {DEFAULT_MODEL}; train and export one first)"
    tmp = Path(tempfile.mkdtemp(prefix="orbitsight-netbench-"))
    try:
        scenes = max(1, frames // 8)
        generate(tmp / "rec", GenerateOptions(frames=max(1, frames // scenes), scenes=scenes,
                                              seed=BENCH_SEED, workers=2, progress=False))
        recs = sorted((tmp / "rec").glob("scene_*")) or [tmp / "rec"]
        images = [Recording(r).left(f) for r in recs for f in Recording(r).frames]
        lines = ["| backend | ms / frame (network + decoding) | mask AP | mask AP50 | "
                 "keypoint AP |", "| --- | ---: | ---: | ---: | ---: |"]
        for name, det in _backends():
            if det is None:
                lines.append(f"| {name} | not available | | | |")
                continue
            ms = _time_per_frame(det, images)
            s = score_detector(det, tmp / "rec")
            lines.append(f"| {name} | {ms:.1f} | {s['segm']['AP']:.3f} | "
                         f"{s['segm']['AP50']:.3f} | {s['keypoints']['AP']:.3f} |")
        lines += ["", f"{len(images)} frames of {len(recs)} held-out scenes (seed {BENCH_SEED}), "
                  "640x480; median time per frame; AP of the network's own masks (no 3-D "
                  "refinement), pycocotools, catalog sigmas."]
        return "\n".join(lines)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
