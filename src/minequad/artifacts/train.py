"""Training ERFNet on simulator frames with class-balanced cross-entropy.

Artifacts cover a few hundred of 64k pixels and the survivor has ten times the pixels of a
phone, so the loss is class-balanced: half the background's mean cross-entropy and half the
mean over the artifact classes in the batch of each one's mean (:func:`balanced_loss`; weighting
pixels by inverse frequency left the survivor to claim every artifact pixel). Most crops are
centred on a pixel of an artifact class drawn uniformly (class-balanced sampling). Crops, flips
and brightness changes are drawn from one seeded generator: the same data, seed, iterations (and
starting weights, ``init``) give the same weights.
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


def class_weights(labels: np.ndarray, num_classes: int = len(ARTIFACT_CLASSES),
                  cap: float = 50.0) -> np.ndarray:
    """Inverse square-root pixel frequency relative to the background (background 1, capped).

    The ENet weighting 1 / ln(1.02 + p) gives every rare class the same ~50 and leaves the
    artifact classes to fight over pixels, where the largest (survivor) wins."""
    counts = np.bincount(labels.ravel(), minlength=num_classes).astype(float)
    p = np.maximum(counts / counts.sum(), 1e-9)
    return np.minimum(np.sqrt(p[0] / p), cap).astype(np.float32)


def balanced_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Class-balanced cross-entropy: half the background's mean loss, half the mean over the
    artifact classes present in the batch of each class's mean loss (each class counts once)."""
    per = F.cross_entropy(logits, target, reduction="none")
    bg = target == 0
    parts = [per[target == c].mean() for c in torch.unique(target).tolist() if c != 0]
    loss_bg = per[bg].mean() if bool(bg.any()) else per.new_zeros(())
    if not parts:
        return loss_bg
    return 0.5 * loss_bg + 0.5 * torch.stack(parts).mean()


def class_frames(frames: Frames) -> dict[int, np.ndarray]:
    """Artifact class -> indices of the frames showing it."""
    present = frames.label.reshape(len(frames), -1)
    return {int(c): np.flatnonzero((present == c).any(axis=1)) for c in np.unique(frames.label) if c}


def batch(frames: Frames, n: int, crop: tuple[int, int], rng: np.random.Generator, use_ir: bool,
          focus: float = 0.6, by_class: dict[int, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``n`` crops (H, W) = ``crop``: a fraction ``focus`` centred near an artifact pixel."""
    ch, cw = crop
    N, H, W = frames.label.shape
    xs, ys = [], []
    # class-balanced sampling: a class first, then a frame showing it, then one of its pixels
    by_class = class_frames(frames) if by_class is None else by_class
    classes = sorted(by_class)
    for _ in range(n):
        if classes and rng.random() < focus:
            c = classes[rng.integers(len(classes))]
            i = int(rng.choice(by_class[c]))
            vv, uu = np.nonzero(frames.label[i] == c)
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
          log_every: int = 50, init: ERFNet | None = None) -> tuple[ERFNet, dict]:
    """A trained ERFNet and its training record (losses, weights used, time)."""
    if in_channels not in (3, 4):
        raise ValueError(f"in_channels must be 3 (RGB) or 4 (RGB + IR), got {in_channels}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    dev = device()
    net = ERFNet(len(ARTIFACT_CLASSES), in_channels, width)
    if init is not None:  # continue from earlier weights (a second training stage)
        net.load_state_dict(init.state_dict())
    net = net.to(dev).train()
    w = torch.from_numpy(class_weights(frames.label)).to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(iters, 2), pct_start=0.1)
    losses = []
    by_class = class_frames(frames)
    t0 = time.process_time()
    for it in range(iters):
        x, y = batch(frames, batch_size, crop, rng, in_channels == 4, by_class=by_class)
        out = net(torch.from_numpy(x).to(dev))
        loss = balanced_loss(out, torch.from_numpy(y).to(dev))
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
