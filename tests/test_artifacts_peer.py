"""The peer network, LR-ASPP on MobileNetV3-Large, is torchvision's architecture and learns."""

from __future__ import annotations

import pytest
import torch
from torch.nn import functional as F

from minequad.artifacts.peer import BLOCKS, LRASPP, _make_divisible

torch.set_num_threads(1)

# torchvision's lraspp_mobilenet_v3_large(num_classes=21) on RGB: 3,221,538 parameters (the
# "num_params" of its COCO_WITH_VOC_LABELS_V1 weights). ``table_count`` derives the same number from
# the block table: stem 3*16*9 conv + BN; per block expansion, depthwise, SE (two biased 1x1 convs),
# projection, each convolution followed by a BN of 2 parameters per channel; 1x1 160->960 + BN; head
# 960->128 (+BN), 960->128 gate, 40->21 and 128->21 biased classifiers.
TORCHVISION_PARAMS = 3_221_538


def table_count(num_classes: int, in_channels: int) -> int:
    n = in_channels * 16 * 9 + 2 * 16
    for cin, k, exp, cout, se, _act, _s, _d in BLOCKS:
        if exp != cin:
            n += cin * exp + 2 * exp
        n += exp * k * k + 2 * exp
        if se:
            q = _make_divisible(exp // 4, 8)
            n += 2 * exp * q + q + exp
        n += exp * cout + 2 * cout
    n += 160 * 960 + 2 * 960
    return n + 960 * 128 + 2 * 128 + 960 * 128 + (40 + 1 + 128 + 1) * num_classes


def n_params(net: torch.nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def test_parameter_count_is_torchvisions():
    assert table_count(21, 3) == TORCHVISION_PARAMS
    n = n_params(LRASPP(21, in_channels=3))
    assert abs(n - TORCHVISION_PARAMS) <= 0.02 * TORCHVISION_PARAMS
    assert n == TORCHVISION_PARAMS
    # The thermal channel only widens the stem.
    assert n_params(LRASPP(21, in_channels=4)) == n + 16 * 9


@pytest.mark.parametrize("in_channels", [3, 4])
def test_output_at_input_resolution(in_channels):
    torch.manual_seed(0)
    net = LRASPP(6, in_channels).eval()
    assert (net.num_classes, net.in_channels, net.width) == (6, in_channels, 1.0)
    with torch.inference_mode():
        for h, w in ((192, 336), (128, 224)):
            y = net(torch.randn(1, in_channels, h, w))
            assert y.shape == (1, 6, h, w) and torch.isfinite(y).all()
    with pytest.raises(ValueError, match="expected"):
        net(torch.zeros(1, 7 - in_channels, 64, 64))


def test_taps_are_stride_8_low_40_and_stride_16_high_960():
    net = LRASPP(6, 4).eval()
    seen = {}
    net.classifier.register_forward_pre_hook(lambda _m, a: seen.update(low=a[0].shape, high=a[1].shape))
    with torch.inference_mode():
        net(torch.zeros(1, 4, 128, 224))
    assert seen["low"] == (1, 40, 16, 28) and seen["high"] == (1, 960, 8, 14)


def test_a_few_steps_reduce_cross_entropy():
    torch.manual_seed(0)
    net = LRASPP(6, 4).train()
    x = torch.randn(2, 4, 64, 64)
    # Blocky labels (8x8 cells), so the stride-8 features can fit them.
    y = torch.randint(0, 6, (2, 8, 8)).repeat_interleave(8, 1).repeat_interleave(8, 2)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(6):
        loss = F.cross_entropy(net(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.8 * losses[0], losses


def test_eval_is_deterministic():
    torch.manual_seed(1)
    net = LRASPP(6, 4).eval()
    x = torch.randn(2, 4, 128, 224)
    with torch.inference_mode():
        a, b = net(x), net(x)
        c = net(x[:1])
    assert torch.equal(a, b)
    # No batch statistics in eval: a frame's scores do not depend on the rest of its batch.
    assert torch.allclose(a[:1], c, atol=1e-5)
