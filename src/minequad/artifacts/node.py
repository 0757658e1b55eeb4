"""Thin artifact node: stereo + thermal (+ Bluetooth) in, artifact and phone reports on the Bus.

Subscribes to the robot's ``stereo``, ``thermal``, ``bluetooth`` and ``lidar`` streams (the
LiDAR only for its sweep stamps: the mapper's ``{robot}/map/pose`` is that sweep's pose) and
the mapper's ``{robot}/map/pose``, ``{robot}/map/keyframe`` and ``{robot}/map/pose_graph``.
Each tick (the stereo rate) it segments the newest stereo frame with the thermal image nearest
in time (the ``rgb_ir`` model), or the stereo frame alone where the backend has no thermal camera
(the ``rgb`` model: chosen from the backend's capabilities and said in ``note``), localises the
components, clusters them and publishes
:class:`~minequad.messages.ArtifactReport` on ``{robot}/artifacts/report`` (position
relative to ``.keyframe``; id ``{robot}/a<k>``, re-published with the same id when it changes)
and :class:`~minequad.messages.BluetoothReport` on ``{robot}/artifacts/bluetooth``. A report's
confidence is calibrated (:mod:`minequad.artifacts.confidence`) from its cluster's evidence, which it
carries, with a JPEG crop of the cluster's largest view.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from minequad import topics
from minequad.artifacts import localize
from minequad.artifacts.bluetooth import StrongestSignal
from minequad.artifacts.cluster import ClusterFilter, Detection
from minequad.artifacts.confidence import Calibration
from minequad.artifacts.config import ArtifactsConfig
from minequad.artifacts.dataset import network_inputs
from minequad.artifacts.geometry import Rig
from minequad.artifacts.segment import Segmenter, open_segmenter
from minequad.backend import Backend
from minequad.messages import (
    ARTIFACT_CLASSES,
    ArtifactReport,
    BluetoothReport,
    BluetoothScan,
    LidarScan,
    Pose,
    PoseGraph,
    StereoFrame,
    ThermalImage,
)
from minequad.runtime import Bus, Node

log = logging.getLogger(__name__)


class ArtifactNode(Node):
    name = "artifacts"
    streams = ("stereo", "thermal", "bluetooth", "lidar")
    start_offset_s = 0.13

    def __init__(self, backend: Backend, robot: str, bus: Bus, config: ArtifactsConfig | None = None,
                 segmenter: Segmenter | None = None) -> None:
        self.robot, self.bus = robot, bus
        self.cfg = cfg = config or ArtifactsConfig()
        self.rate_hz = cfg.rate_hz
        streams = backend.capabilities(robot).streams
        self.variant = "rgb_ir" if "thermal" in streams else "rgb"
        self.segmenter = segmenter or open_segmenter(cfg.segmenter, self.variant)
        self.calibration = load_calibration(cfg.calibration, self.variant)
        conf = 'calibrated' if self.calibration is not None else 'uncalibrated (the paper ratio)'
        # the onnxruntime segmenter says which provider really runs it (TensorRT, CUDA or the CPU)
        providers = getattr(self.segmenter, "providers", None)
        runtime = f"; onnxruntime on {providers[0]}" if providers else ""
        if "stereo" in streams:
            model = 'RGB + IR' if self.segmenter.uses_ir else 'RGB only: no thermal camera'
            self.note = (f"artifacts: on ({Path(cfg.segmenter.checkpoint).name}, {model}{runtime}; "
                         f"confidence {conf})")
        else:  # what it can still find, said as it is: a status that claims detection would be a lie
            self.note = ("artifacts: Bluetooth phones only (no stereo camera on this backend; "
                         f"confidence {conf})")
        self.rig = Rig.from_extrinsics(backend.extrinsics(robot))  # the sim's sites or the robot's mounts
        self.poses = localize.PoseBuffer()
        self.keyframes: dict[int, np.ndarray] = {}
        self.clusters = ClusterFilter(cfg.cluster)
        self.phones = StrongestSignal()
        self.reports: dict[str, ArtifactReport] = {}
        self.detections: list[tuple[float, int, np.ndarray]] = []  # (stamp, class, map position) for scoring
        self.frames = 0
        self.views: dict[int, tuple[int, bytes]] = {}  # cluster -> (pixels, JPEG) of its largest view
        self._sent_view: dict[int, int] = {}  # cluster -> pixels of the view its last report carried
        self.infer_s: list[float] = []
        self._stereo: StereoFrame | None = None
        self._thermal: list[ThermalImage] = []
        self._done = -1.0
        backend.subscribe(robot, "stereo", self._on_stereo)
        backend.subscribe(robot, "thermal", self._on_thermal)
        backend.subscribe(robot, "bluetooth", self._on_bluetooth)
        backend.subscribe(robot, "lidar", self._on_lidar)
        bus.subscribe(topics.MAP_POSE.of(robot), self.poses.add_pose)
        bus.subscribe(topics.MAP_KEYFRAME.of(robot), self._on_keyframe)
        bus.subscribe(topics.MAP_POSE_GRAPH.of(robot), self._on_pose_graph)

    # ------------------------------------------------------------------ inputs
    def _on_stereo(self, msg: StereoFrame) -> None:
        self._stereo = msg

    def _on_thermal(self, msg: ThermalImage) -> None:
        self._thermal = [*self._thermal[-4:], msg]

    def _on_lidar(self, scan: LidarScan) -> None:
        self.poses.add_sweep_stamp(scan.stamp)

    def _on_keyframe(self, msg: Any) -> None:
        self.keyframes.setdefault(int(msg.id), msg.pose.matrix())

    def _on_pose_graph(self, msg: PoseGraph) -> None:
        self.keyframes.update(msg.matrices())
        self.clusters.refresh(self.keyframes)

    def _pose(self, stamp: float) -> np.ndarray | None:
        return self.poses.at(stamp, self.cfg.localize.max_pose_age_s)

    def _on_bluetooth(self, scan: BluetoothScan) -> None:
        m = self._pose(scan.stamp)
        for rep in self.phones.update(scan, None if m is None else Pose.from_matrix(m)):
            self.bus.publish(topics.ARTIFACT_BLUETOOTH.of(self.robot), rep)

    # ------------------------------------------------------------------ work
    def tick(self, now: float) -> None:
        st = self._stereo
        if st is None or st.stamp <= self._done or (self.segmenter.uses_ir and not self._thermal):
            return
        self._done = st.stamp
        th = min(self._thermal, key=lambda m: abs(m.stamp - st.stamp)) if self.segmenter.uses_ir else None
        self.process(st, th)

    def process(self, stereo: StereoFrame, thermal: ThermalImage | None) -> list[ArtifactReport]:
        """Segment, localise and cluster one frame; returns the reports published for it."""
        size = self.cfg.segmenter.size
        t0 = time.perf_counter()
        rgb, ir, depth = network_inputs(stereo, thermal, size, self.cfg.segmenter.fallback_m,
                                        self.rig.boson_from_zed)
        mask = self.segmenter.predict(rgb, ir)
        self.infer_s.append(time.perf_counter() - t0)
        self.frames += 1
        self.last_mask = mask
        dets = localize.components(mask, depth, stereo.intrinsics.scaled(*size), self.cfg.localize, ir)
        pose = self._pose(stereo.stamp)
        if not dets or pose is None:
            return []
        for d in dets:
            p_map = localize.camera_to_map(d.point, pose, self.rig.lidar_from_zed)
            self.detections.append((stereo.stamp, d.class_id, p_map))
            kf = localize.nearest_keyframe(self.keyframes, p_map)
            rel = localize.relative_to(self.keyframes[kf], p_map) if kf >= 0 else p_map
            c = self.clusters.add(Detection(stereo.stamp, d.class_id, kf, rel, d.pixels,
                                            float(np.linalg.norm(d.point)), d.ir_c), self.keyframes)
            if self.cfg.thumbnail_px and d.pixels > self.views.get(c.index, (0, b""))[0]:
                self.views[c.index] = (d.pixels, thumbnail(stereo.left, d.bbox, size, self.cfg.thumbnail_px))
        out = []
        for c in self.clusters.changed():
            kf = localize.nearest_keyframe(self.keyframes, c.position)
            rel = localize.relative_to(self.keyframes[kf], c.position) if kf >= 0 else c.position
            ev = self.clusters.evidence(c)
            if c.class_id == ARTIFACT_CLASSES.index("cell_phone"):
                ev["bluetooth_m"] = self._bluetooth_m(c.position)
            typ = ARTIFACT_CLASSES[c.class_id]
            conf = c.confidence if self.calibration is None else self.calibration.probability(ev, typ)
            # the JPEG goes once per better view, not in every version (the basestation keeps the last)
            px, jpeg = self.views.get(c.index, (0, b""))
            if self._sent_view.get(c.index) == px:
                jpeg = b""
            self._sent_view[c.index] = px
            rep = ArtifactReport(id=f"{self.robot}/a{c.index}", type=typ, position=np.asarray(rel, float),
                                 stamp=float(stereo.stamp), confidence=float(conf), keyframe=int(kf),
                                 evidence=ev, thumbnail=jpeg)
            self.reports[rep.id] = rep
            self.bus.publish(topics.ARTIFACT_REPORT.of(self.robot), rep)
            out.append(rep)
        return out

    def _bluetooth_m(self, p_map: np.ndarray) -> float:
        """Distance from ``p_map`` to the nearest phone heard (where the robot heard it strongest)."""
        d = [float(np.linalg.norm(np.asarray(r.pose.position, float) - p_map))
             for r in self.phones.best.values()]
        return min(d) if d else 1e3

    def map_position(self, rep: ArtifactReport) -> np.ndarray:
        """A report's map-frame position with the keyframe poses this node knows."""
        if rep.keyframe < 0:
            return np.asarray(rep.position, float)
        k = self.keyframes[rep.keyframe]
        return k[:3, :3] @ rep.position + k[:3, 3]


