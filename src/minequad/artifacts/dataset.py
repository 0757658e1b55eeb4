"""Training frames from the simulator: the robot placed where it sees artifacts (and where it does not).

Each frame is what the network sees: the ZED left RGB and the Boson temperature registered into it
(:func:`minequad.artifacts.geometry.register_thermal` with the frame's own stereo depth), both at
the network's input size, and the ground-truth class of every pixel from the simulator's
segmentation of the left camera (nearest-neighbour resampled). Poses look at an artifact from
1-15 m along the tunnel centreline (yaw jittered so it is not always centred) or, for hard
negatives, anywhere along the tunnels (rock, rails, junctions, staging area); the headlight's
brightness varies per frame. One ``.npz`` per mine; an output, never a commit.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from minequad.artifacts.config import SegmenterConfig
from minequad.artifacts.geometry import register_thermal, vision60_rig
from minequad.messages import Pose, SegmentationImage, StereoFrame, ThermalImage

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Frames:
    rgb: np.ndarray  # (N, H, W, 3) uint8
    ir: np.ndarray  # (N, H, W) float16, degrees C
    label: np.ndarray  # (N, H, W) uint8 class ids
    depth: np.ndarray  # (N, H, W) float16 stereo depth, 0 = none

    def __len__(self) -> int:
        return len(self.rgb)

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, rgb=self.rgb, ir=self.ir, label=self.label, depth=self.depth)

    @staticmethod
    def load(paths: list[Path]) -> Frames:
        parts = [np.load(p) for p in paths]
        return Frames(*(np.concatenate([q[k] for q in parts]) for k in ("rgb", "ir", "label", "depth")))


def network_inputs(stereo: StereoFrame, thermal: ThermalImage | None, size: tuple[int, int],
                   fallback_m: float, boson_from_zed: np.ndarray | None = None,
                   ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """(rgb, registered IR, depth) at the network's ``size`` = (W, H); IR None without ``thermal``;
    ``boson_from_zed``: the rig's (default: the Vision 60 MJCF's)."""
    w, h = size
    rgb = cv2.resize(stereo.left, (w, h), interpolation=cv2.INTER_AREA)
    depth = cv2.resize(stereo.depth, (w, h), interpolation=cv2.INTER_NEAREST)
    if thermal is None:
        return rgb, None, depth
    k = stereo.intrinsics.scaled(w, h)
    rig = vision60_rig().boson_from_zed if boson_from_zed is None else boson_from_zed
    ir = register_thermal(depth, k, thermal.temperature_c, thermal.intrinsics, rig, fallback_m)
    return rgb, ir, depth


def resize_labels(seg: SegmentationImage, size: tuple[int, int]) -> np.ndarray:
    return cv2.resize(seg.class_id, size, interpolation=cv2.INTER_NEAREST)


def centreline(meta: dict, step_m: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step_m`` along every drift's polyline, and the drift's width at each."""
    pts, widths = [], []
    for e in meta["edges"]:
        poly = np.asarray(e["polyline"], float)
        for a, b in zip(poly[:-1], poly[1:], strict=True):
            n = max(1, int(np.ceil(np.linalg.norm(b - a) / step_m)))
            t = np.arange(n)[:, None] / n
            pts.append(a + t * (b - a))
            widths.append(np.full(n, float(e["width_m"])))
    return np.concatenate(pts), np.concatenate(widths)


def sample_poses(meta: dict, n_artifact: int, n_negative: int, rng: np.random.Generator,
                 near_m: float = 1.0, far_m: float = 15.0) -> list[tuple[float, float, float, float]]:
    """(x, y, yaw, z) poses: looking at artifacts from ``near_m``-``far_m``, then anywhere."""
    pts, widths = centreline(meta)
    arts = [np.asarray(a["position"], float) for a in meta.get("artifacts", [])]
    poses = []
    for i in range(n_artifact if arts else 0):
        a = arts[i % len(arts)]
        d = np.linalg.norm(pts[:, :2] - a[:2], axis=1)
        cand = np.flatnonzero((d >= near_m + 0.5) & (d <= far_m) & (np.abs(pts[:, 2] - a[2]) < 3.0))
        if len(cand) == 0:
            continue
        j = rng.choice(cand)
        p = pts[j, :2] + rng.uniform(-0.25, 0.25, 2) * widths[j] * 0.5
        yaw = float(np.arctan2(a[1] - p[1], a[0] - p[0]) + rng.uniform(-0.35, 0.35))
        poses.append((float(p[0]), float(p[1]), yaw, float(pts[j, 2])))
    for _ in range(n_negative):
        j = rng.integers(len(pts))
        p = pts[j, :2] + rng.uniform(-0.25, 0.25, 2) * widths[j] * 0.5
        poses.append((float(p[0]), float(p[1]), float(rng.uniform(-np.pi, np.pi)), float(pts[j, 2])))
    return poses


