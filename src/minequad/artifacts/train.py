"""Training ERFNet on simulator frames with class-balanced cross-entropy.

Artifacts cover a few hundred of 64k pixels, so the loss weights each class by
1 / ln(1.02 + p_class) (the ENet/ERFNet weighting; p = pixel frequency in the training set), and
most crops are centred on an artifact pixel. Crops, flips and brightness changes are drawn from
one seeded generator: the same data, seed and iterations give the same weights.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import torch
from torch.nn import functional as F

from minequad.artifacts.dataset import Frames
from minequad.artifacts.erfnet import ERFNet, device
from minequad.artifacts.segment import normalise
from minequad.messages import ARTIFACT_CLASSES

log = logging.getLogger(__name__)


def class_weights(labels: np.ndarray, num_classes: int = len(ARTIFACT_CLASSES)) -> np.ndarray:
    counts = np.bincount(labels.ravel(), minlength=num_classes).astype(float)
    p = counts / counts.sum()
    return (1.0 / np.log(1.02 + p)).astype(np.float32)


def batch(frames: Frames, n: int, crop: tuple[int, int], rng: np.random.Generator, use_ir: bool,
          focus: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """``n`` crops (H, W) = ``crop``: a fraction ``focus`` centred near an artifact pixel."""
    ch, cw = crop
    N, H, W = frames.label.shape
    xs, ys = [], []
    art = [i for i in range(N) if frames.label[i].any()]
    for _ in range(n):
        if art and rng.random() < focus:
            i = int(rng.choice(art))
            vv, uu = np.nonzero(frames.label[i])
            k = rng.integers(len(vv))
            cy, cx = vv[k] + rng.integers(-ch // 3, ch // 3 + 1), uu[k] + rng.integers(-cw // 3, cw // 3 + 1)
        else:
            i = int(rng.integers(N))
            cy, cx = rng.integers(H), rng.integers(W)
        y0 = int(np.clip(cy - ch // 2, 0, H - ch))
        x0 = int(np.clip(cx - cw // 2, 0, W - cw))
        rgb = frames.rgb[i, y0:y0 + ch, x0:x0 + cw].astype(np.float32)
        ir = frames.ir[i, y0:y0 + ch, x0:x0 + cw].astype(np.float32)
        lab = frames.label[i, y0:y0 + ch, x0:x0 + cw]
        rgb = np.clip(rgb * rng.uniform(0.6, 1.6), 0, 255)  # exposure / headlight
        ir = ir + rng.normal(0, 0.3)  # radiometric offset
        if rng.random() < 0.5:
            rgb, ir, lab = rgb[:, ::-1], ir[:, ::-1], lab[:, ::-1]
        xs.append(normalise(rgb[None].astype(np.uint8), ir[None] if use_ir else None)[0])
        ys.append(lab.copy())
    return np.stack(xs), np.stack(ys).astype(np.int64)


def train(frames: Frames, in_channels: int = 4, width: float = 0.5, iters: int = 1000, batch_size: int = 6,
          crop: tuple[int, int] = (128, 224), lr: float = 2e-3, seed: int = 0,
          log_every: int = 50) -> tuple[ERFNet, dict]:
    """A trained ERFNet and its training record (losses, weights used, time)."""
    if in_channels not in (3, 4):
        raise ValueError(f"in_channels must be 3 (RGB) or 4 (RGB + IR), got {in_channels}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    dev = device()
    net = ERFNet(len(ARTIFACT_CLASSES), in_channels, width).to(dev).train()
    w = torch.from_numpy(class_weights(frames.label)).to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(iters, 2), pct_start=0.1)
    losses = []
    t0 = time.process_time()
    for it in range(iters):
        x, y = batch(frames, batch_size, crop, rng, in_channels == 4)
        out = net(torch.from_numpy(x).to(dev))
        loss = F.cross_entropy(out, torch.from_numpy(y).to(dev), weight=w)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if log_every and (it % log_every == 0 or it == iters - 1):
            log.info("iter %d/%d loss %.4f (%.0f s CPU)", it, iters, np.mean(losses[-log_every:]),
                     time.process_time() - t0)
    net.eval()
    record = {"iters": iters, "batch_size": batch_size, "crop": list(crop), "lr": lr, "seed": seed,
              "width": width, "in_channels": in_channels, "class_weights": w.cpu().tolist(),
              "loss_first": float(np.mean(losses[:20])), "loss_last": float(np.mean(losses[-20:])),
              "cpu_s": time.process_time() - t0, "frames": len(frames)}
    return net, record