def thumbnail(image: np.ndarray, bbox: tuple[int, int, int, int], size: tuple[int, int], px: int,
              quality: int = 70) -> bytes:
    """JPEG of ``bbox`` (at the network's ``size``) cut from the full-size ``image`` with a margin,
    its longer side ``px``."""
    h, w = image.shape[:2]
    sx, sy = w / size[0], h / size[1]
    u, v, bw, bh = bbox
    m = 0.5 * max(bw, bh) + 2
    x0, x1 = int(max(0, (u - m) * sx)), int(min(w, (u + bw + m) * sx))
    y0, y1 = int(max(0, (v - m) * sy)), int(min(h, (v + bh + m) * sy))
    crop = image[y0:y1, x0:x1]
    s = px / max(crop.shape[:2])
    crop = cv2.resize(crop, (max(1, round(crop.shape[1] * s)), max(1, round(crop.shape[0] * s))),
                      interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(crop, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes() if ok else b""


def load_calibration(path: Path | None, variant: str) -> Calibration | None:
    """The variant's calibration, None if there is no file (the paper's ratio is used then)."""
    if path is None or not Path(path).is_file():
        log.warning("artifacts: no confidence calibration at %s: reports carry the paper's ratio", path)
        return None
    return Calibration.load(path, variant)


__all__ = ["ArtifactNode", "BluetoothReport"]
