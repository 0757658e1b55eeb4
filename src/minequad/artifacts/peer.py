"""LR-ASPP on a MobileNetV3-Large backbone (Howard et al., "Searching for MobileNetV3", ICCV 2019,
Sec. 6.4), the peer segmentation network the benchmark trains beside ERFNet on the same data.

A plain-torch re-implementation of torchvision's ``lraspp_mobilenet_v3_large(weights=None,
weights_backbone=None)`` (torchvision cannot be installed beside the project's CPU torch):

- backbone: MobileNetV3-Large as torchvision builds it with ``dilated=True``: a 3x3 stride-2 stem
  (hardswish), the fifteen inverted-residual blocks of the paper's Table 1 (``BLOCKS``), the last
  stage's stride 2 traded for dilation 2 so the output stride is 16, and a 1x1 convolution to 960
  channels (hardswish). Batch norm eps 0.001, momentum 0.01; squeeze-excitation with a ReLU, a
  hardsigmoid gate and a quarter of the channels rounded to a multiple of 8;
- taps as torchvision's LR-ASPP takes them: "low" after the block that first reaches output stride 8
  (40 channels), "high" after the final 1x1 convolution (960 channels, output stride 16);
- head (torchvision's ``LRASPPHead``): a 1x1 conv-BN-ReLU of the high features to 128 channels, gated
  by a sigmoid of a 1x1 convolution of their global average, upsampled to the low features' size;
  1x1 classifiers of each branch summed, then upsampled bilinearly to the input's size.

The input is 4 channels (ZED left RGB + the Boson temperature registered into the left camera) or 3
(RGB only); only the stem sees the difference. Module names follow torchvision's so the state dict
keys are the same (``backbone.<i>...``, ``classifier.cbr...``), and so are the initialisations: the
backbone's as ``MobileNetV3`` sets them, the head's left at PyTorch's defaults as torchvision leaves
them.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

# MobileNetV3-Large, Table 1 of the paper as torchvision lists it: input channels, kernel, expanded
# channels, output channels, squeeze-excitation, activation (HS = hardswish, RE = ReLU), stride,
# dilation. The last three rows are the dilated variant torchvision builds for segmentation: the
# first of them keeps stride 2 here (it marks the stage) but its depthwise runs at stride 1.
BLOCKS: tuple[tuple[int, int, int, int, bool, str, int, int], ...] = (
    (16, 3, 16, 16, False, "RE", 1, 1),
    (16, 3, 64, 24, False, "RE", 2, 1),      # output stride 4
    (24, 3, 72, 24, False, "RE", 1, 1),
    (24, 5, 72, 40, True, "RE", 2, 1),       # output stride 8: the "low" tap
    (40, 5, 120, 40, True, "RE", 1, 1),
    (40, 5, 120, 40, True, "RE", 1, 1),
    (40, 3, 240, 80, False, "HS", 2, 1),     # output stride 16
    (80, 3, 200, 80, False, "HS", 1, 1),
    (80, 3, 184, 80, False, "HS", 1, 1),
    (80, 3, 184, 80, False, "HS", 1, 1),
    (80, 3, 480, 112, True, "HS", 1, 1),
    (112, 3, 672, 112, True, "HS", 1, 1),
    (112, 5, 672, 160, True, "HS", 2, 2),    # would be output stride 32; dilated instead
    (160, 5, 960, 160, True, "HS", 1, 2),
    (160, 5, 960, 160, True, "HS", 1, 2),
)
LOW_TAP = 4     # backbone index of the "low" features: stem 0, then BLOCKS[3] (40 ch, stride 8)
HIGH_CHANNELS = 6 * BLOCKS[-1][3]   # the final 1x1 convolution's 960
INTER_CHANNELS = 128                # the head's, as torchvision's default


def _make_divisible(v: float, divisor: int = 8) -> int:
    """``v`` rounded to the nearest multiple of ``divisor`` (at least ``divisor``), going up a step
    where rounding down would lose more than 10 % (the rule of the TF reference MobileNets)."""
    new_v = max(divisor, int(v + divisor / 2) // divisor * divisor)
    return new_v + divisor if new_v < 0.9 * v else new_v


def _bn(c: int) -> nn.BatchNorm2d:
    # The backbone's: the TF reference's eps and (1 - decay) momentum, which torchvision keeps.
    return nn.BatchNorm2d(c, eps=0.001, momentum=0.01)


class ConvBNAct(nn.Sequential):
    """Convolution (no bias: the batch norm has one), batch norm, optional activation; 'same' padding."""

    def __init__(self, cin: int, cout: int, kernel: int, stride: int = 1, dilation: int = 1,
                 groups: int = 1, act: type[nn.Module] | None = nn.ReLU) -> None:
        layers: list[nn.Module] = [
            nn.Conv2d(cin, cout, kernel, stride, (kernel - 1) // 2 * dilation, dilation, groups, bias=False),
            _bn(cout),
        ]
        if act is not None:
            layers.append(act(inplace=True))
        super().__init__(*layers)
        self.out_channels = cout


class SqueezeExcite(nn.Module):
    """Channel gate: global average -> 1x1 conv (ReLU) -> 1x1 conv -> hardsigmoid, times the input."""

    def __init__(self, c: int, squeeze: int) -> None:
        super().__init__()
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc1 = nn.Conv2d(c, squeeze, 1)
        self.activation = nn.ReLU(inplace=True)
        self.fc2 = nn.Conv2d(squeeze, c, 1)
        self.scale_activation = nn.Hardsigmoid()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.scale_activation(self.fc2(self.activation(self.fc1(self.avgpool(x)))))
        return s * x


class InvertedResidual(nn.Module):
    """1x1 expansion (skipped when it would not widen), depthwise kxk, optional squeeze-excitation,
    linear 1x1 projection; the input added back when stride 1 keeps the shape."""

    def __init__(self, cin: int, kernel: int, exp: int, cout: int, se: bool, act: str, stride: int,
                 dilation: int) -> None:
        super().__init__()
        a = nn.Hardswish if act == "HS" else nn.ReLU
        self.use_res_connect = stride == 1 and cin == cout
        layers: list[nn.Module] = []
        if exp != cin:
            layers.append(ConvBNAct(cin, exp, 1, act=a))
        # A dilated block trades its stride for the dilation: resolution kept, receptive field grown.
        layers.append(ConvBNAct(exp, exp, kernel, 1 if dilation > 1 else stride, dilation, groups=exp, act=a))
        if se:
            layers.append(SqueezeExcite(exp, _make_divisible(exp // 4, 8)))
        layers.append(ConvBNAct(exp, cout, 1, act=None))
        self.block = nn.Sequential(*layers)
        self.out_channels = cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.block(x)
        # In place on the block's fresh output; ``x`` may be the kept "low" tap, so it is not touched.
        return y.add_(x) if self.use_res_connect else y


def mobilenet_v3_large_features(in_channels: int) -> nn.Sequential:
    """The dilated MobileNetV3-Large feature extractor: stem, ``BLOCKS``, 1x1 to 960; torchvision's init."""
    layers: list[nn.Module] = [ConvBNAct(in_channels, BLOCKS[0][0], 3, stride=2, act=nn.Hardswish)]
    layers += [InvertedResidual(*b) for b in BLOCKS]
    layers.append(ConvBNAct(BLOCKS[-1][3], HIGH_CHANNELS, 1, act=nn.Hardswish))
    features = nn.Sequential(*layers)
    for m in features.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out")
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
    return features


