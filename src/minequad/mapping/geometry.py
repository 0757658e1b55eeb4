"""The LiDAR's spherical projection, over numpy arrays (rigid transforms: :mod:`minequad.geometry`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Sensor sites in the body frame (sim/vision60 MJCF): all axis-aligned with the body. The rig of the
# scripted traverses (:mod:`.synthetic`) and of a Mapper given no backend's extrinsics.
LIDAR_OFFSET = np.array([0.05, 0.0, 0.2115])
T265_OFFSET = np.array([0.443, 0.0, -0.05])


@dataclass(frozen=True)
class Projection:
    """The LiDAR's spherical image: pixel (row, col) <-> beam direction.

    Rows follow ``elevations`` (top first, any monotonic spacing), columns the
    evenly spaced ``azimuths`` (Ouster order: decreasing from +pi).
    """

    elevations: np.ndarray
    azimuths: np.ndarray

    def __post_init__(self) -> None:
        el, az = np.asarray(self.elevations, float), np.asarray(self.azimuths, float)
        if el.ndim != 1 or az.ndim != 1 or len(el) < 2 or len(az) < 4:
            raise ValueError(
                f"Projection: need 1-D elevations (>=2) and azimuths (>=4), got {el.shape}, {az.shape}"
            )
        if not (np.all(np.diff(el) < 0) or np.all(np.diff(el) > 0)):
            raise ValueError("Projection: elevations must be strictly monotonic")
        object.__setattr__(self, "elevations", el)
        object.__setattr__(self, "azimuths", az)
        ca, sa = np.cos(az), np.sin(az)
        ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
        dirs = np.stack([ce * ca, ce * sa, se * np.ones_like(ca)], -1)
        object.__setattr__(self, "directions", dirs)  # (H, W, 3) unit rays
        for name, val in (("cos_el", np.cos(el)), ("sin_el", np.sin(el)), ("cos_az", ca), ("sin_az", sa)):
            object.__setattr__(self, name, np.ascontiguousarray(val, np.float64))
        d_el = np.diff(el)
        object.__setattr__(self, "_uniform_el", bool(np.allclose(d_el, d_el[0], rtol=1e-6, atol=1e-9)))

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.elevations), len(self.azimuths)

    def pixels(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Nearest pixel of points (N, 3): rows, cols (int), ranges, inside-the-image mask."""
        return self.pixels_offset(p)[:4]

    def pixels_offset(self, p: np.ndarray) -> tuple[np.ndarray, ...]:
        """:meth:`pixels` and each point's squared distance from its pixel's centre, in pixels."""
        h, w = self.shape
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        rng = np.sqrt(x * x + y * y + z * z)
        if len(p) == 0:
            z = np.zeros(0, np.int64)
            return z, z, rng, np.zeros(0, bool), rng.copy()
        el = np.arcsin(np.clip(z / np.maximum(rng, 1e-9), -1.0, 1.0))
        az = np.arctan2(y, x)
        e = self.elevations
        if self._uniform_el:
            rowf = (el - e[0]) / (e[1] - e[0])
        else:  # piecewise linear in the beam angles, extrapolated half a pixel past the ends
            sign = -1.0 if e[0] > e[-1] else 1.0
            xp, xv = sign * e, sign * el
            j = np.clip(np.searchsorted(xp, xv, side="right") - 1, 0, h - 2)
            rowf = j + (xv - xp[j]) / (xp[j + 1] - xp[j])
        step = self.azimuths[0] - self.azimuths[1]  # signed column spacing
        colf = (self.azimuths[0] - az) / step
        cr, rr = np.rint(colf), np.rint(rowf)
        cols = cr.astype(np.int64) % w
        rows = rr.astype(np.int64)
        ok = (rowf > -0.5) & (rowf < h - 0.5) & (rng > 0)
        off = (rowf - rr) ** 2 + (colf - cr) ** 2
        return np.clip(rows, 0, h - 1), cols, rng, ok, off

    def points(self, ranges: np.ndarray) -> np.ndarray:
        """(H, W, 3) points of a range image (0 range -> origin)."""
        return self.directions * ranges[..., None]
