"""Loop closure between non-consecutive keyframes: propose by proximity, check, verify by ICP.

Candidates are keyframes close to the finished one in the current pose-graph
estimate but far from it along the graph (so not a neighbour). The geometric
check re-projects the candidate's panorama into the finished keyframe with
the estimated relative pose and asks how much of it lands on surfaces the
finished keyframe also sees; only then does a coarse-to-fine projective ICP
verify it. A closure is accepted only if ICP converges on many inliers, is
not degenerate, and moves the relative pose by no more than the drift the
graph could plausibly have accumulated between the two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from minequad.geometry import rotation_angle, se3_inverse, transform_points
from minequad.mapping.config import LoopConfig
from minequad.mapping.icp import IcpResult, register
from minequad.mapping.keyframe import Keyframe


@dataclass
class LoopClosure:
    target: int  # earlier keyframe
    source: int  # finished keyframe
    transform: np.ndarray  # pose of source in target
    icp: IcpResult
    correction_m: float


def candidates(
    poses: dict[int, np.ndarray], path_m: dict[int, float], current: int, p: LoopConfig
) -> list[int]:
    """Earlier keyframes near ``current`` in space but not along the path, nearest first."""
    here = poses[current][:3, 3]
    out = []
    for i, t in poses.items():
        if i == current or abs(current - i) < p.min_index_gap:
            continue
        if abs(path_m[current] - path_m[i]) < p.min_path_m:
            continue
        d = float(np.linalg.norm(t[:3, 3] - here))
        if d <= p.radius_m:
            out.append((d, i))
    return [i for _, i in sorted(out)]


def seen(target: Keyframe, points: np.ndarray, target_from_source: np.ndarray) -> np.ndarray:
    """Mask of source points the target panorama sees at about the same range (coarse: 0.5 m + 5 %)."""
    if len(points) == 0:
        return np.zeros(0, bool)
    rows, cols, rng, ok = target.projection.pixels(transform_points(target_from_source, points))
    d = target.depth[rows, cols]
    return ok & (d > 0) & (np.abs(rng - d) < 0.5 + 0.05 * d)


def overlap(target: Keyframe, source: Keyframe, target_from_source: np.ndarray, step: int = 4) -> float:
    """Fraction of the source panorama that the target sees at about the same range."""
    m = seen(target, source.cloud(step=step), target_from_source)
    return float(m.mean()) if len(m) else 0.0


def verify(
    target: Keyframe, source: Keyframe, guess: np.ndarray, path_between_m: float, p: LoopConfig
) -> LoopClosure | None:
    """ICP of the source keyframe's cloud into the target panorama from ``guess``; None if rejected.

    Only the part of the source the target can see takes part (the rest of the tunnel is not in
    the other panorama), and the inlier fraction is counted over that part. The accepted correction
    is at most ``drift_floor_m + drift_fraction * path_between_m`` (the drift the graph may have
    accumulated between the two) and ``max_angle_rad``.
    """
    cloud = source.cloud(min_confidence=2.0, step=p.cloud_step)
    mask = seen(target, cloud, guess)
    if len(cloud) == 0 or mask.mean() < p.min_overlap:
        return None
    res = register(target, cloud[mask], guess, p.icp)
    if not res.ok or res.inlier_fraction < p.min_inlier_fraction or res.rms_m > p.max_rms_m:
        return None
    if res.degeneracy is not None and res.degeneracy.is_degenerate:
        return None  # a closure in a featureless corridor cannot say where along it we are
    corr = se3_inverse(guess) @ res.transform
    shift = float(np.linalg.norm(corr[:3, 3]))
    if shift > p.drift_floor_m + p.drift_fraction * path_between_m or rotation_angle(corr) > p.max_angle_rad:
        return None
    return LoopClosure(target.index, source.index, res.transform, res, shift)
