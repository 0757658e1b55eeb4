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

import numpy as np

from minequad.mapping.geometry import Projection, transform


class FusionParams:
    """Thresholds of the keyframe update (copied from the mapper config)."""

    def __init__(
        self,
        agree_abs_m: float = 0.10,
        agree_rel: float = 0.02,
        max_confidence: float = 20.0,
        edge_rel: float = 0.05,
        normal_cols: int = 2,
    ) -> None:
        self.agree_abs_m = agree_abs_m
        self.agree_rel = agree_rel
        self.max_confidence = max_confidence
        self.edge_rel = edge_rel  # neighbours further apart than this (relative) do not make a normal
        self.normal_cols = normal_cols  # normals from the pixels this many columns left and right

    def tolerance(self, depth: np.ndarray) -> np.ndarray:
        return np.maximum(self.agree_abs_m, self.agree_rel * depth)


class Keyframe:
    """One local map. ``pose`` (4x4, world from keyframe) is owned by the pose graph."""

    def __init__(
        self,
        index: int,
        stamp: float,
        projection: Projection,
        pose: np.ndarray,
        params: FusionParams | None = None,
    ) -> None:
        self.index = index
        self.stamp = stamp
        self.projection = projection
        self.pose = np.array(pose, float)
        self.params = params or FusionParams()
        h, w = projection.shape
        self.depth = np.zeros((h, w), np.float32)
        self.confidence = np.zeros((h, w), np.float32)
        self.n_updates = 0

    @property
    def valid(self) -> np.ndarray:
        return self.depth > 0

    # ------------------------------------------------------------------ update
    def integrate(self, points: np.ndarray) -> dict[str, int]:
        """Fuse points (N, 3) already expressed in the keyframe frame; returns counts per rule."""
        pr = self.params
        rows, cols, rng, ok = self.projection.pixels(points)
        rows, cols, rng = rows[ok], cols[ok], rng[ok]
        lin = rows * self.depth.shape[1] + cols
        # One observation per pixel, the first in sweep order: taking the nearest would bias noisy
        # ranges short (the minimum of two noisy samples); occluders win through the confidence rule.
        slot = np.full(self.depth.size, -1, np.int64)
        slot[lin] = np.arange(len(lin))  # one (unbiased, deterministic) winner per pixel, no sort
        first = slot[lin]
        first = first[first == np.arange(len(lin))]
        px = lin[first]
        r = self._along_pixel_ray(px, points[ok][first].astype(np.float32), rng[first].astype(np.float32))
        d = self.depth.ravel()[px]
        c = self.confidence.ravel()[px]
        empty = c <= 0
        agree = ~empty & (np.abs(r - d) <= pr.tolerance(d))
        disagree = ~empty & ~agree
        d_out, c_out = d.copy(), c.copy()
        d_out[empty], c_out[empty] = r[empty], 1.0
        d_out[agree] = (c[agree] * d[agree] + r[agree]) / (c[agree] + 1.0)
        c_out[agree] = np.minimum(c[agree] + 1.0, pr.max_confidence)
        c_out[disagree] = c[disagree] - 1.0
        gone = disagree & (c_out <= 0)  # contradicted until no confidence is left: take the new range
        d_out[gone], c_out[gone] = r[gone], 1.0
        self.depth.ravel()[px] = d_out
        self.confidence.ravel()[px] = c_out
        self.n_updates += 1
        return {
            "new": int(empty.sum()),
            "agree": int(agree.sum()),
            "disagree": int(disagree.sum()),
            "replaced": int(gone.sum()),
        }

    def _along_pixel_ray(self, px: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Range along each pixel's own ray of the surface seen at ``q``.

        A point only falls near its pixel's centre ray; on a floor seen at grazing incidence half a
        pixel of elevation is ~10 cm of range, so averaging raw ranges would bend the surface.
        Sliding the observation along the stored surface's plane (normal known) to the pixel ray
        removes that; without a normal the raw range is used.
        """
        w = self.depth.shape[1]
        rows, cols = px // w, px % w
        _, n = self.surface_at(rows, cols)
        pj = self.projection
        ce = pj.cos_el.take(rows)
        u = np.stack([ce * pj.cos_az.take(cols), ce * pj.sin_az.take(cols), pj.sin_el.take(rows)], axis=1)
        nu = np.einsum("ij,ij->i", n, u)
        nq = np.einsum("ij,ij->i", n, q)
        good = np.abs(nu) > 0.05
        rc = np.where(good, nq / np.where(good, nu, 1.0), r)
        bad = ~np.isfinite(rc) | (rc <= 0) | (np.abs(rc - r) > 0.5)
        return np.where(bad, r, rc).astype(np.float32)

    def coverage(self, points: np.ndarray) -> float:
        """Fraction of points (keyframe frame) the keyframe represents: a known range there that agrees."""
        if len(points) == 0:
            return 0.0
        rows, cols, rng, ok = self.projection.pixels(points)
        d = self.depth[rows, cols]
        good = ok & (d > 0) & (np.abs(rng - d) <= 3.0 * self.params.tolerance(d))
        return float(good.mean())

    # ------------------------------------------------------------------ derived maps
    @property
    def vertices(self) -> np.ndarray:
        """(H, W, 3) surface points in the keyframe frame (origin where unknown)."""
        return self.projection.points(self.depth).astype(np.float32)

    @property
    def normals(self) -> np.ndarray:
        """(H, W, 3) unit normals facing the origin (zero where none can be made)."""
        return surface_normals(self.vertices, self.depth, self.params.edge_rel)

    def surface_at(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vertices and normals (N, 3) at pixels only: ICP needs a few thousand, not the panorama."""
        h, w = self.depth.shape
        pj = self.projection
        d = self.depth.ravel()
        k = self.params.normal_cols
        cl, cr = (cols - k) % w, (cols + k) % w  # columns are dense: a wider baseline tames range noise
        ru, rd = np.maximum(rows - 1, 0), np.minimum(rows + 1, h - 1)
        d0, dl, dr = d.take(rows * w + cols), d.take(rows * w + cl), d.take(rows * w + cr)
        du, dd = d.take(ru * w + cols), d.take(rd * w + cols)
        ce, se = pj.cos_el.take(rows), pj.sin_el.take(rows)
        ca, sa = pj.cos_az.take(cols), pj.sin_az.take(cols)
        v = np.stack([d0 * ce * ca, d0 * ce * sa, d0 * se], axis=1)
        # Horizontal tangent: right minus left neighbour; vertical: down minus up.
        a = np.stack(
            [
                ce * (dr * pj.cos_az.take(cr) - dl * pj.cos_az.take(cl)),
                ce * (dr * pj.sin_az.take(cr) - dl * pj.sin_az.take(cl)),
                se * (dr - dl),
            ],
            axis=1,
        )
        ceu, seu, ced, sed = pj.cos_el.take(ru), pj.sin_el.take(ru), pj.cos_el.take(rd), pj.sin_el.take(rd)
        b = np.stack([(dd * ced - du * ceu) * ca, (dd * ced - du * ceu) * sa, dd * sed - du * seu], axis=1)
        n = np.cross(a, b)
        norm = np.sqrt(np.einsum("ij,ij->i", n, n))
        lim = self.params.edge_rel * d0 + 0.05
        ok = (
            (d0 > 0)
            & (dl > 0)
            & (dr > 0)
            & (du > 0)
            & (dd > 0)
            & (ru != rows)
            & (rd != rows)
            & (np.abs(dl - d0) < lim)
            & (np.abs(dr - d0) < lim)
            & (np.abs(du - d0) < lim)
            & (np.abs(dd - d0) < lim)
            & (norm > 1e-12)
        )
        scale = np.where(ok, 1.0, 0.0).astype(n.dtype) / np.maximum(norm, 1e-12)
        scale[np.einsum("ij,ij->i", n, v) > 0] *= -1
        return v, n * scale[:, None]

    def cloud(self, min_confidence: float = 1.0, step: int = 1) -> np.ndarray:
        """Points (N, 3) in the keyframe frame with at least ``min_confidence``."""
        v = self.vertices[::step, ::step]
        m = (self.depth[::step, ::step] > 0) & (self.confidence[::step, ::step] >= min_confidence)
        return v[m].astype(np.float64)

    def seeded_from(self, other: Keyframe, other_from_self: np.ndarray) -> None:
        """Start this keyframe from ``other`` re-rendered at this origin (paper: a new local map is
        initialised from the previous one). ``other_from_self`` maps this frame into ``other``'s."""
        from minequad.mapping.geometry import inv

        rows_o, cols_o = np.nonzero(other.depth > 0)
        v, n = other.surface_at(rows_o, cols_o)
        conf = other.confidence[rows_o, cols_o]
        t = inv(other_from_self)
        pts = transform(t, v)
        nrm = n @ t[:3, :3].T.astype(n.dtype)
        rows, cols, rng, ok = self.projection.pixels(pts)
        w = self.depth.shape[1]
        lin = (rows * w + cols)[ok]
        rng, conf, pts, nrm = rng[ok].astype(np.float32), conf[ok], pts[ok], nrm[ok]
        d = np.full(self.depth.size, np.inf, np.float32)
        np.minimum.at(d, lin, rng)
        won = d[lin] == rng  # the nearest inherited surface of each pixel
        lin, first = np.unique(lin[won], return_index=True)
        rng, conf, pts, nrm = rng[won][first], conf[won][first], pts[won][first], nrm[won][first]
        # Range along the new pixel's ray through the old surface's plane (see _along_pixel_ray).
        r_, c_ = lin // w, lin % w
        pj = self.projection
        ce = pj.cos_el.take(r_)
        u = np.stack([ce * pj.cos_az.take(c_), ce * pj.sin_az.take(c_), pj.sin_el.take(r_)], axis=1)
        nu = np.einsum("ij,ij->i", nrm, u)
        good = np.abs(nu) > 0.05
        rc = np.where(good, np.einsum("ij,ij->i", nrm, pts) / np.where(good, nu, 1.0), rng)
        rc = np.where(~np.isfinite(rc) | (rc <= 0) | (np.abs(rc - rng) > 0.5), rng, rc)
        depth = np.zeros(self.depth.size, np.float32)
        c = np.zeros(self.depth.size, np.float32)
        depth[lin] = rc
        c[lin] = np.maximum(np.floor(conf / 2.0), 1.0)  # inherited ranges count for less
        self.depth = depth.reshape(self.depth.shape)
        self.confidence = c.reshape(self.confidence.shape)


def surface_normals(vertices: np.ndarray, depth: np.ndarray, edge_rel: float = 0.05) -> np.ndarray:
    """Unit normals (H, W, 3) from central differences of neighbouring pixels, facing the sensor.

    Columns wrap around (a full panorama); a pixel next to a depth discontinuity or an unknown
    neighbour gets a zero normal and is not used for point-to-plane residuals.
    """
    v = vertices
    left, right = np.roll(v, 1, axis=1), np.roll(v, -1, axis=1)
    dl, dr = np.roll(depth, 1, axis=1), np.roll(depth, -1, axis=1)
    up, down = np.empty_like(v), np.empty_like(v)
    up[1:], up[0] = v[:-1], v[0]
    down[:-1], down[-1] = v[1:], v[-1]
    du, dd = np.empty_like(depth), np.empty_like(depth)
    du[1:], du[0] = depth[:-1], 0
    dd[:-1], dd[-1] = depth[1:], 0
    n = np.cross(right - left, down - up)
    norm = np.linalg.norm(n, axis=-1)
    lim = edge_rel * depth + 0.05
    ok = (
        (depth > 0)
        & (dl > 0)
        & (dr > 0)
        & (du > 0)
        & (dd > 0)
        & (norm > 1e-12)
        & (np.abs(dl - depth) < lim)
        & (np.abs(dr - depth) < lim)
        & (np.abs(du - depth) < lim)
        & (np.abs(dd - depth) < lim)
    )
    n = np.where(ok[..., None], n / np.maximum(norm, 1e-12)[..., None], 0.0)
    flip = np.einsum("hwi,hwi->hw", n, v) > 0
    n[flip] *= -1
    return n.astype(np.float32)
