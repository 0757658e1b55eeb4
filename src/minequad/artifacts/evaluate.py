"""Scoring artifact detection: segmentation IoU and DARPA-style report scoring on a traverse.

``walk_past`` places the robot along each chosen artifact's drift centreline, from ``before_m``
ahead of it to ``after_m`` past it, one stereo frame per ``step_m`` (0.25 m at 5 Hz is
1.25 m/s), and feeds every ArtifactNode the same frames. Poses are the simulator's true LiDAR
pose (the mapper's error is not part of this score) and a keyframe every ``keyframe_m``.
``score`` applies the SubT rule: a report counts when a ground-truth artifact of its type lies
within 5 m.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from minequad.artifacts.dataset import Placer
from minequad.messages import ARTIFACT_CLASSES


def iou(pred: np.ndarray, truth: np.ndarray, num_classes: int = len(ARTIFACT_CLASSES)) -> np.ndarray:
    """Per-class intersection over union over all pixels of all frames (NaN: class absent from both)."""
    out = np.full(num_classes, np.nan)
    for c in range(num_classes):
        p, t = pred == c, truth == c
        union = np.count_nonzero(p | t)
        if union:
            out[c] = np.count_nonzero(p & t) / union
    return out


def on_drift(meta: dict, drift: int, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Point and unit tangent at arc length ``s`` along a drift's centreline."""
    poly = np.asarray(next(e for e in meta["edges"] if e["id"] == drift)["polyline"], float)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    s = float(np.clip(s, 0.0, cum[-1]))
    p = np.array([np.interp(s, cum, poly[:, k]) for k in range(3)])
    i = int(np.clip(np.searchsorted(cum, s), 1, len(poly) - 1))
    t = poly[i] - poly[i - 1]
    return p, t / max(float(np.linalg.norm(t)), 1e-9)


def pick_artifacts(meta: dict, per_type: int, seed: int = 0) -> list[int]:
    """Up to ``per_type`` artifact indices of each type (seeded choice)."""
    rng = np.random.default_rng(seed)
    out = []
    for t in ARTIFACT_CLASSES[1:]:
        idx = [i for i, a in enumerate(meta["artifacts"]) if a["type"] == t and "drift" in a]
        out += sorted(rng.permutation(idx)[:per_type].tolist())
    return sorted(out)


@dataclass
class WalkResult:
    frames: int = 0
    in_view: set[int] = field(default_factory=set)  # artifact indices seen by the left camera
    seconds: float = 0.0
    phone_error_m: list[float] = field(default_factory=list)


def walk_past(mine_dir: Path, nodes: list, backend, artifacts: list[int], before_m: float = 10.0,
              after_m: float = 2.0, step_m: float = 0.25, keyframe_m: float = 3.0,
              min_view_pixels: int = 40, min_view_frames: int = 3) -> WalkResult:
    """Drive every node in ``nodes`` (ArtifactNodes on ``backend``'s robot1) past ``artifacts``."""
    meta = json.loads((Path(mine_dir) / "mine.json").read_text())
    placer = Placer(backend)
    res = WalkResult()
    seen_px: dict[int, int] = {}
    kf_next = 0
    last_kf: np.ndarray | None = None
    t0 = time.perf_counter()
    for a in artifacts:
        art = meta["artifacts"][a]
        s_end = art["s_m"] + after_m
        s = art["s_m"] - before_m
        while s <= s_end:
            p, tan = on_drift(meta, art["drift"], s)
            s += step_m
            if not placer.place(float(p[0]), float(p[1]), float(np.arctan2(tan[1], tan[0])), float(p[2])):
                continue
            # where it stands until the frame (Bluetooth scans)
            here = backend.true_site_pose(placer.robot, "lidar").matrix()
            for n in nodes:
                n.poses.add(backend.clock.now() + 1e-6, here)
            got = placer.frame()
            if got is None:
                continue
            stereo, thermal, seg, _ = got
            lidar = backend.true_site_pose(placer.robot, "lidar").matrix()
            if last_kf is None or np.linalg.norm(lidar[:3, 3] - last_kf[:3, 3]) >= keyframe_m:
                for n in nodes:
                    n.keyframes[kf_next] = lidar.copy()
                kf_next += 1
                last_kf = lidar
            for n in nodes:
                n.poses.add(stereo.stamp, lidar)
                n.tick(stereo.stamp)
            res.frames += 1
            inst, cnt = np.unique(seg.instance_id[seg.instance_id >= 0], return_counts=True)
            for i in inst[cnt >= min_view_pixels].tolist():
                seen_px[i] = seen_px.get(i, 0) + 1
    # "in view": the left camera saw at least ``min_view_pixels`` of it in ``min_view_frames`` frames
    res.in_view = {i for i, n in seen_px.items() if n >= min_view_frames}
    res.seconds = time.perf_counter() - t0
    return res


def score(reports: list[tuple[str, np.ndarray, float]], meta: dict, in_view: set[int],
          radius_m: float = 5.0) -> dict:
    """DARPA scoring of (type, map position, confidence) reports against the mine's artifacts.

    A report scores when an artifact of its type lies within ``radius_m`` (each artifact scores
    once: the nearest report). ``found`` counts in-view artifacts scored; ``false_reports`` the
    reports that are within ``radius_m`` of no artifact of their type.
    """
    arts = [(a["type"], np.asarray(a["position"], float)) for a in meta["artifacts"]]
    best: dict[int, float] = {}
    false = 0
    conf_true, conf_false = [], []
    for typ, pos, conf in reports:
        d = [(np.linalg.norm(p - pos), i) for i, (t, p) in enumerate(arts) if t == typ]
        d = [x for x in d if x[0] <= radius_m]
        if not d:
            false += 1
            conf_false.append(conf)
            continue
        conf_true.append(conf)
        dist, i = min(d)
        best[i] = min(best.get(i, np.inf), float(dist))
    found = {i: e for i, e in best.items() if i in in_view}
    return {
        "in_view": len(in_view), "found": len(found), "found_fraction": len(found) / max(len(in_view), 1),
        "reports": len(reports), "false_reports": false,
        "mean_error_m": float(np.mean(list(found.values()))) if found else None,
        "confidence_true_mean": float(np.mean(conf_true)) if conf_true else None,
        "confidence_false_mean": float(np.mean(conf_false)) if conf_false else None,
        "found_per_type": {t: sum(1 for i in found if arts[i][0] == t) for t in ARTIFACT_CLASSES[1:]},
        "in_view_per_type": {t: sum(1 for i in in_view if arts[i][0] == t) for t in ARTIFACT_CLASSES[1:]},
    }


def phone_errors(node, meta: dict) -> dict[int, float]:
    """Artifact index -> distance from the node's Bluetooth estimate to the phone (heard phones)."""
    from minequad.sensors.bluetooth import phone_mac

    out = {}
    for i, a in enumerate(meta["artifacts"]):
        est = node.phones.estimate(phone_mac(i))
        if a["type"] == "cell_phone" and est is not None:
            out[i] = float(np.linalg.norm(est - np.asarray(a["position"], float)))
    return out


def node_reports(node) -> list[tuple[str, np.ndarray, float]]:
    """(type, map position, confidence) of every artifact a node has reported (latest versions)."""
    return [(r.type, node.map_position(r), r.confidence) for r in node.reports.values()]
