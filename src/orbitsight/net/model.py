"""The network (PyTorch; the ``train`` extra): a YOLACT-Edge-style instance
segmenter with the paper's keypoints-mask branch.

backbone (MobileNetV2-like inverted residuals, C1..C5) -> FPN (P3..P6) ->
  * one prediction head shared across P3..P6: per anchor class logits, box
    regression and k mask coefficients (tanh);
  * protonet on P3 with skips from C2 and C1: k mask prototypes and the
    keypoint maps, one channel per (class, keypoint), at stride 2.

The keypoints-mask branch: for a detection of class c, the maps of c's
keypoints gated by the detection's own mask (decode.py) give its keypoints.
Channels per class make different keypoint counts natural and cost 36 maps in
all; the instance mask, not a per-instance RoI, tells neighbours apart, so the
branch needs no RoIAlign (which ONNX Runtime's CPU path and INT8 handle badly)
and trains densely, which matters when it trains from scratch on a CPU.

``forward`` returns plain tensors in decode.OUTPUT_NAMES order; the input is
(B, 3, H, W) float32 RGB in [0, 255] at NetConfig.input_size.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from orbitsight.net.config import NetConfig


def conv_bn(cin: int, cout: int, k: int = 3, s: int = 1, groups: int = 1,
            act: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, k, s, k // 2, groups=groups, bias=False),
                               nn.BatchNorm2d(cout)]
    if act:
        layers.append(nn.ReLU6(inplace=True))
    return nn.Sequential(*layers)


def sep_conv(cin: int, cout: int, s: int = 1) -> nn.Sequential:
    """Depthwise 3x3 then pointwise 1x1."""
    return nn.Sequential(conv_bn(cin, cin, 3, s, groups=cin), conv_bn(cin, cout, 1))


class InvertedResidual(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int, expand: int = 4):
        super().__init__()
        mid = cin * expand
        self.use_res = stride == 1 and cin == cout
        self.body = nn.Sequential(conv_bn(cin, mid, 1), conv_bn(mid, mid, 3, stride, groups=mid),
                                  conv_bn(mid, cout, 1, act=False))

    def forward(self, x):
        y = self.body(x)
        return x + y if self.use_res else y


class Backbone(nn.Module):
    """C1..C5 at strides 2, 4, 8, 16, 32."""

    def __init__(self, ch: tuple[int, ...], depth: tuple[int, ...], expand: int):
        super().__init__()
        stages = [nn.Sequential(conv_bn(3, ch[0], 3, 2), sep_conv(ch[0], ch[0]))]
        for i in range(1, len(ch)):
            blocks = [InvertedResidual(ch[i - 1], ch[i], 2, expand)]
            blocks += [InvertedResidual(ch[i], ch[i], 1, expand) for _ in range(depth[i] - 1)]
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.ModuleList(stages)

    def forward(self, x) -> list[torch.Tensor]:
        out = []
        for s in self.stages:
            x = s(x)
            out.append(x)
        return out


class FPN(nn.Module):
    """P3..P5 top-down from C3..C5, P6 by a stride-2 conv on P5."""

    def __init__(self, cin: tuple[int, int, int], c: int):
        super().__init__()
        self.lateral = nn.ModuleList(conv_bn(ci, c, 1, act=False) for ci in cin)
        self.smooth = nn.ModuleList(sep_conv(c, c) for _ in cin)
        self.down = sep_conv(c, c, 2)

    def forward(self, c3, c4, c5) -> list[torch.Tensor]:
        p5 = self.lateral[2](c5)
        p4 = self.lateral[1](c4) + F.interpolate(p5, size=c4.shape[-2:], mode="nearest")
        p3 = self.lateral[0](c3) + F.interpolate(p4, size=c3.shape[-2:], mode="nearest")
        p3, p4, p5 = (s(p) for s, p in zip(self.smooth, (p3, p4, p5), strict=True))
        return [p3, p4, p5, self.down(p5)]


class ProtoNet(nn.Module):
    """Mask prototypes and keypoint maps at stride 2 from P3 with skips from C2, C1."""

    def __init__(self, c_fpn: int, c1: int, c2: int, c: int, k: int, n_kp: int):
        super().__init__()
        self.k = k
        self.head = sep_conv(c_fpn, c)
        self.skip2 = conv_bn(c2, c, 1)
        self.mid = sep_conv(c, c)
        self.skip1 = conv_bn(c1, c, 1)
        self.tail = sep_conv(c, c)
        self.out = nn.Conv2d(c, k + n_kp, 1)
        with torch.no_grad():
            self.out.bias[k:] = -4.6  # keypoint maps start at p = 0.01 (CenterNet)

    def forward(self, p3, c2, c1) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.head(p3)
        x = self.mid(F.interpolate(x, size=c2.shape[-2:], mode="bilinear",
                                   align_corners=False) + self.skip2(c2))
        x = self.tail(F.interpolate(x, size=c1.shape[-2:], mode="bilinear",
                                    align_corners=False) + self.skip1(c1))
        y = self.out(x)
        return F.relu(y[:, : self.k]), y[:, self.k:]


class PredictionHead(nn.Module):
    """Shared across levels: class logits, box regression, mask coefficients."""

    def __init__(self, c: int, n_anchor: int, n_cls: int, k: int):
        super().__init__()
        self.n_anchor, self.n_cls, self.k = n_anchor, n_cls, k
        self.body = nn.Sequential(sep_conv(c, c), sep_conv(c, c))
        self.cls = nn.Conv2d(c, n_anchor * n_cls, 3, padding=1)
        self.box = nn.Conv2d(c, n_anchor * 4, 3, padding=1)
        self.coef = nn.Conv2d(c, n_anchor * k, 3, padding=1)
        nn.init.constant_(self.cls.bias, -4.6)  # prior 0.01 (focal loss)

    def _flat(self, t, n):
        b = t.shape[0]
        return t.permute(0, 2, 3, 1).reshape(b, -1, n)

    def forward(self, p):
        x = self.body(p)
        return (self._flat(self.cls(x), self.n_cls), self._flat(self.box(x), 4),
                torch.tanh(self._flat(self.coef(x), self.k)))


class YolactKP(nn.Module):
    """The whole network; see the module docstring for inputs and outputs."""

    MEAN = (0.0, 0.0, 0.0)

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        ch = cfg.backbone_channels
        self.backbone = Backbone(ch, cfg.backbone_depth, cfg.expand)
        self.fpn = FPN((ch[2], ch[3], ch[4]), cfg.fpn_channels)
        self.protonet = ProtoNet(cfg.fpn_channels, ch[0], ch[1], cfg.proto_channels,
                                 cfg.num_prototypes, cfg.num_keypoint_channels)
        self.head = PredictionHead(cfg.fpn_channels, cfg.anchors_per_location,
                                   cfg.num_classes, cfg.num_prototypes)
        # semantic segmentation on P3, a training-only auxiliary loss as in YOLACT
        self.semantic = nn.Conv2d(cfg.fpn_channels, cfg.num_classes, 1)

    def forward(self, x: torch.Tensor, with_semantic: bool = False):
        x = x * (1.0 / 127.5) - 1.0
        c1, c2, c3, c4, c5 = self.backbone(x)
        ps = self.fpn(c3, c4, c5)
        outs = [self.head(p) for p in ps]
        scores = torch.cat([o[0] for o in outs], 1)
        boxes = torch.cat([o[1] for o in outs], 1)
        coefs = torch.cat([o[2] for o in outs], 1)
        protos, kp_maps = self.protonet(ps[0], c2, c1)
        if with_semantic:
            return scores, boxes, coefs, protos, kp_maps, self.semantic(ps[0])
        return scores, boxes, coefs, protos, kp_maps
