"""Height map from the fused point cloud, paper eq. (1)-(2).

For every cell (x, y) of a robot-centred grid and every z of a z grid,

    d_z = sum_i 1(|p_i^z - z| < T_z) / (d_i^{x,y})^2          w_z = same, times p_i^z

over the points whose xy distance d_i^{x,y} to the cell centre is below T_d. The cell's height is
h = w_{z_min} / d_{z_min} with z_min = argmin_z {d_z | d_z > T_f and d_z > d_{z+1}}: the lowest
surface (ceilings and overhangs fall away) whose density beats T_f (lone points fall away).

Each point adds to the (at most (2 T_d / cell)^2) cells within T_d and, for each, to the contiguous
run of z bins with |p_z - z| < T_z. The run is written as +weight at its first bin and -weight after
its last into a difference array, so a cumulative sum along z yields d_z and w_z exactly, with two
additions per (point, cell) pair whatever T_z / dz is. The loop is compiled with numba.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from minequad.planning.config import PlannerConfig


def cell_centres(cfg: PlannerConfig) -> np.ndarray:
    """x (= y) coordinate of the centre of each cell index: the robot sits at index window // 2."""
    return (np.arange(cfg.window) - cfg.window // 2) * cfg.cell


def z_grid(cfg: PlannerConfig) -> np.ndarray:
    return cfg.z_lo + np.arange(cfg.nz) * cfg.dz


@numba.njit(cache=True)
def _accumulate(pts, T, acc, touched, cell, half, T_d, z_lo, dz, t, eps2):  # pragma: no cover - compiled
    # pts are taken to the map frame by the 4x4 T on the way in.
    # acc[i, j, k, 0] / [..., 1]: difference arrays of d_z / w_z along k, side by side in memory.
    n = acc.shape[0]
    nz = acc.shape[2] - 1
    # a point is within cell/2 of its nearest centre ci, so cells farther than T_d + cell/2 from it
    # in either axis cannot be within T_d
    r = int(math.floor((T_d + 0.5 * cell) / cell + 1e-9))
    T_d2 = T_d * T_d
    for p in range(pts.shape[0]):
        qx, qy, qz = pts[p, 0], pts[p, 1], pts[p, 2]
        px = T[0, 0] * qx + T[0, 1] * qy + T[0, 2] * qz + T[0, 3]
        py = T[1, 0] * qx + T[1, 1] * qy + T[1, 2] * qz + T[1, 3]
        pz = T[2, 0] * qx + T[2, 1] * qy + T[2, 2] * qz + T[2, 3]
        u = (pz - z_lo) / dz
        # bins k with |u - k| < t (strict), robust to u - t landing on an integer by float error
        k0 = int(math.floor(u - t + 1e-9)) + 1
        k1 = int(math.ceil(u + t - 1e-9)) - 1
        if k1 < 0 or k0 > nz - 1 or k1 < k0:
            continue
        k0 = max(k0, 0)
        k1 = min(k1, nz - 1)
        ci = int(round(px / cell)) + half
        cj = int(round(py / cell)) + half
        j0 = max(cj - r, 0)
        j1 = min(cj + r + 1, n)
        for i in range(max(ci - r, 0), min(ci + r + 1, n)):
            dx = px - (i - half) * cell
            dx2 = dx * dx
            if dx2 >= T_d2:
                continue
            for j in range(j0, j1):
                dy = py - (j - half) * cell
                d2 = dx2 + dy * dy
                if d2 >= T_d2:
                    continue
                wgt = 1.0 / max(d2, eps2)
                wz = wgt * pz
                touched[i, j] = 1
                acc[i, j, k0, 0] += wgt
                acc[i, j, k0, 1] += wz
                acc[i, j, k1 + 1, 0] -= wgt
                acc[i, j, k1 + 1, 1] -= wz


@numba.njit(cache=True)
def _select(acc, touched, T_f):  # pragma: no cover - compiled
    """Eq. (2) per touched cell; clears what it read, so the buffers are zero for the next frame."""
    n0, n1, nzp, _ = acc.shape
    nz = nzp - 1
    h = np.full((n0, n1), np.nan, dtype=np.float32)
    for i in range(n0):
        for j in range(n1):
            if touched[i, j] == 0:
                continue
            touched[i, j] = 0
            # d_z, w_z by cumulative sum; look one bin ahead for the d_z > d_{z+1} test
            dn = acc[i, j, 0, 0]
            wn = acc[i, j, 0, 1]
            for k in range(nz):
                d, w = dn, wn
                dn = d + acc[i, j, k + 1, 0] if k + 1 < nz else 0.0
                wn = w + acc[i, j, k + 1, 1] if k + 1 < nz else 0.0
                if d > T_f and d > dn:
                    h[i, j] = w / d
                    break
            for k in range(nzp):
                acc[i, j, k, 0] = 0.0
                acc[i, j, k, 1] = 0.0
    return h


def height_map(points: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """Eq. (1)-(2): (window, window) float32 heights [m], NaN where unknown.

    ``points`` (N, 3) are in the levelled robot frame (origin at the body, x along its heading,
    z up along gravity); cell [i, j] is centred at (x, y) = cell_centres[i], cell_centres[j].
    """
    return height_map_fused([(points, np.eye(4))], cfg)


def height_map_fused(parts: list[tuple[np.ndarray, np.ndarray]], cfg: PlannerConfig) -> np.ndarray:
    """Eq. (1)-(2) over the fused cloud given as (points (N, 3) in a sensor frame, 4x4 sensor ->
    levelled robot frame) pairs; the transform is applied point by point inside the loop."""
    acc, touched = _buffers(cfg.window, cfg.nz)
    for points, T in parts:
        pts = np.asarray(points).reshape(-1, 3)
        if pts.dtype not in (np.float32, np.float64):
            pts = pts.astype(np.float64)
        _accumulate(np.ascontiguousarray(pts), np.ascontiguousarray(T, dtype=np.float64), acc, touched,
                    cfg.cell, cfg.window // 2, cfg.T_d, cfg.z_lo, cfg.dz, cfg.T_z / cfg.dz, cfg.d_eps ** 2)
    return _select(acc, touched, cfg.T_f)


_BUF: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}


def _buffers(n: int, nz: int) -> tuple[np.ndarray, np.ndarray]:
    """The accumulator (n, n, nz + 1, 2) and its touched-cell mask, zero, reused between frames:
    _select clears the cells it reads, so a frame costs no 11 MB allocation nor memset."""
    buf = _BUF.get((n, nz))
    if buf is None:
        _BUF.clear()
        buf = _BUF[(n, nz)] = (np.zeros((n, n, nz + 1, 2)), np.zeros((n, n), np.uint8))
    return buf


def height_map_reference(points: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """Eq. (1)-(2) literally, in numpy over all (cell, z, point) triples: for tests on small clouds."""
    c = cell_centres(cfg)
    z = z_grid(cfg)
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    dist2 = (c[:, None, None] - p[None, None, :, 0]) ** 2 + (c[None, :, None] - p[None, None, :, 1]) ** 2
    inv = np.where(dist2 < cfg.T_d ** 2, 1.0 / np.maximum(dist2, cfg.d_eps ** 2), 0.0)  # (n, n, N)
    ind = (np.abs(p[None, :, 2] - z[:, None]) < cfg.T_z).astype(float)  # (nz, N)
    d = np.einsum("ijp,kp->ijk", inv, ind)
    w = np.einsum("ijp,kp->ijk", inv, ind * p[None, :, 2])
    d_next = np.concatenate([d[..., 1:], np.zeros_like(d[..., :1])], axis=-1)
    ok = (d > cfg.T_f) & (d > d_next)
    k = np.argmax(ok, axis=-1)
    any_ok = ok.any(axis=-1)
    ii, jj = np.indices(k.shape)
    h = np.where(any_ok, w[ii, jj, k] / np.where(any_ok, d[ii, jj, k], 1.0), np.nan)
    return h.astype(np.float32)
