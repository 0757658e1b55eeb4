"""ERFNet inference: network inputs from a stereo frame and a thermal image, checkpoints, masks.

A checkpoint (``torch.save`` of a plain dict, fp16 weights) holds one or more models by variant:
``rgb_ir`` (4 channels: RGB + registered IR; what the robot runs) and optionally ``rgb`` (3
channels, the benchmark's baseline), each with its width, input size, normalisation and the
command, seed and data that trained it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from minequad.artifacts.config import SegmenterConfig
from minequad.artifacts.erfnet import ERFNet, device, fold_batch_norms
from minequad.errors import UserError
from minequad.messages import ARTIFACT_CLASSES

FORMAT = "minequad-erfnet-1"
# Fixed input normalisation: mine images are dark (headlight only) and rock is ~12 C.
RGB_MEAN, RGB_STD = 0.12, 0.12
IR_MEAN, IR_STD = 15.0, 8.0


def normalise(rgb: np.ndarray, ir: np.ndarray | None) -> np.ndarray:
    """(B, C, H, W) float32 network input from (B, H, W, 3) uint8 RGB and (B, H, W) IR in deg C."""
    x = (rgb.astype(np.float32) / 255.0 - RGB_MEAN) / RGB_STD
    x = np.moveaxis(x, -1, 1)
    if ir is None:
        return np.ascontiguousarray(x)
    t = (ir.astype(np.float32) - IR_MEAN) / IR_STD
    return np.ascontiguousarray(np.concatenate([x, t[:, None]], 1))


ARCHS = ("erfnet", "lraspp")
ARCHS_BY_CLASS = {"ERFNet": "erfnet", "LRASPP": "lraspp"}


def make_net(arch: str, num_classes: int, in_channels: int, width: float = 0.5) -> torch.nn.Module:
    """ERFNet (ours) or the peer, LR-ASPP on MobileNetV3-Large (``width`` is ERFNet's only)."""
    if arch == "erfnet":
        return ERFNet(num_classes, in_channels, width)
    if arch == "lraspp":
        from minequad.artifacts.peer import LRASPP

        return LRASPP(num_classes, in_channels)
    raise ValueError(f"unknown network {arch!r} (known: {', '.join(ARCHS)})")


def save_checkpoint(path: Path, models: dict[str, dict[str, Any]]) -> None:
    """``models``: variant -> {"model": ERFNet, "meta": {...}}; weights stored as fp16."""
    out: dict[str, Any] = {"format": FORMAT, "classes": list(ARTIFACT_CLASSES), "models": {}}
    for name, m in models.items():
        net: ERFNet = m["model"]
        out["models"][name] = {
            "arch": ARCHS_BY_CLASS[type(net).__name__], "in_channels": net.in_channels, "width": net.width,
            "num_classes": net.num_classes,
            "state": {k: (v.half() if v.is_floating_point() else v) for k, v in net.state_dict().items()},
            "meta": m["meta"],
        }
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(out, path)


def load_model(path: Path, variant: str = "rgb_ir", dev: torch.device | None = None) -> tuple[ERFNet, dict]:
    """The ERFNet of ``variant`` in eval mode and its metadata; UserError naming the file if it is
    missing, not a checkpoint, from another class list, or its weights do not fit the network."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no ERFNet checkpoint there (train one: `minequad artifacts train`)")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many kinds for a damaged file
        raise UserError(f"{path}: not a readable checkpoint ({type(e).__name__}: {str(e)[:80]})") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise UserError(f"{path}: not a {FORMAT} checkpoint")
    if list(ck.get("classes", [])) != list(ARTIFACT_CLASSES):
        raise UserError(f"{path}: trained for classes {ck.get('classes')}, "
                        f"this stack has {list(ARTIFACT_CLASSES)}")
    models = ck.get("models", {})
    if variant not in models:
        raise UserError(f"{path}: no model {variant!r} (has {', '.join(models) or 'none'})")
    m = models[variant]
    try:
        net = make_net(m.get("arch", "erfnet"), int(m["num_classes"]), int(m["in_channels"]),
                       float(m["width"]))
        net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in m["state"].items()})
    except (KeyError, RuntimeError, ValueError, TypeError) as e:
        raise UserError(f"{path}: model {variant!r} does not fit its network ({str(e)[:120]})") from None
    dev = dev or device()
    return net.to(dev).eval(), dict(m.get("meta", {}))


class Segmenter:
    """Per-pixel artifact classes of network-size RGB (+ registered IR) images."""

    def __init__(self, path: Path, variant: str = "rgb_ir", threads: int | None = None) -> None:
        """``threads`` (CPU inference) None: the segmenter config's."""
        if threads is None:
            threads = SegmenterConfig().threads
        self.device = device()
        if self.device.type == "cpu":
            torch.set_num_threads(threads)
        model, self.meta = load_model(path, variant, self.device)
        self.model = fold_batch_norms(model)
        self.uses_ir = self.model.in_channels == 4

    @torch.inference_mode()
    def logits(self, rgb: np.ndarray, ir: np.ndarray | None) -> torch.Tensor:
        single = rgb.ndim == 3
        if single:
            rgb, ir = rgb[None], (ir[None] if ir is not None else None)
        x = torch.from_numpy(normalise(rgb, ir if self.uses_ir else None))
        out = self.model(x.to(self.device, memory_format=torch.channels_last))
        return out[0] if single else out

    def predict(self, rgb: np.ndarray, ir: np.ndarray | None) -> np.ndarray:
        """(H, W) or (B, H, W) uint8 class ids."""
        return self.logits(rgb, ir).argmax(-3).to(torch.uint8).cpu().numpy()


def open_segmenter(cfg: SegmenterConfig, variant: str) -> Segmenter:
    """The segmenter the config's ``runtime`` names (an ``OrtSegmenter`` has Segmenter's interface)."""
    if cfg.runtime == "torch":
        return Segmenter(cfg.checkpoint, variant, threads=cfg.threads)
    from minequad.artifacts.onnx_export import require
    from minequad.artifacts.onnx_runtime import OrtSegmenter, onnx_file

    require("onnxruntime", "artifacts.segmenter.runtime onnxruntime")  # before a needless export
    path = onnx_file(cfg.onnx, cfg.checkpoint, variant, cfg.size)
    return OrtSegmenter(path, variant, cfg.threads, cfg.size, cfg.checkpoint)  # type: ignore[return-value]


def pack(out: Path, sources: list[Path], rename: dict[Path, dict[str, str]] | None = None) -> list[str]:
    """Merge the models of several checkpoints into one file (later sources win); variant names.
    ``rename``: per source, variant -> the name it gets in ``out``."""
    merged: dict[str, Any] = {}
    for src in sources:
        load_model(src, next(iter(_raw(src)["models"]), "rgb_ir"), torch.device("cpu"))  # validates
        names = (rename or {}).get(src, {})
        merged.update({names.get(k, k): v for k, v in _raw(src)["models"].items()})
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": FORMAT, "classes": list(ARTIFACT_CLASSES), "models": merged}, out)
    return list(merged)


def _raw(path: Path) -> dict:
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise UserError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT or not ck.get("models"):
        raise UserError(f"{path}: not a {FORMAT} checkpoint with models")
    return ck
