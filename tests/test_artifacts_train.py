"""ERFNet learns from rendered frames; the artifacts CLI rejects bad input with one line."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # noqa: E402 - before mujoco's first import

import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from minequad.artifacts.dataset import Frames, render_mine  # noqa: E402
from minequad.artifacts.evaluate import iou  # noqa: E402
from minequad.artifacts.segment import Segmenter, save_checkpoint  # noqa: E402
from minequad.artifacts.train import class_weights, train  # noqa: E402


@pytest.fixture(scope="module")
def mine_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("mine") / "small"
    cmd = [sys.executable, "-m", "minequad.cli", "mine", "generate", "--length-m", "80", "--seed", "3",
           "--out", str(out)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return out


@pytest.fixture(scope="module")
def frames(mine_dir) -> Frames:
    return render_mine(mine_dir, n_artifact=3, n_negative=0, size=(224, 128), seed=0, far_m=5.0)


def test_rendered_frames_have_labels_ir_and_depth(frames):
    assert frames.rgb.shape[1:] == (128, 224, 3) and frames.label.shape[1:] == (128, 224)
    assert frames.label.max() > 0, "no artifact in any frame looking at artifacts"
    assert np.count_nonzero(frames.depth) > 0.1 * frames.depth.size  # stereo ranges the rock
    assert 5.0 < float(np.median(frames.ir)) < 20.0  # rock temperature
    w = class_weights(frames.label)
    assert w[0] == 1.0 and w[frames.label.max()] > 1.0  # rare classes weigh more


def test_tiny_erfnet_overfits_rendered_frames(frames, tmp_path):
    torch.set_num_threads(1)
    net, rec = train(frames, in_channels=4, width=0.25, iters=150, batch_size=3, crop=(128, 224), lr=5e-3,
                     seed=0, log_every=0)
    assert rec["loss_last"] < 0.35 * rec["loss_first"], rec
    path = tmp_path / "tiny.pt"
    save_checkpoint(path, {"rgb_ir": {"model": net, "meta": rec}})
    pred = Segmenter(path).predict(frames.rgb, frames.ir.astype(np.float32))
    # the class with most pixels is found (recall), and the rock stays rock
    big = int(np.argmax(np.bincount(frames.label.ravel(), minlength=6)[1:])) + 1
    truth = frames.label == big
    assert np.count_nonzero(truth & (pred == big)) > 0.4 * np.count_nonzero(truth)
    assert iou(pred, frames.label)[0] > 0.9


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "minequad.cli", "artifacts", *args], capture_output=True,
                          text=True)


def test_cli_bad_input(tmp_path):
    r = _cli("dataset", "--mine", str(tmp_path), "--out", str(tmp_path / "d"))
    assert r.returncode == 2 and "not a mine directory" in r.stderr and "Traceback" not in r.stderr
    r = _cli("train", "--data", str(tmp_path / "none.npz"), "--out", str(tmp_path / "m.pt"))
    assert r.returncode == 2 and "none.npz" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "bad.npz").write_bytes(b"junk")
    r = _cli("train", "--data", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "m.pt"))
    assert r.returncode == 2 and "bad.npz" in r.stderr and "Traceback" not in r.stderr
    r = _cli("train", "--data", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "m.pt"),
             "--variants", "ir")
    assert r.returncode == 2 and "--variants" in r.stderr
    r = _cli("detect", "--mine", str(tmp_path))
    assert r.returncode == 2 and "not a mine directory" in r.stderr
    r = _cli("detect", "--mine", str(tmp_path), "--config", str(tmp_path / "nope.yaml"))
    assert r.returncode == 2 and "nope.yaml" in r.stderr
    (tmp_path / "a.yaml").write_text("cluster:\n  distance_m: -1\n")
    r = _cli("detect", "--mine", str(tmp_path), "--config", str(tmp_path / "a.yaml"))
    assert r.returncode == 2 and "a.yaml" in r.stderr and "distance_m" in r.stderr
