"""ERFNet (Romera et al., "ERFNet: Efficient Residual Factorized ConvNet for Real-Time Semantic
Segmentation", T-ITS 2017), the network the paper segments artifacts with (Sec. VII-A).

The real architecture, with a width multiplier so a small copy runs at the stereo rate on a CPU:

- downsampler block: a 3x3 stride-2 convolution concatenated with a 2x2 max-pool of the input
  (the convolution supplies ``out - in`` channels), batch norm, ReLU;
- non-bottleneck-1D block: two factorised pairs (3x1 then 1x3 convolutions) in a residual unit,
  the second pair dilated (1 and 2, 4, 8, 16 in the encoder), dropout;
- decoder: transposed-convolution upsamplers and non-bottleneck-1D blocks, then a transposed
  convolution to the class scores at full resolution.

At width 1 the channel counts are the paper's 16 / 64 / 128. The input is 4 channels (ZED left
RGB + the Boson temperature registered into the left camera) or 3 (RGB only). The ReLUs and the
residual add work in place (no backward needs what they overwrite), an allocation less each.
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn import functional as F
from torch.nn.utils.fusion import fuse_conv_bn_eval


def channels(width: float) -> tuple[int, int, int]:
    """Encoder widths (16, 64, 128) scaled by ``width``, at least 8 and multiples of 4."""
    return tuple(max(8, int(round(c * width / 4)) * 4) for c in (16, 64, 128))  # type: ignore[return-value]


class Downsampler(nn.Module):
    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        if cout <= cin:
            raise ValueError(f"Downsampler: out channels {cout} must exceed in channels {cin}")
        self.conv = nn.Conv2d(cin, cout - cin, 3, stride=2, padding=1, bias=True)
        self.pool = nn.MaxPool2d(2, stride=2)
        self.bn = nn.BatchNorm2d(cout, eps=1e-3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu_(self.bn(torch.cat([self.conv(x), self.pool(x)], 1)))


class NonBottleneck1D(nn.Module):
    def __init__(self, c: int, dilation: int, dropout: float) -> None:
        super().__init__()
        d = dilation
        self.conv3x1_1 = nn.Conv2d(c, c, (3, 1), padding=(1, 0), bias=True)
        self.conv1x3_1 = nn.Conv2d(c, c, (1, 3), padding=(0, 1), bias=True)
        self.bn1 = nn.BatchNorm2d(c, eps=1e-3)
        self.conv3x1_2 = nn.Conv2d(c, c, (3, 1), padding=(d, 0), dilation=(d, 1), bias=True)
        self.conv1x3_2 = nn.Conv2d(c, c, (1, 3), padding=(0, d), dilation=(1, d), bias=True)
        self.bn2 = nn.BatchNorm2d(c, eps=1e-3)
        self.dropout = nn.Dropout2d(dropout) if dropout > 0 else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu_(self.conv3x1_1(x))
        y = F.relu_(self.bn1(self.conv1x3_1(y)))
        y = F.relu_(self.conv3x1_2(y))
        y = self.dropout(self.bn2(self.conv1x3_2(y)))
        return F.relu_(y.add_(x))


class Upsampler(nn.Module):
    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.conv = nn.ConvTranspose2d(cin, cout, 3, stride=2, padding=1, output_padding=1, bias=True)
        self.bn = nn.BatchNorm2d(cout, eps=1e-3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu_(self.bn(self.conv(x)))


class ERFNet(nn.Module):
    """(B, in_channels, H, W) -> (B, num_classes, H, W) class scores; H and W multiples of 8."""

    def __init__(self, num_classes: int, in_channels: int = 4, width: float = 1.0) -> None:
        super().__init__()
        c1, c2, c3 = channels(width)
        self.num_classes, self.in_channels, self.width = num_classes, in_channels, width
        if c1 <= in_channels:
            c1 = in_channels + 4
        enc: list[nn.Module] = [Downsampler(in_channels, c1), Downsampler(c1, c2)]
        enc += [NonBottleneck1D(c2, 1, 0.03) for _ in range(5)]
        enc.append(Downsampler(c2, c3))
        for _ in range(2):
            enc += [NonBottleneck1D(c3, d, 0.3) for d in (2, 4, 8, 16)]
        self.encoder = nn.Sequential(*enc)
        self.decoder = nn.Sequential(
            Upsampler(c3, c2), NonBottleneck1D(c2, 1, 0.0), NonBottleneck1D(c2, 1, 0.0),
            Upsampler(c2, c1), NonBottleneck1D(c1, 1, 0.0), NonBottleneck1D(c1, 1, 0.0),
        )
        self.output = nn.ConvTranspose2d(c1, num_classes, 2, stride=2, bias=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != self.in_channels:
            raise ValueError(f"ERFNet: expected (B, {self.in_channels}, H, W), got {tuple(x.shape)}")
        if x.shape[2] % 8 or x.shape[3] % 8:
            raise ValueError(f"ERFNet: H and W must be multiples of 8, got {tuple(x.shape[2:])}")
        return self.output(self.decoder(self.encoder(x)))


def fold_batch_norms(net: ERFNet) -> ERFNet:
    """An eval copy of ``net`` for inference: each batch norm that directly follows a convolution folded
    into it (a downsampler's follows a concat and stays), in channels_last, the layout oneDNN's CPU
    convolutions are fastest in. The same scores to float rounding, a third less time on the CPU."""
    out = copy.deepcopy(net).eval()
    for m in list(out.modules()):
        if isinstance(m, NonBottleneck1D):
            m.conv1x3_1, m.bn1 = fuse_conv_bn_eval(m.conv1x3_1, m.bn1), nn.Identity()
            m.conv1x3_2, m.bn2 = fuse_conv_bn_eval(m.conv1x3_2, m.bn2), nn.Identity()
        elif isinstance(m, Upsampler):
            m.conv, m.bn = fuse_conv_bn_eval(m.conv, m.bn, transpose=True), nn.Identity()
    return out.to(memory_format=torch.channels_last)


def device() -> torch.device:
    """CUDA when there is one, else the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")
