"""Trajectory accuracy: absolute trajectory error (rigidly aligned) and end-point drift (from a
common start), as percent of the distance travelled."""

from __future__ import annotations

import numpy as np

from minequad.geometry import se3_inverse


def relative_to_start(poses: np.ndarray) -> np.ndarray:
    """Poses (N, 4, 4) re-expressed in the frame of the first one."""
    p0 = se3_inverse(poses[0])
    return np.einsum("ij,njk->nik", p0, poses)


def align_rigid(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Positions (N, 3) of ``est`` moved by the rigid transform that best fits them to ``truth``
    (Horn/Umeyama without scale, as ATE is usually reported)."""
    a, b = est[:, :3, 3], truth[:, :3, 3]
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((b - cb).T @ (a - ca))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    r = u @ d @ vt
    return (a - ca) @ r.T + cb


def ate_m(estimate: np.ndarray, truth: np.ndarray) -> float:
    """RMS position error (m) after the best rigid alignment of the whole trajectory."""
    return float(np.sqrt(np.mean(np.sum((align_rigid(estimate, truth) - truth[:, :3, 3]) ** 2, axis=1))))


def ate_start_m(estimate: np.ndarray, truth: np.ndarray) -> float:
    """RMS position error (m) with both trajectories started at the same pose (no fitting)."""
    e, t = relative_to_start(estimate), relative_to_start(truth)
    return float(np.sqrt(np.mean(np.sum((e[:, :3, 3] - t[:, :3, 3]) ** 2, axis=1))))


def path_length_m(truth: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1)))


def drift_pct(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Final position error as a percentage of the distance travelled."""
    e, t = relative_to_start(estimate), relative_to_start(truth)
    return float(100.0 * np.linalg.norm(e[-1, :3, 3] - t[-1, :3, 3]) / max(path_length_m(truth), 1e-9))
