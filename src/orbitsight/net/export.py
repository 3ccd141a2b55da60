"""``orbitsight export``: a training checkpoint -> ONNX (FP32), and optionally an
INT8 model by ONNX Runtime's static quantisation calibrated on generated frames
(QDQ, per-channel weights) — the CPU counterpart of YolactEdge's TensorRT step.

The NetConfig travels inside the ONNX file's metadata, so the runtime needs
nothing else.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from orbitsight.errors import OrbitsightError
from orbitsight.io.recording import Recording, atomic_path, recording_dirs
from orbitsight.net.config import NetConfig
from orbitsight.net.data import network_input
from orbitsight.net.decode import OUTPUT_NAMES
from orbitsight.net.runtime import META_KEY, ModelError

OPSET = 17


def load_checkpoint(path: str | Path):
    """(module in eval mode, NetConfig, checkpoint dict) from a train checkpoint."""
    import torch

    from orbitsight.net.model import YolactKP

    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
        net = NetConfig.from_dict(state["net"])
        model = YolactKP(net)
        model.load_state_dict(state["model"])
    except (KeyError, RuntimeError, EOFError, OSError, ValueError) as e:
        raise ModelError(f"{path}: not an orbitsight training checkpoint ({e})") from None
    return model.eval(), net, state


def export_onnx(checkpoint: str | Path, out: str | Path, torch_out: str | Path | None = None
                ) -> Path:
    """Write the FP32 ONNX model of ``checkpoint`` to ``out`` (atomically), and with
    ``torch_out`` the weights alone (no optimiser state) for the PyTorch path."""
    import onnx
    import torch

    model, net, state = load_checkpoint(checkpoint)
    if torch_out is not None:
        with atomic_path(Path(torch_out)) as tmp:
            torch.save({"model": model.state_dict(), "net": net.to_dict(),
                        "step": state.get("step"), "history": state.get("history", [])}, tmp)
    w, h = net.input_size
    x = torch.zeros(1, 3, h, w)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        torch.onnx.export(model, (x,), str(tmp), input_names=["image"],
                          output_names=list(OUTPUT_NAMES), opset_version=OPSET,
                          dynamo=False)
        proto = onnx.load(str(tmp))
        meta = {META_KEY: json.dumps(net.to_dict()),
                "orbitsight_training": json.dumps({"step": state.get("step"),
                                                   "history": state.get("history", []),
                                                   "config": state.get("config", {})})}
        for k, v in meta.items():
            p = proto.metadata_props.add()
            p.key, p.value = k, v
        onnx.checker.check_model(proto)
        onnx.save(proto, str(tmp))
    return out


class _FrameReader:
    """ONNX Runtime CalibrationDataReader over generated frames."""

    def __init__(self, recordings: list[Path], net: NetConfig, frames: int):
        self.items = []
        for r in recordings:
            rec = Recording(r)
            self.items += [(rec, f) for f in rec.frames]
        step = max(1, len(self.items) // frames)
        self.items = self.items[::step][:frames]
        self.net = net
        self.it = iter(self.items)

    def get_next(self):
        try:
            rec, f = next(self.it)
        except StopIteration:
            return None
        img = rec.left(f)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, 2)
        return {"image": network_input(img, self.net)[None]}


def quantize_int8(fp32: str | Path, out: str | Path, calibration: list[str | Path],
                  frames: int = 64) -> Path:
    """Static INT8 (QDQ) quantisation of an exported model, calibrated on ``frames``
    frames of the ``calibration`` recordings."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    fp32, out = Path(fp32), Path(out)
    if not fp32.is_file():
        raise ModelError(f"{fp32}: no such model file")
    meta = {p.key: p.value for p in onnx.load(str(fp32)).metadata_props}
    if META_KEY not in meta:
        raise ModelError(f"{fp32}: not exported by `orbitsight export`")
    net = NetConfig.from_dict(json.loads(meta[META_KEY]))
    recs = recording_dirs(calibration)
    if not recs:
        raise OrbitsightError("quantize: no calibration recordings")
    with atomic_path(out) as tmp:
        pre = tmp.with_name(tmp.name + ".pre.onnx")
        quant_pre_process(str(fp32), str(pre), skip_symbolic_shape=True)
        # The prototypes and keypoint maps feed sums of many products in decoding;
        # the last conv of each head stays FP32 so INT8 error does not reach them.
        quantize_static(str(pre), str(tmp), _FrameReader(recs, net, frames),
                        quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        calibrate_method=CalibrationMethod.MinMax,
                        nodes_to_exclude=_output_convs(str(pre)))
        pre.unlink(missing_ok=True)
        proto = onnx.load(str(tmp))
        for k, v in meta.items():
            p = proto.metadata_props.add()
            p.key, p.value = k, v
        onnx.save(proto, str(tmp))
    return out


def _output_convs(path: str) -> list[str]:
    """Names of the Conv nodes that produce the network's outputs (through at most
    a few shape/activation nodes)."""
    import onnx

    g = onnx.load(path).graph
    producer = {o: n for n in g.node for o in n.output}
    names, frontier = set(), [o.name for o in g.output]
    for _ in range(6):
        nxt = []
        for t in frontier:
            n = producer.get(t)
            if n is None:
                continue
            if n.op_type == "Conv":
                names.add(n.name)
            else:
                nxt += list(n.input)
        frontier = nxt
    return sorted(names)
