"""Training ERFNet on simulator frames: class-balanced loss, field augmentations, model selection
on validation mines, resumable.

Artifacts cover a few hundred of 64k pixels and the survivor has ten times the pixels of a phone.
Two losses (``loss``): ``balanced`` (default) is half the background's mean cross-entropy and half
the mean over the artifact classes in the batch of each one's mean (every class counts once,
whatever its pixel count); ``weighted`` is cross-entropy with :func:`class_weights` per pixel
(inverse square-root frequency over the training frames). Most crops are centred on a pixel of an
artifact class drawn uniformly (class-balanced sampling).

Augmentations (:func:`augment`) are what a field team sees and the renderer does not vary: scale
+-20 %, exposure and headlight falloff, read and shot noise, motion blur, partial occlusion by
rock-coloured shapes, and distractors of artifact-like colours (sometimes warm) labelled
background: hard negatives. With validation frames (other mines) the weights kept are those of
the best validation mIoU; the test mines never enter here. Everything random is drawn from one
seeded generator: the same data, seed and iterations give the same weights, and a run resumed
from its state file continues exactly where it stopped.
"""

from __future__ import annotations

import copy
import logging
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.nn import functional as F

from minequad.artifacts.dataset import Frames
from minequad.artifacts.erfnet import device
from minequad.artifacts.segment import make_net, normalise
from minequad.messages import ARTIFACT_CLASSES

log = logging.getLogger(__name__)

LOSSES = ("balanced", "weighted")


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


# ---------------------------------------------------------------- augmentation
def _motion_blur(img: np.ndarray, length: int, angle: float) -> np.ndarray:
    k = np.zeros((length, length), np.float32)
    c = length // 2
    d = np.array([np.cos(angle), np.sin(angle)]) * c
    cv2.line(k, (int(round(c - d[0])), int(round(c - d[1]))),
             (int(round(c + d[0])), int(round(c + d[1]))), 1.0)
    return cv2.filter2D(img, -1, k / max(float(k.sum()), 1.0), borderType=cv2.BORDER_REFLECT)


def _blob(shape: tuple[int, int], rng: np.random.Generator, frac: tuple[float, float]) -> np.ndarray:
    """A random filled ellipse or rotated rectangle covering about ``frac`` of the crop's height."""
    h, w = shape
    m = np.zeros(shape, np.uint8)
    cx, cy = int(rng.integers(w)), int(rng.integers(h))
    a, b = (int(rng.uniform(*frac) * h) + 2 for _ in range(2))
    ang = float(rng.uniform(0, 180))
    if rng.random() < 0.5:
        cv2.ellipse(m, (cx, cy), (a, b), ang, 0, 360, 1, -1)
    else:
        box = cv2.boxPoints(((cx, cy), (2 * a, 2 * b), ang)).astype(np.int32)
        cv2.fillConvexPoly(m, box, 1)
    return m.astype(bool)


