"""From a segmentation mask to artifact positions (paper Sec. VII-A).

Connected components per class on the network's mask; each component's 3-D position is its
centroid back-projected at the median of its pixels' stereo depths (components with too few valid
depths are dropped: no range, no position); the camera-frame point goes to the map frame through
the rig extrinsics and the mapper's LiDAR pose at the image's time, and is then expressed
relative to the nearest keyframe so the basestation can re-place it with a newer pose graph.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from minequad.artifacts.config import LocalizeConfig
from minequad.artifacts.geometry import backproject, optical_to_site
from minequad.geometry import interpolate_pose, se3_inverse, transform_points
from minequad.messages import CameraIntrinsics, Pose


@dataclass(frozen=True)
class CameraDetection:
    class_id: int
    point: np.ndarray  # (3,) optical frame of the left camera, metres
    pixels: int
    depth_pixels: int
    centroid: tuple[float, float]  # (u, v) at mask resolution
    bbox: tuple[int, int, int, int] = (0, 0, 0, 0)  # (u0, v0, width, height) at mask resolution
    ir_c: float = float("nan")  # 90th percentile of the registered temperature over it (nan: no IR)


def components(mask: np.ndarray, depth: np.ndarray, k: CameraIntrinsics,
               cfg: LocalizeConfig | None = None, ir: np.ndarray | None = None) -> list[CameraDetection]:
    """Artifact detections in one mask (H, W class ids) with its depth image (H, W metres, 0 = none)
    and, if given, the registered temperature (H, W deg C)."""
    cfg = cfg or LocalizeConfig()
    if mask.shape != depth.shape or mask.shape != (k.height, k.width):
        raise ValueError(f"components: mask {mask.shape}, depth {depth.shape} and intrinsics "
                         f"{k.width}x{k.height} must agree")
    out = []
    valid = np.isfinite(depth) & (depth > 0) & (depth <= cfg.max_range_m)
    for c in np.unique(mask):
        if c == 0:
            continue
        n, lab, stats, cents = cv2.connectedComponentsWithStats((mask == c).astype(np.uint8), connectivity=8)
        for j in range(1, n):
            area = int(stats[j, cv2.CC_STAT_AREA])
            if area < cfg.min_pixels:
                continue
            vv, uu = np.nonzero((lab == j) & valid)
            if len(vv) < cfg.min_depth_pixels or len(vv) < cfg.min_depth_fraction * area:
                continue
            # median range (robust to depth bleeding in from behind the silhouette) at the centroid
            z = float(np.median(depth[vv, uu]))
            u, v = float(cents[j, 0]), float(cents[j, 1])
            box = tuple(int(stats[j, q]) for q in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH,
                                                   cv2.CC_STAT_HEIGHT))
            t = float(np.percentile(ir[lab == j], 90)) if ir is not None else float("nan")
            out.append(CameraDetection(int(c), backproject(u, v, z, k), area, len(vv), (u, v), box, t))
    return out


def camera_to_map(point_optical: np.ndarray, map_from_lidar: np.ndarray,
                  lidar_from_zed: np.ndarray) -> np.ndarray:
    """A left-camera optical-frame point in the map frame."""
    p_site = optical_to_site(np.asarray(point_optical, float))
    return transform_points(map_from_lidar @ lidar_from_zed, p_site)


def relative_to(keyframe_pose: np.ndarray, point_map: np.ndarray) -> np.ndarray:
    """``point_map`` in the keyframe's frame (the map point is ``keyframe_pose * result``)."""
    return transform_points(se3_inverse(keyframe_pose), point_map)


def nearest_keyframe(keyframes: dict[int, np.ndarray], point_map: np.ndarray) -> int:
    """Index of the keyframe whose origin is nearest ``point_map``; -1 if there is none."""
    if not keyframes:
        return -1
    ids = list(keyframes)
    d = [np.linalg.norm(keyframes[i][:3, 3] - point_map) for i in ids]
    return ids[int(np.argmin(d))]


class PoseBuffer:
    """The mapper's recent poses (stamp, 4x4 map_from_lidar), interpolated to an image's time.

    ``{robot}/map/pose`` carries no stamp: each pose is the one of a LiDAR sweep, so the node pairs
    poses with sweep stamps in arrival order (:meth:`add_sweep_stamp` / :meth:`add_pose`, either
    order within one sweep's delivery).
    """

    def __init__(self, maxlen: int = 200) -> None:
        self.stamps: deque[float] = deque(maxlen=maxlen)
        self.poses: deque[np.ndarray] = deque(maxlen=maxlen)
        self._stamp: float | None = None
        self._pose: np.ndarray | None = None

    def add_sweep_stamp(self, stamp: float) -> None:
        if self._pose is not None:
            self.add(stamp, self._pose)
            self._pose = None
        else:
            self._stamp = stamp  # a sweep the mapper dropped is replaced by the next one

    def add_pose(self, pose: Pose | np.ndarray) -> None:
        m = pose.matrix() if isinstance(pose, Pose) else np.asarray(pose, float)
        if self._stamp is not None:
            self.add(self._stamp, m)
            self._stamp = None
        else:
            self._pose = m

    def add(self, stamp: float, pose: np.ndarray) -> None:
        if self.stamps and stamp <= self.stamps[-1]:
            return
        self.stamps.append(float(stamp))
        self.poses.append(np.asarray(pose, float))

    def at(self, t: float, max_age_s: float) -> np.ndarray | None:
        """Pose at ``t``: interpolated between the poses around it, else the nearest one if it is
        within ``max_age_s``; None when there is none."""
        if not self.stamps:
            return None
        s = np.asarray(self.stamps)
        j = int(np.searchsorted(s, t))
        if 0 < j < len(s):
            a, b = self.poses[j - 1], self.poses[j]
            return interpolate_pose(a, b, (t - s[j - 1]) / (s[j] - s[j - 1]))
        i = 0 if j == 0 else len(s) - 1
        return self.poses[i].copy() if abs(s[i] - t) <= max_age_s else None