class LRASPPHead(nn.Module):
    """Lite R-ASPP: high features reduced and gated by their own global context, upsampled to the low
    features' size, each branch classified by a 1x1 convolution and the two summed."""

    def __init__(self, low_channels: int, high_channels: int, num_classes: int,
                 inter_channels: int = INTER_CHANNELS) -> None:
        super().__init__()
        # PyTorch's default batch norm here, not the backbone's: torchvision's head uses it.
        self.cbr = nn.Sequential(
            nn.Conv2d(high_channels, inter_channels, 1, bias=False),
            nn.BatchNorm2d(inter_channels),
            nn.ReLU(inplace=True),
        )
        self.scale = nn.Sequential(
            nn.AdaptiveAvgPool2d(1),
            nn.Conv2d(high_channels, inter_channels, 1, bias=False),
            nn.Sigmoid(),
        )
        self.low_classifier = nn.Conv2d(low_channels, num_classes, 1)
        self.high_classifier = nn.Conv2d(inter_channels, num_classes, 1)

    def forward(self, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
        x = self.cbr(high) * self.scale(high)
        x = F.interpolate(x, size=low.shape[-2:], mode="bilinear", align_corners=False)
        return self.low_classifier(low) + self.high_classifier(x)


class LRASPP(nn.Module):
    """(B, in_channels, H, W) -> (B, num_classes, H, W) class scores. Any H and W work; at multiples of
    16 (192x336 frames, 128x224 crops) the low and high features are exactly 1/8 and 1/16 of them."""

    def __init__(self, num_classes: int, in_channels: int = 4) -> None:
        super().__init__()
        # ``width`` only so code that records ERFNet's width multiplier can record this one's.
        self.num_classes, self.in_channels, self.width = num_classes, in_channels, 1.0
        self.backbone = mobilenet_v3_large_features(in_channels)
        self.classifier = LRASPPHead(self.backbone[LOW_TAP].out_channels, HIGH_CHANNELS, num_classes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"LRASPP: expected (B, {self.in_channels}, H, W), got {tuple(x.shape)}")
        low = x
        y = x
        for i, m in enumerate(self.backbone):
            y = m(y)
            if i == LOW_TAP:
                low = y
        out = self.classifier(low, y)
        return F.interpolate(out, size=x.shape[-2:], mode="bilinear", align_corners=False)
