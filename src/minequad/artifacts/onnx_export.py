"""ONNX export of the checkpoint's networks, for the robot's Jetson (onnxruntime or TensorRT).

One file per variant, ``<variant>.onnx``: the network as the torch segmenter runs it (batch norms
folded), input ``input`` (B, C, H, W) float32 normalised as ``segment.normalise`` does, output
``logits`` (B, classes, H, W). H and W are fixed to the config's network size (TensorRT builds its
fastest engines for static shapes); the batch is free. Opset 17 and IR version 8: the newest that
TensorRT 8.5 (JetPack 5.1, the last JetPack for the AGX Xavier) parses, and old enough for the
onnxruntime builds made for JetPack 5.

The legacy TorchScript exporter (``dynamo=False``) is used: it needs no onnxscript, writes opset 17
directly and exports in well under a second; the torch.export one took 8-12 s per model here and
writes opset 18. Torch is pinned below 2.14, where the legacy exporter still exists.

Each file carries the variant, architecture, classes, input size, the checkpoint's SHA-256 and the
model's training record as ONNX metadata, so a file can be checked against the stack that loads it.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import warnings
from pathlib import Path

import torch

from minequad.artifacts.erfnet import fold_batch_norms
from minequad.artifacts.segment import ARCHS_BY_CLASS, _raw, load_model
from minequad.errors import UserError
from minequad.messages import ARTIFACT_CLASSES

OPSET = 17
IR_VERSION = 8  # the IR of opset 17 (onnx.helper.VERSION_TABLE)
INPUT, OUTPUT = "input", "logits"


def require(package: str, purpose: str):
    """The imported module, or a one-line UserError naming the package and the extra that has it."""
    import importlib

    try:
        return importlib.import_module(package)
    except ImportError:
        raise UserError(f"{purpose}: the {package} package is not installed "
                        f"(pip install 'minequad[onnx]')") from None


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def variants(checkpoint: Path) -> list[str]:
    """The checkpoint's model names (UserError if it is not a checkpoint)."""
    if not Path(checkpoint).is_file():
        raise UserError(f"{checkpoint}: no ERFNet checkpoint there (train one: `minequad artifacts train`)")
    return list(_raw(checkpoint)["models"])


def export_model(checkpoint: Path, variant: str, out: Path, size: tuple[int, int]) -> Path:
    """Write ``variant`` of ``checkpoint`` as ONNX to ``out`` (atomically: a reader never sees half a
    file) for network input ``size`` (W, H)."""
    onnx = require("onnx", "ONNX export")
    w, h = size
    net, meta = load_model(checkpoint, variant, torch.device("cpu"))
    net = fold_batch_norms(net)
    x = torch.zeros(1, net.in_channels, h, w)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        # the legacy exporter's deprecation notice, and the tracer's note that the forward's shape
        # checks become constants (they are: H and W are fixed in the file)
        warnings.filterwarnings("ignore", message=".*legacy TorchScript-based ONNX export.*")
        warnings.filterwarnings("ignore", message=".*will be removed.*")
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
        torch.onnx.export(net, (x,), buf, dynamo=False, opset_version=OPSET, input_names=[INPUT],
                          output_names=[OUTPUT], dynamic_axes={INPUT: {0: "batch"}, OUTPUT: {0: "batch"}})
    model = onnx.load_from_string(buf.getvalue())
    model.ir_version = IR_VERSION
    props = {
        "minequad.variant": variant, "minequad.arch": ARCHS_BY_CLASS[type(net).__name__],
        "minequad.classes": json.dumps(list(ARTIFACT_CLASSES)), "minequad.size": f"{w}x{h}",
        "minequad.checkpoint_sha256": sha256(checkpoint), "minequad.meta": json.dumps(meta),
    }
    for k, v in props.items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(model.SerializeToString())
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide it from the robot's service user
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def export_all(checkpoint: Path, out_dir: Path, size: tuple[int, int],
               names: list[str] | None = None) -> list[Path]:
    """``out_dir/<variant>.onnx`` for each of ``names`` (default: every model in the checkpoint)."""
    have = variants(checkpoint)
    names = have if names is None else names
    bad = [n for n in names if n not in have]
    if bad or not names:
        raise UserError(f"{checkpoint}: no model {', '.join(bad) or '(none asked)'} (has {', '.join(have)})")
    if Path(out_dir).exists() and not Path(out_dir).is_dir():
        raise UserError(f"{out_dir}: exists and is not a directory")
    return [export_model(checkpoint, n, Path(out_dir) / f"{n}.onnx", size) for n in names]


def cache_root() -> Path:
    """Where exports made on first use go: ``$XDG_CACHE_HOME/minequad/onnx`` (default ~/.cache)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "minequad" / "onnx"


def cached(checkpoint: Path, variant: str, size: tuple[int, int]) -> Path:
    """The variant's ONNX file for this checkpoint's exact bytes and ``size``, exported if not there yet.
    Keyed by content hash, so a retrained checkpoint at the same path never runs a stale export."""
    if not Path(checkpoint).is_file():
        raise UserError(f"{checkpoint}: no ERFNet checkpoint there (train one: `minequad artifacts train`)")
    w, h = size
    f = cache_root() / f"{sha256(checkpoint)[:16]}-{w}x{h}-opset{OPSET}" / f"{variant}.onnx"
    if not f.is_file():
        try:
            export_model(checkpoint, variant, f, size)
        except OSError as e:
            raise UserError(f"{f.parent}: cannot write the ONNX cache ({e.strerror or e}); export with "
                            "`minequad artifacts export-onnx --out DIR`, set artifacts.segmenter.onnx"
                            ) from None
    return f
