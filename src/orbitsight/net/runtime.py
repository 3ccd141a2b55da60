"""The network as a detector: ONNX Runtime at run time, PyTorch for validation.

Both paths share preprocessing (data.network_input) and decoding (decode.py),
so they differ only in who evaluates the graph.  The model file carries its
NetConfig in the ONNX metadata ("orbitsight_net_config").
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from orbitsight.catalog.contract import CLASS_NAMES
from orbitsight.errors import OrbitsightError
from orbitsight.net.config import DecodeConfig, NetConfig
from orbitsight.net.data import network_input
from orbitsight.net.decode import OUTPUT_NAMES, RawDetection, decode
from orbitsight.structures import Detection

#: The model shipped in the package (trained by `orbitsight train`; see its card).
DEFAULT_MODEL = Path(__file__).with_name("weights") / "orbitsight_yolact_kp.onnx"
META_KEY = "orbitsight_net_config"


class ModelError(OrbitsightError):
    """A model file is missing, corrupt or not an orbitsight network."""


def available_providers(prefer_gpu: bool = True) -> list[str]:
    """ONNX Runtime execution providers to use, best first (TensorRT, CUDA, CPU)."""
    import onnxruntime as ort

    have = ort.get_available_providers()
    order = ["TensorrtExecutionProvider", "CUDAExecutionProvider"] if prefer_gpu else []
    return [p for p in order if p in have] + ["CPUExecutionProvider"]


def check_image(image: np.ndarray, net: NetConfig) -> np.ndarray:
    """The camera image as (H, W, 3) uint8 RGB, or a clear error."""
    if not isinstance(image, np.ndarray):
        raise OrbitsightError(f"network input must be a NumPy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise OrbitsightError(f"network input must be uint8 (8-bit image), got {image.dtype}")
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, 2)
    if image.ndim != 3 or image.shape[2] != 3:
        raise OrbitsightError(
            f"network input must be (H, W, 3) RGB or (H, W) grey, got shape {image.shape}")
    h, w = image.shape[:2]
    if (w, h) != tuple(net.image_size):
        raise OrbitsightError(f"network input is {w}x{h} but the model serves "
                              f"{net.image_size[0]}x{net.image_size[1]} images")
    return image


def to_detections(raw: list[RawDetection]) -> list[Detection]:
    out = []
    for r in raw:
        x0, y0, x1, y1 = r.box
        out.append(Detection(r.category_id, CLASS_NAMES[r.category_id - 1], r.score, r.mask,
                             r.keypoints, (float(x0), float(y0), float(x1 - x0), float(y1 - y0))))
    return out


class NetworkDetector:
    """``detector(frame, image) -> list[Detection]`` from the trained network.

    ``threads``: ONNX Runtime intra-op threads (0: its default). One is the
    default: on the 2-core machine two threads are faster only for forward passes
    back to back (13 against 22 ms); with decoding between passes their spinning
    takes the decoder's core (40 ms), and without spinning they are no faster
    than one (docs/network.md)."""

    def __init__(self, model: str | Path | None = None, decode_cfg: DecodeConfig | None = None,
                 providers: list[str] | None = None, threads: int = 1):
        import onnxruntime as ort

        path = Path(model) if model is not None else DEFAULT_MODEL
        if not path.is_file():
            raise ModelError(f"{path}: no such model file"
                             + (" (the shipped model is missing; run `orbitsight train` and "
                                "`orbitsight export`)" if model is None else ""))
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = threads
        try:
            self.session = ort.InferenceSession(str(path), opts,
                                                providers=providers or available_providers())
        except Exception as e:  # onnxruntime raises its own untyped errors
            first = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise ModelError(f"{path}: not a loadable ONNX model ({first})") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        if META_KEY not in meta:
            raise ModelError(f"{path}: ONNX model without {META_KEY} metadata; "
                             "not exported by `orbitsight export`")
        self.net = NetConfig.from_dict(json.loads(meta[META_KEY]))
        self.path = path
        self.decode_cfg = decode_cfg or DecodeConfig()
        self.input_name = self.session.get_inputs()[0].name

    def forward(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """(3, h, w) float32 network input -> the named output tensors, batch removed."""
        outs = self.session.run(list(OUTPUT_NAMES), {self.input_name: x[None]})
        return {k: v[0] for k, v in zip(OUTPUT_NAMES, outs, strict=True)}

    def raw(self, image: np.ndarray) -> list[RawDetection]:
        image = check_image(image, self.net)
        return decode(self.forward(network_input(image, self.net)), self.net, self.decode_cfg)

    def __call__(self, frame: int, image: np.ndarray) -> list[Detection]:
        return to_detections(self.raw(image))


class TorchDetector(NetworkDetector):
    """The same detector evaluated by PyTorch (validation during training, tests)."""

    def __init__(self, module, net: NetConfig, decode_cfg: DecodeConfig | None = None):
        self.module, self.net, self.decode_cfg = module, net, decode_cfg or DecodeConfig()

    def forward(self, x: np.ndarray) -> dict[str, np.ndarray]:
        import torch

        p = next(self.module.parameters())
        with torch.no_grad():
            outs = self.module(torch.from_numpy(x[None]).to(p.device))
        return {k: v[0].float().cpu().numpy() for k, v in zip(OUTPUT_NAMES, outs, strict=True)}
