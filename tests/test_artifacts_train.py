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

from minequad.artifacts import train as training  # noqa: E402
from minequad.artifacts.corpus import SEEDS, TEST_PRESETS, corpus_mines, random_config  # noqa: E402
from minequad.artifacts.dataset import Frames, render_mine  # noqa: E402
from minequad.artifacts.evaluate import iou  # noqa: E402
from minequad.artifacts.segment import Segmenter, save_checkpoint  # noqa: E402
from minequad.artifacts.train import augment, class_weights, train  # noqa: E402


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
    net, rec = train(frames, in_channels=4, width=0.25, iters=200, batch_size=3, crop=(128, 224), lr=5e-3,
                     seed=0, log_every=0, augmented=False)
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
    r = _cli("train", "--corpus", str(tmp_path / "none"), "--out", str(tmp_path / "m.pt"))
    assert (r.returncode == 2 and "none" in r.stderr and "no train mines" in r.stderr
            and "Traceback" not in r.stderr)
    for split in ("train", "val"):
        (tmp_path / "c" / split).mkdir(parents=True)
        (tmp_path / "c" / split / f"{split}1.npz").write_bytes(b"junk")
        (tmp_path / "c" / split / f"{split}1.json").write_text("{}")
    r = _cli("train", "--corpus", str(tmp_path / "c"), "--out", str(tmp_path / "m.pt"))
    assert r.returncode == 2 and "does not load" in r.stderr and "Traceback" not in r.stderr
    r = _cli("train", "--corpus", str(tmp_path / "c"), "--out", str(tmp_path / "m.pt"), "--variants", "ir")
    assert r.returncode == 2 and "--variants" in r.stderr
    r = _cli("train", "--corpus", str(tmp_path / "c"), "--out", str(tmp_path / "m.pt"), "--loss", "focal")
    assert r.returncode == 2 and "--loss" in r.stderr
    r = _cli("corpus", "--out", str(tmp_path / "c"), "--splits", "holdout")
    assert r.returncode == 2 and "holdout" in r.stderr and "Traceback" not in r.stderr
    r = _cli("detect", "--mine", str(tmp_path))
    assert r.returncode == 2 and "not a mine directory" in r.stderr
    r = _cli("detect", "--mine", str(tmp_path), "--config", str(tmp_path / "nope.yaml"))
    assert r.returncode == 2 and "nope.yaml" in r.stderr
    (tmp_path / "a.yaml").write_text("cluster:\n  distance_m: -1\n")
    r = _cli("detect", "--mine", str(tmp_path), "--config", str(tmp_path / "a.yaml"))
    assert r.returncode == 2 and "a.yaml" in r.stderr and "distance_m" in r.stderr


def test_corpus_splits_by_mine_and_keeps_the_niosh_courses_for_test():
    mines = corpus_mines()
    by = {s: {m.name for m in mines if m.split == s} for s in ("train", "val", "test")}
    assert len(by["train"]) >= 30 and len(by["val"]) >= 5
    assert not (by["train"] & by["val"]) and not ((by["train"] | by["val"]) & by["test"])
    assert set(TEST_PRESETS) <= by["test"] and all(p.startswith("niosh") for p in TEST_PRESETS)
    assert not set(SEEDS["train"]) & set(SEEDS["val"]) and not set(SEEDS["val"]) & set(SEEDS["test"])
    favoured = {max(m.config["floor_weights"], key=m.config["floor_weights"].get) for m in mines
                if m.split == "train"}
    assert favoured == {"concrete", "gravel", "rail", "ruts", "mud", "rubble"}  # every floor kind leads
    assert random_config(1003) == random_config(1003) != random_config(1004)


def test_augment_only_removes_artifact_pixels_and_is_seeded(frames):
    i = int(np.argmax((frames.label > 0).reshape(len(frames), -1).sum(1)))
    rgb, ir, lab = frames.rgb[i].astype(np.float32), frames.ir[i].astype(np.float32), frames.label[i]
    outs = []
    for _ in range(2):
        rng = np.random.default_rng(5)
        outs.append([augment(rgb.copy(), ir.copy(), lab.copy(), rng) for _ in range(30)])
    for (r1, t1, l1), (r2, t2, l2) in zip(*outs, strict=True):
        assert np.array_equal(r1, r2) and np.array_equal(t1, t2) and np.array_equal(l1, l2)
        assert r1.min() >= 0 and r1.max() <= 255 and np.isfinite(t1).all()
        changed = l1 != lab
        assert np.all(l1[changed] == 0)  # occluders hide artifacts; nothing becomes an artifact
    assert any(np.any(o[2] != lab) for o in outs[0]) or any(not np.array_equal(o[0], rgb) for o in outs[0])


def test_training_resumes_where_it_stopped(frames, tmp_path, monkeypatch):
    torch.set_num_threads(1)
    kw = dict(in_channels=4, width=0.25, iters=12, batch_size=2, crop=(64, 96), seed=3, log_every=0,
              val=frames, val_every=4)
    whole, rec = train(frames, **kw, state=tmp_path / "a.state")
    calls = {"n": 0}
    real = training.batch

    def interrupted(*a, **k):
        calls["n"] += 1
        if calls["n"] == 7:  # Ctrl-C after the check at iteration 4
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(training, "batch", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train(frames, **kw, state=tmp_path / "b.state")
    monkeypatch.setattr(training, "batch", real)
    resumed, rec2 = train(frames, **kw, state=tmp_path / "b.state")
    for (k, a), b in zip(whole.state_dict().items(), resumed.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    assert rec["val_history"] == rec2["val_history"] and len(rec["val_history"]) == 3
    assert rec["selected_iter"] in (4, 8, 12)
