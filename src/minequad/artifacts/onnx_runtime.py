"""The segmenter on onnxruntime: the same interface as ``segment.Segmenter`` (``predict``, ``logits``,
``uses_ir``, ``meta``), for the robot's Jetson where onnxruntime runs the network on TensorRT or CUDA.

Execution providers are asked for in the order TensorRT > CUDA > CPU, each only if this onnxruntime
build has it; what the session really registered (a provider whose libraries fail to load is dropped by
onnxruntime with a warning) is logged and kept in ``providers``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import torch

from minequad.artifacts.onnx_export import INPUT, cache_root, require, sha256
from minequad.artifacts.segment import normalise
from minequad.errors import UserError

log = logging.getLogger(__name__)

PREFERRED = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")


def choose_providers(available: list[str]) -> list[str]:
    """The preferred providers this build has, best first (the CPU's is in every build)."""
    return [p for p in PREFERRED if p in available]


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split())[:120]


class OrtSegmenter:
    """Per-pixel artifact classes from an exported ``<variant>.onnx`` (``onnx_export``)."""

    def __init__(self, path: Path, variant: str, threads: int = 1, size: tuple[int, int] | None = None,
                 checkpoint: Path | None = None) -> None:
        """``size`` (W, H): the network size the caller feeds, checked against the file's; ``checkpoint``:
        warn if the file was exported from other weights."""
        ort = require("onnxruntime", "artifacts.segmenter.runtime onnxruntime")
        self.path = path = Path(path)
        if not path.is_file():
            raise UserError(f"{path}: no ONNX model there "
                            "(`minequad artifacts export-onnx --out DIR` writes one)")
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads  # the torch path's torch.set_num_threads
        so.inter_op_num_threads = 1  # one graph, run sequentially: no second pool on the shared cores
        so.log_severity_level = 3  # errors only: its warnings about unused initialisers are noise
        self.providers_asked = choose_providers(ort.get_available_providers())
        # TensorRT builds an engine per input shape, minutes on a Jetson: kept between starts
        trt = {"trt_engine_cache_enable": "True", "trt_engine_cache_path": str(cache_root() / "trt")}
        opts = [trt if p == PREFERRED[0] else {} for p in self.providers_asked]
        try:
            self.session = ort.InferenceSession(str(path), so, providers=self.providers_asked,
                                                provider_options=opts)
        except Exception as e:  # onnxruntime raises its own kinds for a damaged or foreign file
            raise UserError(f"{path}: not a loadable ONNX model ({_one_line(e)})") from None
        self.providers = self.session.get_providers()
        props = self.session.get_modelmeta().custom_metadata_map
        got = props.get("minequad.variant")
        if got != variant:
            raise UserError(f"{path}: holds model {got!r}, not {variant!r} (export it again)")
        inp = self.session.get_inputs()[0]
        _, self.channels, h, w = inp.shape
        if inp.name != INPUT or not isinstance(h, int) or not isinstance(w, int):
            raise UserError(f"{path}: input {inp.name} {inp.shape}, not a minequad export")
        self.size = (w, h)
        if size is not None and tuple(size) != self.size:
            raise UserError(f"{path}: exported for {w}x{h} images, the config's network size is "
                            f"{size[0]}x{size[1]} (export it again)")
        self.uses_ir = self.channels == 4
        self.meta = json.loads(props.get("minequad.meta", "{}"))
        if checkpoint is not None and Path(checkpoint).is_file() \
                and props.get("minequad.checkpoint_sha256") != sha256(checkpoint):
            log.warning("%s was exported from other weights than %s", path, checkpoint)
        self.device = torch.device("cpu" if self.providers[0] == PREFERRED[-1] else "cuda")
        log.info("artifacts: onnxruntime %s (%s), asked %s, runs %s, %d intra-op threads", path.name, variant,
                 ", ".join(self.providers_asked), ", ".join(self.providers), threads)

    def logits(self, rgb: np.ndarray, ir: np.ndarray | None) -> torch.Tensor:
        """(classes, H, W) or (B, classes, H, W) scores, as ``Segmenter.logits`` (a CPU tensor)."""
        single = rgb.ndim == 3
        if single:
            rgb, ir = rgb[None], (ir[None] if ir is not None else None)
        if rgb.shape[1:3] != self.size[::-1]:
            raise ValueError(f"{self.path.name}: takes {self.size[0]}x{self.size[1]} images, got "
                             f"{rgb.shape[2]}x{rgb.shape[1]}")
        if self.uses_ir and ir is None:
            raise ValueError(f"{self.path.name}: an RGB + IR model needs the IR image")
        x = normalise(rgb, ir if self.uses_ir else None)
        out = torch.from_numpy(self.session.run(None, {INPUT: x})[0])
        return out[0] if single else out

    def predict(self, rgb: np.ndarray, ir: np.ndarray | None) -> np.ndarray:
        """(H, W) or (B, H, W) uint8 class ids."""
        return self.logits(rgb, ir).argmax(-3).to(torch.uint8).numpy()


def onnx_file(onnx_dir: Path | None, checkpoint: Path, variant: str, size: tuple[int, int]) -> Path:
    """``onnx_dir/<variant>.onnx`` if a directory is given, else the checkpoint's export in the cache
    (made now if needed)."""
    from minequad.artifacts.onnx_export import cached

    if onnx_dir is None:
        return cached(checkpoint, variant, size)
    f = Path(onnx_dir) / f"{variant}.onnx"
    if not f.is_file():
        raise UserError(f"artifacts.segmenter.onnx: {f}: no such file "
                        f"(write it with `minequad artifacts export-onnx --out {onnx_dir}`)")
    return f
