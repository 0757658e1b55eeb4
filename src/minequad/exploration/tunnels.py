"""Tunnel detection on the depth panorama of one LiDAR sweep (paper Sec. IV-A, Fig. 5).

A large connected region of distant returns in the panorama is a tunnel: threshold the range image at
a target distance, keep the connected components of sufficient area and take their centroids as the
azimuths of candidate tunnel axes. The panorama wraps around in azimuth, so a component cut by the
image's left and right edges is one tunnel (merged here). Backtrack suppression drops centroids near
the bearings of the robot's own recent positions, so it does not take its way back for a new tunnel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from minequad.geometry import wrap_angle
from minequad.messages import LidarScan


@dataclass(frozen=True)
class Candidate:
    """One connected component of far returns: a candidate tunnel seen from the sensor."""

    azimuth: float  # centroid azimuth, sensor frame (from +x towards +y) [rad]
    width: float  # angular extent in azimuth [rad]
    area: int  # pixels
    depth: float  # mean range of its pixels (no-return counted as the threshold) [m]


def depth_panorama(scan: LidarScan, rows: tuple[float, float] | None = None) -> np.ndarray:
    """Range image (H, W) of the sweep, columns in the scan's order; no-return (0) is +inf: in a mine a
    beam without a return went down a tunnel beyond the sensor's range (dropouts are removed by the
    component area). ``rows``: keep beams with elevation in [lo, hi] only (radians)."""
    r = scan.ranges.astype(np.float32).copy()
    r[r <= 0] = np.inf
    if rows is not None:
        keep = (scan.elevations >= rows[0]) & (scan.elevations <= rows[1])
        r = r[keep]
    return r


def _merge_wrap(labels: np.ndarray, n: int) -> np.ndarray:
    """Map of label -> representative, merging labels that meet across the azimuth seam."""
    parent = np.arange(n)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    left, right = labels[:, 0], labels[:, -1]
    for a, b in zip(left, right, strict=True):
        if a > 0 and b > 0:
            ra, rb = find(int(a)), find(int(b))
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    return np.array([find(i) for i in range(n)])


def detect(
    panorama: np.ndarray, azimuths: np.ndarray, threshold_m: float, min_area: int, min_width: float = 0.0
) -> list[Candidate]:
    """Connected components of ``panorama > threshold_m`` with at least ``min_area`` pixels (and
    ``min_width`` radians of azimuth), their centroid azimuths. ``azimuths`` are the columns' angles."""
    far = (panorama > threshold_m).astype(np.uint8)
    if not far.any():
        return []
    n, labels = cv2.connectedComponents(far, connectivity=8, ltype=cv2.CV_32S)
    rep = _merge_wrap(labels, n)
    labels = rep[labels]
    lab = labels[labels > 0]
    cols = np.nonzero(labels > 0)[1]
    area = np.bincount(lab, minlength=n)
    # Circular mean of the columns' azimuths: correct across the seam.
    cx = np.bincount(lab, np.cos(azimuths)[cols], minlength=n)
    cy = np.bincount(lab, np.sin(azimuths)[cols], minlength=n)
    depth = np.where(np.isfinite(panorama), panorama, threshold_m)[labels > 0]
    dsum = np.bincount(lab, depth, minlength=n)
    covered = np.zeros((n, panorama.shape[1]), bool)
    covered[lab, cols] = True
    dcol = 2 * np.pi / len(azimuths)
    width = covered.sum(axis=1) * dcol  # angular extent: the columns it covers
    out = []
    for k in np.nonzero((area >= max(min_area, 1)) & (width >= min_width))[0]:
        if k == 0:
            continue
        out.append(
            Candidate(
                float(np.arctan2(cy[k], cx[k])), float(width[k]), int(area[k]), float(dsum[k] / area[k])
            )
        )
    return out


def detect_scan(
    scan: LidarScan,
    threshold_m: float,
    min_area: int,
    min_width: float = 0.0,
    rows: tuple[float, float] | None = None,
) -> tuple[np.ndarray, list[Candidate]]:
    """Panorama and candidates of one sweep."""
    pano = depth_panorama(scan, rows)
    return pano, detect(pano, scan.azimuths, threshold_m, min_area, min_width)


def backtrack_bearings(
    history_xy: np.ndarray, here_xy: np.ndarray, min_dist: float, max_dist: float
) -> np.ndarray:
    """Bearings (world/odometry frame) from ``here`` to the recent positions between ``min_dist`` and
    ``max_dist`` away: where the robot came from, projected into its panorama."""
    h = np.asarray(history_xy, float).reshape(-1, 2)
    d = h - np.asarray(here_xy, float)[None, :2]
    r = np.hypot(d[:, 0], d[:, 1])
    m = (r >= min_dist) & (r <= max_dist)
    return np.arctan2(d[m, 1], d[m, 0])


def suppress_backtrack(bearings: np.ndarray, back: np.ndarray, gate: float) -> np.ndarray:
    """Mask of the ``bearings`` (world frame) farther than ``gate`` from every backtrack bearing."""
    b = np.asarray(bearings, float)
    if len(back) == 0 or len(b) == 0:
        return np.ones(len(b), bool)
    diff = np.abs(wrap_angle(b[:, None] - np.asarray(back, float)[None, :]))
    return diff.min(axis=1) > gate