class Placer:
    """Puts a kinematic robot at (x, y, yaw) on the floor of a SimBackend's world (its simulator-only
    ``teleport``) and lets its cameras take one frame there; the stereo, thermal and segmentation ticks
    all fire at 5 Hz together. The camera's pose is the simulator's ground truth: these are labels."""

    def __init__(self, backend, robot: str = "robot1") -> None:
        self.backend, self.robot = backend, robot
        self.latest: dict[str, object] = {}
        have = backend.capabilities(robot).streams
        self.streams = [s for s in ("stereo", "thermal", "segmentation") if s in have]  # thermal may be off
        for s in self.streams:
            backend.subscribe(robot, s, lambda m, s=s: self.latest.__setitem__(s, m))

    def place(self, x: float, y: float, yaw: float, z: float) -> bool:
        """``z``: about the floor height there (the drift's centreline); the floor is found below it."""
        return self.backend.teleport(self.robot, x, y, yaw, z)

    def frame(self, brightness: float = 1.0
              ) -> tuple[StereoFrame, ThermalImage | None, SegmentationImage, Pose] | None:
        self.backend.set_headlight(self.robot, brightness)
        self.latest.clear()
        rate = 5.0
        t = (np.floor(self.backend.clock.now() * rate + 1e-6) + 1) / rate
        self.backend.advance(t)
        if len(self.latest) < len(self.streams) or self.backend.state(self.robot).fallen:  # too steep here
            return None
        return (self.latest["stereo"], self.latest.get("thermal"), self.latest["segmentation"],  # type: ignore
                self.backend.true_site_pose(self.robot, "zed_left"))


def render_mine(mine_dir: Path, n_artifact: int, n_negative: int, size: tuple[int, int], seed: int,
                fallback_m: float | None = None, far_m: float = 15.0) -> Frames:
    """Frames of one mine (see the module docstring); ``fallback_m`` None: the segmenter config's."""
    import json

    from minequad.backends.sim import SimBackend, SimBackendConfig

    if fallback_m is None:
        fallback_m = SegmenterConfig().fallback_m
    meta = json.loads((Path(mine_dir) / "mine.json").read_text())
    rng = np.random.default_rng(seed)
    cfg = SimBackendConfig(seed=seed).only(["stereo", "thermal", "segmentation"])
    backend = SimBackend.from_mine(Path(mine_dir), 1, "kinematic", cfg)
    placer = Placer(backend)
    out: dict[str, list[np.ndarray]] = {"rgb": [], "ir": [], "label": [], "depth": []}
    try:
        for i, (x, y, yaw, z) in enumerate(sample_poses(meta, n_artifact, n_negative, rng, far_m=far_m)):
            if not placer.place(x, y, yaw, z):
                continue
            got = placer.frame(float(rng.uniform(0.6, 1.3)))
            if got is None:
                continue
            stereo, thermal, seg, _ = got
            rgb, ir, depth = network_inputs(stereo, thermal, size, fallback_m)
            out["rgb"].append(rgb)
            out["ir"].append(ir.astype(np.float16))
            out["label"].append(resize_labels(seg, size))
            out["depth"].append(depth.astype(np.float16))
            if i % 50 == 0:
                log.info("%s: frame %d", mine_dir, i)
    finally:
        backend.close()
    return Frames(*(np.stack(out[k]) for k in ("rgb", "ir", "label", "depth")))
