"""Artifact detection benchmark (paper Sec. VII) on a mine the network never saw (NIOSH EX).

1. Segmentation: held-out frames of the generated NIOSH EX course (preset ``niosh-ex``, a test mine
   of the corpus: training and model selection used other mines, ``minequad.artifacts.corpus``),
   rendered as in training (views of artifacts from 1-15 m and
   random poses). Per-class IoU over all pixels and mIoU over the five artifact classes for
   ERFNet on RGB + registered IR (ours) and the baseline: the same ERFNet trained the same way
   (same frames, seed, iterations, class-balanced loss) on RGB only. Both are in the committed
   checkpoint; the baseline measures what the Boson adds. Inference ms per frame on the CPU
   (1 thread, network only, and the node's whole frame: resize, IR registration, network); the
   network as the segmenter runs it (batch norms folded, channels_last) and, in the same run, as
   loaded (eager), with the largest difference of their scores on the timed frame.
2. End to end: the robot walks past ``--per-type`` artifacts of each type along their drifts
   (10 m before to 2 m past, 0.25 m per 5 Hz stereo frame; poses are the simulator's true LiDAR
   pose, so the mapper's error is excluded) with stereo, thermal and Bluetooth; every report is
   scored the DARPA way: a ground-truth artifact of the same type within 5 m. ``found_fraction``
   = in-view artifacts reported within 5 m / artifacts in view (>= 40 px of it in the 672x376 left
   image in >= 3 frames), ``false_reports`` = reports near no artifact of their type, ``mean_error_m`` of the
   found ones; ``phone_error_m``: the Bluetooth estimate (robot position at the strongest RSSI).

3. Clustering: the detection filter (``ClusterFilter``: placements kept until their keyframe moves,
   only the clusters a detection can change recomputed) against the filter as first written (every
   detection re-placed and every cluster recomputed on every detection), on the same synthetic
   stream of detections with a pose graph every 50; CPU ms per detection and whether both give
   bit-identical clusters.

Targets (ours): mIoU > baseline; >= 80 % of in-view artifacts within 5 m (the paper localised 1
of its 4-5 detections within 5 m); network >= 5 Hz on one CPU thread (<= 200 ms, the minimum
of 15 runs: the machine is shared, so the median and the load average are printed too).

Prints one JSON object as the last line.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from minequad.artifacts.cluster import ClusterFilter, Detection  # noqa: E402
from minequad.artifacts.config import ArtifactsConfig, ClusterConfig, SegmenterConfig  # noqa: E402
from minequad.artifacts.dataset import render_mine  # noqa: E402
from minequad.artifacts.evaluate import (  # noqa: E402
    iou,
    node_reports,
    phone_errors,
    pick_artifacts,
    score,
    walk_past,
)
from minequad.artifacts.node import ArtifactNode  # noqa: E402
from minequad.artifacts.segment import Segmenter, load_model, normalise  # noqa: E402
from minequad.backends.sim import SimBackend, SimBackendConfig  # noqa: E402
from minequad.messages import ARTIFACT_CLASSES, Pose  # noqa: E402
from minequad.runtime import Bus  # noqa: E402


def _r(v: float | None, n: int = 2) -> float | None:
    return None if v is None else round(float(v), n)


class ReplaceAll(ClusterFilter):
    """Baseline: every detection re-placed and every cluster recomputed on every detection."""

    def _replace_moved(self, keyframes: dict) -> set[int]:
        for i, d in enumerate(self.detections):
            self._placed[i] = self.map_position(d, keyframes)
        return set(range(len(self.clusters)))


def clustering(n: int = 1500, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    truth = rng.uniform(-60, 60, (40, 3))  # 40 artifacts seen again and again, plus false ones
    kfs0 = {k: Pose.from_xy_yaw(3.0 * k, 0.0, 0.0).matrix() for k in range(30)}
    dets = []
    for i in range(n):
        a = int(rng.integers(len(truth)))
        seen = rng.random() < 0.7
        p = truth[a] + rng.normal(0, 0.3, 3) if seen else rng.uniform(-60, 60, 3)
        k = int(rng.integers(30))
        dets.append(Detection(i * 0.2, a % 5, k, p - kfs0[k][:3, 3]))  # relative to keyframe k
    out = {}
    for name, cls in (("ours", ClusterFilter), ("baseline", ReplaceAll)):
        f, kfs, t = cls(ClusterConfig()), dict(kfs0), time.process_time()
        for i, d in enumerate(dets):
            if i % 50 == 49:  # a pose graph: every keyframe moves a little
                kfs = {k: m @ Pose.from_xy_yaw(0.01, 0.0, 0.001).matrix() for k, m in kfs.items()}
                f.refresh(kfs)
            f.add(d, kfs)
        out[name] = (1000 * (time.process_time() - t) / n, f.clusters)
    equal = len(out["ours"][1]) == len(out["baseline"][1]) and all(
        np.array_equal(a.position, b.position) and a.confidence == b.confidence
        and len(a.members) == len(b.members) for a, b in zip(out["ours"][1], out["baseline"][1], strict=True))
    return {"cluster_detections": n, "cluster_clusters": len(out["ours"][1]),
            "cluster_ms_per_detection": round(out["ours"][0], 3),
            "cluster_baseline_ms_per_detection": round(out["baseline"][0], 3),
            "cluster_speedup": round(out["baseline"][0] / max(out["ours"][0], 1e-9), 1),
            "cluster_equal": equal}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mine", type=Path, help="held-out mine (default: generate preset niosh-ex)")
    ap.add_argument("--frames", type=int, default=120, help="held-out frames looking at artifacts")
    ap.add_argument("--negatives", type=int, default=40, help="held-out frames at random poses")
    ap.add_argument("--per-type", type=int, default=2, help="artifacts of each type walked past")
    ap.add_argument("--checkpoint", type=Path, default=SegmenterConfig().checkpoint)
    ap.add_argument("--seed", type=int, default=100)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cluster = clustering()
    tmp = tempfile.TemporaryDirectory(prefix="minequad_bench_artifacts_")
    mine = args.mine
    if mine is None:
        mine = Path(tmp.name) / "niosh-ex"
        subprocess.run([sys.executable, "-m", "minequad.cli", "mine", "generate", "--preset", "niosh-ex",
                        "--out", str(mine)], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    meta = json.loads((mine / "mine.json").read_text())
    ours = Segmenter(args.checkpoint, "rgb_ir")
    base = Segmenter(args.checkpoint, "rgb")
    size = SegmenterConfig().size

    # 1. segmentation on held-out frames
    t0 = time.perf_counter()
    frames = render_mine(mine, args.frames, args.negatives, size, args.seed)
    render_s = time.perf_counter() - t0
    seg = {}
    for name, s in (("rgb_ir", ours), ("rgb", base)):
        pred = np.concatenate([s.predict(frames.rgb[i:i + 8], frames.ir[i:i + 8].astype(np.float32))
                               for i in range(0, len(frames), 8)])
        per = iou(pred, frames.label)
        seg[name] = {"iou": {c: (None if np.isnan(v) else round(float(v), 3))
                             for c, v in zip(ARTIFACT_CLASSES, per, strict=True)},
                     "miou": round(float(np.nanmean(per[1:])), 3)}
    x_rgb, x_ir = frames.rgb[:1], frames.ir[:1].astype(np.float32)
    eager = load_model(args.checkpoint, "rgb_ir", ours.device)[0]

    @torch.no_grad()
    def eager_logits() -> torch.Tensor:  # the segmenter before BN folding and channels_last
        return eager(torch.from_numpy(normalise(x_rgb, x_ir)).to(ours.device))

    ms = {}
    for name, f in (("rgb_ir", lambda: ours.predict(x_rgb, x_ir)), ("rgb", lambda: base.predict(x_rgb, x_ir)),
                    ("eager", lambda: eager_logits().argmax(1))):
        f()
        dt = []
        for _ in range(15):
            t = time.perf_counter()
            f()
            dt.append(1000 * (time.perf_counter() - t))
        # the machine is shared: the minimum is the uncontended cost, the median what we got
        ms[name] = (round(float(np.min(dt)), 1), round(float(np.median(dt)), 1))
    folded_error = float((ours.logits(x_rgb, x_ir) - eager_logits()).abs().max())

    # 2. end to end past artifacts
    chosen = pick_artifacts(meta, args.per_type, args.seed)
    cfg = SimBackendConfig(seed=args.seed).only(["stereo", "thermal", "segmentation", "bluetooth"])
    backend = SimBackend.from_mine(mine, 1, "kinematic", cfg)
    try:
        node = ArtifactNode(backend, "robot1", Bus(), ArtifactsConfig(), segmenter=ours)
        node_b = ArtifactNode(backend, "robot1", Bus(), ArtifactsConfig(), segmenter=base)
        walk = walk_past(mine, [node, node_b], backend, chosen)
    finally:
        backend.close()
    e2e = score(node_reports(node), meta, walk.in_view)
    e2e_b = score(node_reports(node_b), meta, walk.in_view)
    phones = phone_errors(node, meta)

    out = {
        "benchmark": "artifacts",
        "mine": "niosh-ex" if args.mine is None else str(args.mine),
        "segmentation_frames": len(frames),
        "miou": seg["rgb_ir"]["miou"], "miou_baseline_rgb": seg["rgb"]["miou"],
        "iou": seg["rgb_ir"]["iou"], "iou_baseline_rgb": seg["rgb"]["iou"],
        "network_ms_cpu_1thread": ms["rgb_ir"][0], "network_ms_cpu_1thread_median": ms["rgb_ir"][1],
        "network_ms_baseline": ms["rgb"][0],
        "network_ms_eager": ms["eager"][0], "network_ms_eager_median": ms["eager"][1],
        "folded_max_abs_logit_error": float(f"{folded_error:.2g}"),
        "load_average_1min": round(os.getloadavg()[0], 1),
        "node_ms_per_frame": round(1000 * float(np.mean(node.infer_s)), 1),
        "walk_frames": walk.frames, "walked_past": len(chosen),
        "in_view": e2e["in_view"], "found": e2e["found"], "found_fraction": round(e2e["found_fraction"], 3),
        "false_reports": e2e["false_reports"], "reports": e2e["reports"],
        "mean_error_m": _r(e2e["mean_error_m"]),
        "found_per_type": e2e["found_per_type"], "in_view_per_type": e2e["in_view_per_type"],
        "confidence_true_reports": _r(e2e["confidence_true_mean"], 3),
        "confidence_false_reports": _r(e2e["confidence_false_mean"], 3),
        "baseline_found_fraction": round(e2e_b["found_fraction"], 3),
        "baseline_false_reports": e2e_b["false_reports"],
        "baseline_mean_error_m": _r(e2e_b["mean_error_m"]),
        "phone_error_m": {str(k): round(v, 2) for k, v in phones.items()},
        "phone_error_mean_m": round(float(np.mean(list(phones.values()))), 2) if phones else None,
        "targets": {"miou": "> baseline", "found_fraction": ">= 0.8", "network_ms_cpu_1thread": "<= 200"},
        "render_s": round(render_s, 1), "walk_s": round(walk.seconds, 1),
        **cluster,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
