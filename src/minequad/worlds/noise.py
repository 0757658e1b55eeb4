"""Seeded value noise, a pure function of position: the same point always gets the same value."""

from __future__ import annotations

import numpy as np

_M = np.uint64(0xFFFFFFFF)


def _hash(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, seed: int) -> np.ndarray:
    h = (ix.astype(np.uint64) * np.uint64(73856093)) ^ (iy.astype(np.uint64) * np.uint64(19349663))
    h ^= iz.astype(np.uint64) * np.uint64(83492791)
    h ^= np.uint64((seed * 2654435761) & 0xFFFFFFFF)
    h = (h ^ (h >> np.uint64(15))) * np.uint64(2246822519)
    h = (h ^ (h >> np.uint64(13))) * np.uint64(3266489917)
    h ^= h >> np.uint64(16)
    return (h & _M).astype(np.float64) / float(0xFFFFFFFF)


def value_noise(p: np.ndarray, scale: float, seed: int) -> np.ndarray:
    """Smooth noise in [-1, 1] at points ``p`` (N, 3) with feature size ``scale`` metres."""
    q = p / scale
    i = np.floor(q).astype(np.int64)
    f = q - i
    w = f * f * (3 - 2 * f)
    out = np.zeros(len(p))
    for dx in (0, 1):
        wx = w[:, 0] if dx else 1 - w[:, 0]
        for dy in (0, 1):
            wy = w[:, 1] if dy else 1 - w[:, 1]
            for dz in (0, 1):
                wz = w[:, 2] if dz else 1 - w[:, 2]
                out += wx * wy * wz * _hash(i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz, seed)
    return 2.0 * out - 1.0


def cell_random(ix: np.ndarray, key: int, salt: int) -> np.ndarray:
    """A uniform [0, 1) number per integer cell ``ix`` (used for holes, piles, ties)."""
    z = np.zeros_like(ix)
    return _hash(ix, z + salt, z + key, 977)
