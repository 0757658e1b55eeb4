"""Trajectory accuracy: absolute trajectory error and end-point drift, both from a common start."""

from __future__ import annotations

import numpy as np

from minequad.mapping.geometry import inv


def relative_to_start(poses: np.ndarray) -> np.ndarray:
    """Poses (N, 4, 4) re-expressed in the frame of the first one."""
    p0 = inv(poses[0])
    return np.einsum("ij,njk->nik", p0, poses)


def ate_m(estimate: np.ndarray, truth: np.ndarray) -> float:
    """RMS position error (m) with both trajectories started at the same pose."""
    e, t = relative_to_start(estimate), relative_to_start(truth)
    return float(np.sqrt(np.mean(np.sum((e[:, :3, 3] - t[:, :3, 3]) ** 2, axis=1))))


def path_length_m(truth: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1)))


def drift_pct(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Final position error as a percentage of the distance travelled."""
    e, t = relative_to_start(estimate), relative_to_start(truth)
    return float(100.0 * np.linalg.norm(e[-1, :3, 3] - t[-1, :3, 3]) / max(path_length_m(truth), 1e-9))