def augment(rgb: np.ndarray, ir: np.ndarray, lab: np.ndarray, rng: np.random.Generator,
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Field augmentations of one crop: float32 RGB (0-255) and IR (deg C), uint8 labels."""
    h, w = lab.shape
    if rng.random() < 0.3:  # partial occlusion: rock in front of whatever is there
        m = _blob((h, w), rng, (0.1, 0.35))
        rock = rgb[lab == 0]
        colour = rock[rng.integers(len(rock))] * rng.uniform(0.6, 1.1) if len(rock) else np.full(3, 30.0)
        rgb[m] = colour
        ir[m] = float(np.median(ir[lab == 0])) if np.any(lab == 0) else float(np.median(ir))
        lab[m] = 0
    for _ in range(int(rng.random() < 0.4) + int(rng.random() < 0.15)):  # distractors: hard negatives
        m = _blob((h, w), rng, (0.04, 0.2)) & (lab == 0)
        # red-yellow, blue
        hue = rng.choice([rng.uniform(0, 30), rng.uniform(150, 180), rng.uniform(90, 130)])
        hsv = np.uint8([[[hue, rng.uniform(150, 255), rng.uniform(60, 230)]]])
        rgb[m] = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32)
        if rng.random() < 0.25:  # a warm pipe, a motor: warm but no survivor
            ir[m] = ir[m] + rng.uniform(5.0, 20.0)
    # exposure and headlight falloff from a random centre
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    cy, cx = rng.uniform(-0.3, 1.3) * h, rng.uniform(-0.3, 1.3) * w
    r2 = ((yy - cy) ** 2 + (xx - cx) ** 2) / float(h * h + w * w)
    gain = rng.uniform(0.6, 1.6) * (1.0 - rng.uniform(0.0, 0.7) * np.minimum(r2 * 2.0, 1.0))
    rgb *= gain[..., None]
    if rng.random() < 0.3:
        length, angle = int(rng.integers(2, 5)) * 2 + 1, float(rng.uniform(0, np.pi))
        rgb, ir = _motion_blur(rgb, length, angle), _motion_blur(ir, length, angle)
    # sensor noise: read noise plus shot noise; the Boson's offset and NETD
    rgb += rng.normal(0.0, rng.uniform(0.5, 4.0), rgb.shape) + \
        rng.normal(0.0, 1.0, rgb.shape) * np.sqrt(np.maximum(rgb, 0.0)) * rng.uniform(0.0, 0.5)
    ir += rng.normal(0.0, 0.3) + rng.normal(0.0, rng.uniform(0.02, 0.1), ir.shape)
    return np.clip(rgb, 0, 255), ir, lab


def batch(frames: Frames, n: int, crop: tuple[int, int], rng: np.random.Generator, use_ir: bool,
          focus: float = 0.6, by_class: dict[int, np.ndarray] | None = None, augmented: bool = True,
          ) -> tuple[np.ndarray, np.ndarray]:
    """``n`` crops (H, W) = ``crop``: a fraction ``focus`` centred near an artifact pixel; scaled
    +-20 % and augmented (:func:`augment`) unless ``augmented`` is False."""
    ch, cw = crop
    N, H, W = frames.label.shape
    xs, ys = [], []
    # class-balanced sampling: a class first, then a frame showing it, then one of its pixels
    by_class = class_frames(frames) if by_class is None else by_class
    classes = sorted(by_class)
    for _ in range(n):
        s = float(rng.uniform(0.8, 1.2)) if augmented else 1.0
        sh, sw = min(H, int(round(ch / s))), min(W, int(round(cw / s)))
        if classes and rng.random() < focus:
            c = classes[rng.integers(len(classes))]
            i = int(rng.choice(by_class[c]))
            vv, uu = np.nonzero(frames.label[i] == c)
            k = rng.integers(len(vv))
            cy, cx = vv[k] + rng.integers(-sh // 3, sh // 3 + 1), uu[k] + rng.integers(-sw // 3, sw // 3 + 1)
        else:
            i = int(rng.integers(N))
            cy, cx = rng.integers(H), rng.integers(W)
        y0 = int(np.clip(cy - sh // 2, 0, H - sh))
        x0 = int(np.clip(cx - sw // 2, 0, W - sw))
        rgb = frames.rgb[i, y0:y0 + sh, x0:x0 + sw].astype(np.float32)
        ir = frames.ir[i, y0:y0 + sh, x0:x0 + sw].astype(np.float32)
        lab = frames.label[i, y0:y0 + sh, x0:x0 + sw].copy()
        if (sh, sw) != (ch, cw):
            rgb = cv2.resize(rgb, (cw, ch), interpolation=cv2.INTER_LINEAR)
            ir = cv2.resize(ir, (cw, ch), interpolation=cv2.INTER_LINEAR)
            lab = cv2.resize(lab, (cw, ch), interpolation=cv2.INTER_NEAREST)
        if augmented:
            rgb, ir, lab = augment(rgb, ir, lab, rng)
        if rng.random() < 0.5:
            rgb, ir, lab = rgb[:, ::-1], ir[:, ::-1], lab[:, ::-1]
        xs.append(normalise(rgb[None].astype(np.uint8), ir[None] if use_ir else None)[0])
        ys.append(np.ascontiguousarray(lab))
    return np.stack(xs), np.stack(ys).astype(np.int64)


# ---------------------------------------------------------------- evaluation
@torch.inference_mode()
def predict(net: torch.nn.Module, frames: Frames, use_ir: bool, batch_size: int = 8) -> np.ndarray:
    """(N, H, W) uint8 class ids of whole frames."""
    dev = next(net.parameters()).device
    out = []
    for i in range(0, len(frames), batch_size):
        x = normalise(frames.rgb[i:i + batch_size], frames.ir[i:i + batch_size].astype(np.float32)
                      if use_ir else None)
        out.append(net(torch.from_numpy(x).to(dev)).argmax(1).to(torch.uint8).cpu().numpy())
    return np.concatenate(out)


def miou(pred: np.ndarray, truth: np.ndarray) -> tuple[float, list[float | None]]:
    """mIoU over the artifact classes present in either, and the per-class IoU (None: absent)."""
    from minequad.artifacts.evaluate import iou

    per = iou(pred, truth)
    arts = per[1:]
    m = float(np.nanmean(arts)) if np.any(~np.isnan(arts)) else 0.0
    return m, [None if np.isnan(v) else round(float(v), 4) for v in per]


def subset(frames: Frames, n: int) -> Frames:
    """``n`` frames evenly spread over ``frames`` (all of them if fewer)."""
    if len(frames) <= n:
        return frames
    idx = np.linspace(0, len(frames) - 1, n).round().astype(int)
    return Frames(frames.rgb[idx], frames.ir[idx], frames.label[idx], frames.depth[idx])


# ---------------------------------------------------------------- training
def train(frames: Frames, in_channels: int = 4, width: float = 0.5, iters: int = 1000, batch_size: int = 6,
          crop: tuple[int, int] = (128, 224), lr: float = 2e-3, seed: int = 0,
          log_every: int = 50, init: torch.nn.Module | None = None, val: Frames | None = None,
          val_every: int = 250, loss: str = "balanced", augmented: bool = True,
          state: Path | None = None, arch: str = "erfnet") -> tuple[torch.nn.Module, dict]:
    """A trained network (``arch``: ERFNet, or the peer LR-ASPP) and its training record (losses,
    validation history, time).

    ``val``: frames of validation mines; the weights returned are those of the best validation
    mIoU (checked every ``val_every`` iterations and at the end). ``state``: a file the run's whole
    state is saved to at every check; a run started with an existing ``state`` resumes from it."""
    if in_channels not in (3, 4):
        raise ValueError(f"in_channels must be 3 (RGB) or 4 (RGB + IR), got {in_channels}")
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    dev = device()
    net = make_net(arch, len(ARTIFACT_CLASSES), in_channels, width)
    if init is not None:  # continue from earlier weights (a second training stage)
        net.load_state_dict(init.state_dict())
    net = net.to(dev).train()
    weights = class_weights(frames.label)
    w = torch.from_numpy(weights).to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(iters, 2), pct_start=0.1)
    losses: list[float] = []
    history: list[dict] = []
    best: tuple[float, int, dict | None] = (-1.0, -1, None)
    start, cpu_before = 0, 0.0
    if state is not None and Path(state).is_file():
        st = torch.load(state, map_location=dev, weights_only=False)
        net.load_state_dict(st["net"])
        opt.load_state_dict(st["opt"])
        sched.load_state_dict(st["sched"])
        rng.bit_generator.state = st["rng"]
        torch.set_rng_state(st["torch_rng"])
        start, losses, history, cpu_before = st["it"], st["losses"], st["history"], st["cpu_s"]
        best = (st["best"][0], st["best"][1], st["best"][2])
        log.info("resumed %s at iteration %d", state, start)
    by_class = class_frames(frames)
    use_ir = in_channels == 4
    t0 = time.process_time()

    def check(it: int) -> None:
        nonlocal best
        if val is not None:
            net.eval()
            m, per = miou(predict(net, val, use_ir), val.label)
            net.train()
            history.append({"iter": it, "val_miou": round(m, 4), "val_iou": per})
            log.info("iter %d: validation mIoU %.3f %s", it, m, per)
            if m > best[0]:
                best = (m, it, copy.deepcopy(net.state_dict()))
        if state is not None:
            tmp = Path(state).with_suffix(".tmp")
            torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(),
                        "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "it": it,
                        "losses": losses, "history": history, "best": list(best),
                        "cpu_s": cpu_before + time.process_time() - t0}, tmp)
            tmp.replace(state)  # a kill mid-save keeps the previous state

    for it in range(start, iters):
        x, y = batch(frames, batch_size, crop, rng, use_ir, by_class=by_class, augmented=augmented)
        out = net(torch.from_numpy(x).to(dev))
        target = torch.from_numpy(y).to(dev)
        step_loss = (balanced_loss(out, target) if loss == "balanced"
                     else F.cross_entropy(out, target, weight=w))
        opt.zero_grad()
        step_loss.backward()
        opt.step()
        sched.step()
        losses.append(float(step_loss.detach()))
        if log_every and (it % log_every == 0 or it == iters - 1):
            log.info("iter %d/%d loss %.4f (%.0f s CPU)", it, iters, np.mean(losses[-log_every:]),
                     cpu_before + time.process_time() - t0)
        if (it + 1) % val_every == 0 and it + 1 < iters:
            check(it + 1)
    check(iters)
    if best[2] is not None:
        net.load_state_dict(best[2])
    net.eval()
    record = {"arch": arch, "iters": iters, "batch_size": batch_size, "crop": list(crop), "lr": lr,
              "seed": seed, "width": width, "in_channels": in_channels, "loss": loss, "augmented": augmented,
              "class_weights": weights.tolist() if loss == "weighted" else None,
              "loss_first": float(np.mean(losses[:20])), "loss_last": float(np.mean(losses[-20:])),
              "cpu_s": cpu_before + time.process_time() - t0, "frames": len(frames), "device": dev.type,
              "val_frames": 0 if val is None else len(val), "val_history": history,
              "selected_iter": best[1] if val is not None else iters,
              "val_miou": round(best[0], 4) if val is not None else None}
    return net, record
