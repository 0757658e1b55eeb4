"""Seeded value noise, a pure function of position: the same point always gets the same value."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import map_coordinates

_M = np.uint64(0xFFFFFFFF)


def _hash(ix: np.ndarray, iy: np.ndarray, iz: np.ndarray, seed: int) -> np.ndarray:
    h = (ix.astype(np.uint64) * np.uint64(73856093)) ^ (iy.astype(np.uint64) * np.uint64(19349663))
    h ^= iz.astype(np.uint64) * np.uint64(83492791)
    h ^= np.uint64((seed * 2654435761) & 0xFFFFFFFF)
    h = (h ^ (h >> np.uint64(15))) * np.uint64(2246822519)
    h = (h ^ (h >> np.uint64(13))) * np.uint64(3266489917)
    h ^= h >> np.uint64(16)
    return (h & _M).astype(np.float64) / float(0xFFFFFFFF)


_TABLE_N = 64
_tables: dict[int, np.ndarray] = {}


def _table(seed: int) -> np.ndarray:
    if seed not in _tables:
        _tables[seed] = np.random.default_rng(seed).uniform(-1, 1, (_TABLE_N,) * 3)
    return _tables[seed]


def value_noise(p: np.ndarray, scale: float, seed: int) -> np.ndarray:
    """Smooth noise in [-1, 1] at points ``p`` (N, 3) with feature size ``scale`` metres.

    Trilinear interpolation of a seeded random lattice that repeats every 64 cells.
    """
    q = np.asarray(p, float).T / scale
    v = map_coordinates(_table(seed), q, order=1, mode="grid-wrap", prefilter=False)
    return np.clip(v / 0.55, -1.0, 1.0)  # blending shrinks the spread; restore about unit amplitude


def cell_random(ix: np.ndarray, key: int, salt: int) -> np.ndarray:
    """A uniform [0, 1) number per integer cell ``ix`` (used for holes, piles, ties)."""
    z = np.zeros_like(ix)
    return _hash(ix, z + salt, z + key, 977)
