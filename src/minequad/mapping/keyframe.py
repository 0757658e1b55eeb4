"""Panoramic keyframe: the local map of the atlas (paper Sec. VI, Fig. 7).

A keyframe is an image in the LiDAR's own spherical projection, seen from the
keyframe origin, holding per pixel a depth (range in metres, 0 = unknown), a
surface normal (from neighbouring pixels) and a confidence. Free space is
implicit along each pixel's ray. Registered sweeps update it by averaging
ranges that agree within a threshold and lowering the confidence of a range a
new observation disagrees with; a range whose confidence runs out is
replaced by the new observation.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from minequad.geometry import se3_inverse
from minequad.mapping.config import KeyframeConfig
from minequad.mapping.geometry import Projection
from minequad.mapping.ops import make_ops, surface_at

if TYPE_CHECKING:
    from minequad.mapping.ops import Ops


class Keyframe:
    """One local map. ``pose`` (4x4, world from keyframe) is owned by the pose graph; ``params``
    (the mapper config's ``keyframe`` section) holds the update thresholds.

    The arithmetic runs on ``ops`` (:mod:`minequad.mapping.ops`: the numpy reference, the numba
    kernels or torch); ``depth`` and ``confidence`` always live here as numpy float32 images.
    """

    def __init__(
        self,
        index: int,
        stamp: float,
        projection: Projection,
        pose: np.ndarray,
        params: KeyframeConfig | None = None,
        ops: Ops | None = None,
    ) -> None:
        self.index = index
        self.stamp = stamp
        self.projection = projection
        self.pose = np.array(pose, float)
        self.params = params if params is not None else KeyframeConfig()
        self.ops = ops or make_ops("auto")
        h, w = projection.shape
        self.depth = np.zeros((h, w), np.float32)
        self.confidence = np.zeros((h, w), np.float32)
        self.n_updates = 0

    @property
    def valid(self) -> np.ndarray:
        return self.depth > 0

    # ------------------------------------------------------------------ update
    def integrate(self, points: np.ndarray, transform: np.ndarray | None = None) -> dict[str, int]:
        """Fuse points (N, 3), expressed in the keyframe frame or moved into it by ``transform``
        (4x4 keyframe from points); returns counts per rule (new, agree, disagree, replaced).

        One observation per pixel, the one nearest the pixel's centre ray (taking the nearest range
        would bias noisy ranges short, and the first or last in sweep order favours one side of the
        sweep, a yaw bias when moving; occluders win through the confidence rule), moved along the
        stored surface to the pixel's own ray. An empty pixel takes it; a range that agrees within
        max(agree_abs_m, agree_rel * range) is averaged in; one that disagrees lowers the
        confidence, and when none is left the new range replaces the old.
        """
        t = np.eye(4) if transform is None else np.asarray(transform, float)
        out = self.ops.integrate(self, np.asarray(points), t)
        self.n_updates += 1
        return out

    def coverage(self, points: np.ndarray, transform: np.ndarray | None = None) -> float:
        """Fraction of points (keyframe frame, or moved by ``transform``) the keyframe represents:
        a known range there that agrees (within three times the averaging tolerance)."""
        if len(points) == 0:
            return 0.0
        t = np.eye(4) if transform is None else np.asarray(transform, float)
        return self.ops.coverage(self, np.asarray(points), t)

    # ------------------------------------------------------------------ derived maps
    @property
    def vertices(self) -> np.ndarray:
        """(H, W, 3) surface points in the keyframe frame (origin where unknown)."""
        return self.projection.points(self.depth).astype(np.float32)

    def surface_at(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vertices and normals (N, 3, float64) at pixels only: ICP needs a few thousand, not the
        panorama. A zero normal where none can be made (unknown neighbour, depth edge)."""
        return surface_at(self.depth, self.projection, rows, cols, self.params)

    def cloud(self, min_confidence: float = 1.0, step: int = 1) -> np.ndarray:
        """Points (N, 3) in the keyframe frame with at least ``min_confidence``."""
        v = self.vertices[::step, ::step]
        m = (self.depth[::step, ::step] > 0) & (self.confidence[::step, ::step] >= min_confidence)
        return v[m].astype(np.float64)

    def seeded_from(self, other: Keyframe, other_from_self: np.ndarray) -> None:
        """Start this keyframe from ``other`` re-rendered at this origin (paper: a new local map is
        initialised from the previous one): per pixel the nearest inherited surface, its range
        taken along the new pixel's ray through its plane, at half its confidence.
        ``other_from_self`` maps this frame into ``other``'s."""
        self.ops.reproject(self, other, se3_inverse(other_from_self))
