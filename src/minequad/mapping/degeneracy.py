"""Degeneracy of point-to-plane ICP from its normal equations.

In a smooth straight corridor every surface normal is perpendicular to the
axis, so the Gauss-Newton normal matrix has a (near) zero eigenvalue along
it: the scan slides freely and ICP "localises" anywhere along the tunnel (the
paper lost the Experimental mine this way). Following Zhang, Kaess and Singh
(ICRA 2016) we find the weak eigen-directions and remap the ICP update onto
the well-constrained subspace only, so along a degenerate direction the pose
keeps its initial guess: the T265 odometry.

Eigenvalues are compared on a common scale: rotations are multiplied by a
length (the scene's typical range) so that both halves of the twist are
metres of point motion, and the matrix is divided by the total weight, which
makes a unit eigenvalue mean "every point fully constrains this direction".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Degeneracy:
    eigenvalues: np.ndarray  # (6,) normalised, ascending
    eigenvectors: np.ndarray  # (6, 6) columns, in the (rotation * length, translation) scaled space
    degenerate: np.ndarray  # (6,) bool per eigenvector
    length_m: float

    @property
    def is_degenerate(self) -> bool:
        return bool(self.degenerate.any())

    @property
    def n_degenerate(self) -> int:
        return int(self.degenerate.sum())

    def _scale(self) -> np.ndarray:
        return np.array([self.length_m] * 3 + [1.0] * 3)

    def project(self, delta: np.ndarray) -> np.ndarray:
        """Keep only the well-constrained part of a twist update (rotation, translation)."""
        if not self.is_degenerate:
            return delta
        s = self._scale()
        good = self.eigenvectors[:, ~self.degenerate]
        ds = delta * s
        return (good @ (good.T @ ds)) / s

    def directions(self) -> np.ndarray:
        """Degenerate directions as twists (k, 6), unit length in the scaled space."""
        return (self.eigenvectors[:, self.degenerate] / self._scale()[:, None]).T

    def translation_axes(self) -> np.ndarray:
        """Unit translation axes (k, 3) of degenerate directions that are mostly translational."""
        out = []
        for v in self.eigenvectors[:, self.degenerate].T:
            if np.linalg.norm(v[3:]) > np.linalg.norm(v[:3]):
                out.append(v[3:] / np.linalg.norm(v[3:]))
        return np.array(out).reshape(-1, 3)


def analyse(normal_matrix: np.ndarray, total_weight: float, length_m: float, threshold: float) -> Degeneracy:
    """Eigen-analysis of a 6x6 Gauss-Newton matrix over (rotation, translation) twists."""
    h = np.asarray(normal_matrix, float)
    if h.shape != (6, 6) or not np.all(np.isfinite(h)):
        raise ValueError(f"normal_matrix: expected a finite 6x6 matrix, got shape {h.shape}")
    length_m = max(float(length_m), 1e-3)
    s = np.array([1.0 / length_m] * 3 + [1.0] * 3)
    hs = (h * s[:, None] * s[None, :]) / max(float(total_weight), 1e-12)
    w, v = np.linalg.eigh(0.5 * (hs + hs.T))
    return Degeneracy(w, v, w < threshold, length_m)
