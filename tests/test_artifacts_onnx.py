"""The detector on onnxruntime: ONNX exports of the committed checkpoint's networks give the torch
segmenter's scores; the config picks the runtime; missing packages and files are one-line errors."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest

from minequad.artifacts.config import DEFAULT_CHECKPOINT, ArtifactsConfig, SegmenterConfig
from minequad.artifacts.onnx_export import export_all, export_model, variants
from minequad.artifacts.onnx_runtime import OrtSegmenter, choose_providers
from minequad.artifacts.segment import Segmenter, open_segmenter
from minequad.config import load_config
from minequad.errors import UserError

SIZE = SegmenterConfig().size
# ONNX Runtime's CPU kernels against torch's (oneDNN), both float32: they differ by summation order
# only. Measured on these inputs: at most 5.7e-6 in logits up to ~11, no argmax differs.
MAX_ABS = 1e-4
MIN_AGREE = 0.9999


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    return export_all(DEFAULT_CHECKPOINT, tmp_path_factory.mktemp("onnx"), SIZE)


def frames(seed: int, n: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Dark, smooth images with warm and cold patches at the network size (as the mine's look)."""
    w, h = SIZE
    rng = np.random.default_rng(seed)
    rgb = np.stack([cv2.resize(rng.integers(0, 90, (h // 8, w // 8, 3), dtype=np.uint8), (w, h))
                    for _ in range(n)])
    ir = np.stack([cv2.resize(rng.normal(13.0, 6.0, (h // 8, w // 8)).astype(np.float32), (w, h))
                   for _ in range(n)])
    return rgb, ir


def one_line(e: pytest.ExceptionInfo) -> bool:
    return "\n" not in str(e.value) and len(str(e.value)) < 300


def test_every_model_is_exported(exported):
    assert sorted(f.stem for f in exported) == sorted(variants(DEFAULT_CHECKPOINT))
    assert {"rgb_ir", "rgb", "erfnet_rgb_ir"} <= {f.stem for f in exported}  # LR-ASPP and both ERFNets


@pytest.mark.parametrize("variant", ["rgb_ir", "rgb", "erfnet_rgb_ir"])
def test_onnxruntime_equals_torch(exported, variant):
    ref = Segmenter(DEFAULT_CHECKPOINT, variant)
    ort = OrtSegmenter(next(f for f in exported if f.stem == variant), variant, 1, SIZE, DEFAULT_CHECKPOINT)
    assert ort.uses_ir == ref.uses_ir and ort.meta == ref.meta
    assert ort.providers[-1] == "CPUExecutionProvider" and ort.providers[0] == ort.providers_asked[0]
    worst, agree = 0.0, 1.0
    for seed in range(3):
        rgb, ir = frames(seed)
        a, b = ref.logits(rgb, ir).cpu(), ort.logits(rgb, ir)
        assert a.shape == b.shape == (2, 6, SIZE[1], SIZE[0])
        worst = max(worst, float((a - b).abs().max()))
        agree = min(agree, float((a.argmax(1) == b.argmax(1)).float().mean()))
        assert np.array_equal(ort.predict(rgb[0], ir[0]), b[0].argmax(0).numpy())  # one frame
    assert worst < MAX_ABS and agree >= MIN_AGREE, (worst, agree)
    assert len(np.unique(ort.predict(rgb, ir))) > 1  # not one class everywhere: a real comparison
    with pytest.raises(ValueError, match="takes 336x192"):
        ort.predict(rgb[0, :184], ir[0, :184])


def test_config_selects_the_runtime_and_the_cache(exported, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    cfg = load_config(ArtifactsConfig).segmenter
    assert cfg.runtime == "torch" and type(open_segmenter(cfg, "rgb")) is Segmenter
    cfg = load_config(ArtifactsConfig, None, ["segmenter.runtime=onnxruntime",
                                               f"segmenter.onnx={exported[0].parent}"]).segmenter
    seg = open_segmenter(cfg, "rgb")
    assert isinstance(seg, OrtSegmenter) and seg.path == exported[0].parent / "rgb.onnx"
    assert not (tmp_path / "cache").exists()  # a given directory: nothing exported
    # no directory: exported on first use into the cache, keyed by the checkpoint's hash, then reused
    cfg = load_config(ArtifactsConfig, None, ["segmenter.runtime=onnxruntime"]).segmenter
    first = open_segmenter(cfg, "rgb").path
    assert first.is_relative_to(tmp_path / "cache" / "minequad" / "onnx") and first.name == "rgb.onnx"
    stamp = first.stat().st_mtime_ns
    assert open_segmenter(cfg, "rgb").path == first and first.stat().st_mtime_ns == stamp
    with pytest.raises(UserError, match="runtime"):
        load_config(ArtifactsConfig, None, ["segmenter.runtime=tensorrt"])


def test_missing_package_file_or_wrong_file_is_one_line(exported, tmp_path, monkeypatch):
    cfg = SegmenterConfig(runtime="onnxruntime", onnx=tmp_path)
    with pytest.raises(UserError, match="no such file") as e:
        open_segmenter(cfg, "rgb")
    assert one_line(e) and "export-onnx" in str(e.value)
    (tmp_path / "rgb.onnx").write_bytes(b"junk")
    with pytest.raises(UserError, match="rgb.onnx: not a loadable ONNX model") as e:
        open_segmenter(cfg, "rgb")
    assert one_line(e)
    (tmp_path / "rgb_ir.onnx").write_bytes(next(f for f in exported if f.stem == "rgb").read_bytes())
    with pytest.raises(UserError, match="holds model 'rgb', not 'rgb_ir'"):
        open_segmenter(cfg, "rgb_ir")
    with pytest.raises(UserError, match="exported for 336x192.*is 320x192"):
        OrtSegmenter(exported[0], exported[0].stem, size=(320, 192))
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # as if not installed
    with pytest.raises(UserError, match="onnxruntime package is not installed") as e:
        open_segmenter(cfg, "rgb")
    assert one_line(e) and "minequad[onnx]" in str(e.value)
    monkeypatch.setitem(sys.modules, "onnx", None)
    with pytest.raises(UserError, match="onnx package is not installed"):
        export_model(DEFAULT_CHECKPOINT, "rgb", tmp_path / "x.onnx", SIZE)


def test_providers_best_first():
    have = ["AzureExecutionProvider", "CPUExecutionProvider", "CUDAExecutionProvider",
            "TensorrtExecutionProvider"]
    assert choose_providers(have) == ["TensorrtExecutionProvider", "CUDAExecutionProvider",
                                      "CPUExecutionProvider"]
    assert choose_providers(["CPUExecutionProvider", "CUDAExecutionProvider"]) == [
        "CUDAExecutionProvider", "CPUExecutionProvider"]


def test_cli_export_onnx(tmp_path):
    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "minequad.cli", "artifacts", "export-onnx", *args],
                              capture_output=True, text=True)

    r = cli("--out", str(tmp_path / "o"), "--variants", "rgb")
    assert r.returncode == 0, r.stderr
    assert "argmax agreement 1.0" in " ".join(r.stdout.split())
    seg = OrtSegmenter(tmp_path / "o" / "rgb.onnx", "rgb")
    assert not seg.uses_ir and seg.size == SIZE and sorted(p.name for p in (tmp_path / "o").iterdir()) == [
        "rgb.onnx"]
    for args, msg in ((("--variants", "nope"), "no model nope"), (("--size", "30x20"), "--size"),
                      (("--checkpoint", str(tmp_path / "no.pt")), "no.pt")):
        r = cli("--out", str(tmp_path / "p"), *args)
        assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1


def test_export_is_real_onnx(exported):
    import onnx

    m = onnx.load(str(exported[0]))
    assert m.opset_import[0].version == 17 and m.ir_version == 8
    assert {p.key for p in m.metadata_props} >= {"minequad.variant", "minequad.checkpoint_sha256"}
    assert [d.dim_param or d.dim_value for d in m.graph.input[0].type.tensor_type.shape.dim][2:] == [192, 336]
