"""The network's configuration: input geometry, anchors, head sizes and decoding.

One place for every number the model, the loss, the decoder and the exporter
share, so the PyTorch and the ONNX Runtime paths cannot drift apart.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from orbitsight.catalog import get_template
from orbitsight.catalog.contract import CLASS_NAMES


def _keypoint_counts() -> tuple[int, ...]:
    return tuple(len(get_template(name).keypoint_names) for name in CLASS_NAMES)


@dataclass(frozen=True)
class NetConfig:
    """Geometry and sizes of the YOLACT-style network with its keypoints-mask branch."""

    image_size: tuple[int, int] = (640, 480)
    """(W, H) of the camera images the model serves, pixels."""
    input_size: tuple[int, int] = (320, 256)
    """(W, H) of the network input: the image scaled by ``input_scale`` and padded
    at the bottom (every stride up to 64 divides it)."""
    input_scale: float = 0.5
    """Camera image -> network input scale."""
    proto_stride: int = 2
    """Stride of the mask prototypes and keypoint maps in network-input pixels
    (4 camera pixels: thin handrails stay a few pixels wide)."""
    num_prototypes: int = 24
    """k mask prototypes (YOLACT's k)."""
    backbone_channels: tuple[int, ...] = (16, 24, 40, 80, 128)
    """Channels of C1..C5 (strides 2..32)."""
    backbone_depth: tuple[int, ...] = (1, 1, 2, 2, 2)
    """Blocks per stage C1..C5."""
    expand: int = 3
    """Inverted-residual expansion ratio."""
    fpn_channels: int = 64
    """Channels of P3..P6."""
    proto_channels: int = 32
    """Channels inside the protonet."""
    strides: tuple[int, ...] = (8, 16, 32, 64)
    """Strides of P3..P6, network-input pixels."""
    anchor_scales: tuple[float, ...] = (24.0, 48.0, 96.0, 192.0)
    """Anchor side per level, network-input pixels."""
    anchor_ratios: tuple[float, ...] = (1.0, 0.5, 2.0)
    """Anchor aspect ratios w/h per location (YOLACT's three)."""
    keypoint_counts: tuple[int, ...] = field(default_factory=_keypoint_counts)
    """Keypoints per class, catalog order; the keypoint maps hold one channel per
    (class, keypoint), classes one after the other."""

    @property
    def num_classes(self) -> int:
        return len(self.keypoint_counts)

    @property
    def num_keypoint_channels(self) -> int:
        return sum(self.keypoint_counts)

    def keypoint_offset(self, category_id: int) -> int:
        """First keypoint-map channel of class ``category_id`` (1-based)."""
        return sum(self.keypoint_counts[: category_id - 1])

    @property
    def proto_size(self) -> tuple[int, int]:
        """(W, H) of the prototype and keypoint maps."""
        w, h = self.input_size
        return w // self.proto_stride, h // self.proto_stride

    @property
    def anchors_per_location(self) -> int:
        return len(self.anchor_ratios)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> NetConfig:
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


@dataclass(frozen=True)
class DecodeConfig:
    """Post-processing of the network's tensors into detections."""

    score_threshold: float = 0.05
    """Detections below this class probability are dropped (low, as COCO scoring
    expects; the pipeline fits only those above PipelineConfig.min_fit_score)."""
    top_k: int = 50
    """Candidates kept per class before Fast NMS (scenes hold at most 6 targets)."""
    nms_iou: float = 0.5
    """Fast NMS IoU threshold (per class)."""
    max_detections: int = 12
    """At most this many detections per image (twice the most targets a scene holds)."""
    mask_threshold: float = 0.5
    """Mask probability threshold."""
    keypoint_threshold: float = 0.05
    """Keypoints whose peak probability is below this are reported with p = 0
    (formats.md: "0 where it predicts none")."""
    keypoint_gate_px: int = 2
    """The instance mask is dilated by this many map pixels before it gates the
    class's keypoint maps (keypoints sit on the silhouette's edge)."""
