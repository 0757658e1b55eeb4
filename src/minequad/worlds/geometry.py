"""Tunnel geometry: cross-sections, floors, and the closed rock surface.

Free space is a signed-distance field (negative inside tunnels): the union of
each drift's swept cross-section (a boxy superellipse, width 2.5-6 m and height
2-4 m varying along the drift, walls and roof roughened by seeded noise, cut by
the floor-height function of the drift's floor type), a chamber at every
junction, and wall alcoves. Marching cubes on a sparse block grid turns the
field into one welded, closed surface, so junctions have no cracks. Floor
vertices are then snapped to :func:`FloorModel.height`, the same function the
MuJoCo height fields sample, so feet and rays agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from minequad.worlds.network import KNOT_M, Drift, Network, arc_length, resample
from minequad.worlds.noise import cell_random, value_noise

SAMPLE_M = 0.5
TAPER_M = 3.0  # floor features fade out this close to a node so junction floors are level


def _smooth(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


@dataclass
class DriftSamples:
    """A drift resampled every SAMPLE_M with its local frame and cross-section."""

    index: int
    c: np.ndarray  # (N, 3) floor centreline
    t: np.ndarray  # (N, 3) unit tangent
    n: np.ndarray  # (N, 3) unit horizontal normal (to the left)
    s: np.ndarray  # (N,) arc length from node a
    w: np.ndarray  # (N,) width
    h: np.ndarray  # (N,) height
    floor: str
    key: int

    @property
    def length(self) -> float:
        return float(self.s[-1])


def sample_drift(d: Drift, index: int, key: int) -> DriftSamples:
    c = resample(d.polyline, SAMPLE_M)
    s = arc_length(c)
    t = np.gradient(c, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = np.column_stack([-t[:, 1], t[:, 0], np.zeros(len(t))])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    kw = np.linspace(0, s[-1], len(d.width_knots))
    kh = np.linspace(0, s[-1], len(d.height_knots))
    w = np.interp(s, kw, d.width_knots) if len(kw) > 1 else np.full(len(s), d.width_knots[0])
    h = np.interp(s, kh, d.height_knots) if len(kh) > 1 else np.full(len(s), d.height_knots[0])
    return DriftSamples(index, c, t, n, s, w, h, d.floor, key)


def knots_for(length: float, rng: np.random.Generator, w_max: float, w_min: float = 2.5,
              h_range: tuple[float, float] = (2.0, 4.0)) -> tuple[np.ndarray, np.ndarray]:
    """Width/height knots every KNOT_M along a drift: a base size plus a smooth wander."""
    n = max(2, int(np.ceil(length / KNOT_M)) + 1)
    base = rng.uniform(max(w_min, w_max - 1.8), w_max)
    w = np.clip(base + rng.normal(0, 0.45, n), w_min, w_max)
    hb = rng.uniform(h_range[0] + 0.5, h_range[1] - 0.3)
    h = np.clip(hb + rng.normal(0, 0.3, n), h_range[0], h_range[1])
    return w, h


def floor_offset(floor: str, key: int, s: np.ndarray, u: np.ndarray, half_w: np.ndarray,
                 length: float, detail: bool, ties: bool | None = None) -> np.ndarray:
    """Floor height above the centreline at arc ``s`` and lateral offset ``u``.

    ``detail`` adds what the voxel mesh cannot resolve (rail ties and rails; fine
    gravel); the ray mesh gets those as explicit parts instead.
    """
    taper = _smooth((np.minimum(s, length - s) - 1.0) / TAPER_M)
    p2 = np.column_stack([s, u, np.full(len(s), float(key))])
    if floor == "concrete":
        z = 0.004 * value_noise(p2, 0.5, 11) if detail else np.zeros(len(s))
    elif floor == "gravel":
        z = 0.025 * value_noise(p2, 0.7, 12)
        if detail:
            z = z + 0.02 * value_noise(p2, 0.12, 13) + 0.01 * value_noise(p2, 0.05, 14)
    elif floor == "rail":
        z = 0.03 * value_noise(p2, 0.4, 15)
        if ties if ties is not None else detail:  # ties and rails only where the floor is untapered
            return np.maximum(taper * z, np.where(taper >= 1.0, rail_profile(s, u), -1.0))
    elif floor == "ruts":
        z = -0.12 * np.exp(-((np.abs(u) - 0.85) / 0.22) ** 2) + 0.015 * value_noise(p2, 0.3, 16)
        z = np.minimum(z, _holes(key, s, u, half_w))
    elif floor == "mud":
        z = 0.04 * value_noise(p2, 1.2, 17) - 0.05 * np.maximum(value_noise(p2, 2.5, 18), 0)
        if detail:
            z = z + 0.008 * value_noise(p2, 0.15, 19)
    elif floor == "rubble":
        z = 0.04 * value_noise(p2, 0.5, 20) + _piles(key, s, u, half_w)
        if detail:
            z = z + 0.05 * np.maximum(value_noise(p2, 0.2, 21), 0)
    else:
        raise ValueError(f"unknown floor type {floor!r}")
    return taper * z


RAIL_GAUGE_HALF = 0.72
TIE_PITCH, TIE_LEN, TIE_HALF, TIE_H, RAIL_H, RAIL_HALF = 0.6, 0.22, 1.1, 0.12, 0.10, 0.04


def rail_profile(s: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Height of ties (every TIE_PITCH) and the two rails on them."""
    tie = (np.mod(s, TIE_PITCH) < TIE_LEN) & (np.abs(u) < TIE_HALF)
    rail = np.abs(np.abs(u) - RAIL_GAUGE_HALF) < RAIL_HALF
    return np.where(rail, TIE_H + RAIL_H, np.where(tie, TIE_H, -1.0))


def _holes(key: int, s: np.ndarray, u: np.ndarray, half_w: np.ndarray) -> np.ndarray:
    cell = 2.5
    out = np.zeros(len(s))
    j0 = np.floor(s / cell).astype(np.int64)
    for dj in (-1, 0, 1):
        j = j0 + dj
        r = [cell_random(j, key, salt) for salt in range(5)]
        sc = (j + 0.2 + 0.6 * r[0]) * cell
        uc = (r[1] - 0.5) * 1.3 * half_w
        rad = 0.15 + 0.15 * r[2]
        depth = 0.08 + 0.1 * r[3]
        rho2 = ((s - sc) ** 2 + (u - uc) ** 2) / rad ** 2
        out = np.minimum(out, np.where((r[4] < 0.6) & (rho2 < 1), -depth * (1 - rho2), 0.0))
    return out


def _piles(key: int, s: np.ndarray, u: np.ndarray, half_w: np.ndarray) -> np.ndarray:
    cell = 7.0
    out = np.zeros(len(s))
    j0 = np.floor(s / cell).astype(np.int64)
    for dj in (-1, 0, 1):
        j = j0 + dj
        r = [cell_random(j, key, 10 + salt) for salt in range(6)]
        sc = (j + 0.5) * cell + (r[0] - 0.5) * 3.0
        uc = np.where(r[1] < 0.5, -1, 1) * (0.45 + 0.35 * r[2]) * half_w
        hgt = 0.3 + 0.5 * r[3]
        rad = 0.9 + 0.8 * r[4]
        rho2 = ((s - sc) ** 2 + (u - uc) ** 2) / rad ** 2
        out = np.maximum(out, np.where(r[5] < 0.8, hgt * np.clip(1 - rho2, 0, 1) ** 1.5, 0.0))
    return out


@dataclass
class Chamber:
    node: int
    centre: np.ndarray
    radius: float
    height: float


@dataclass
class Alcove:
    drift: int
    centre: np.ndarray  # floor point at the alcove's back-centre
    along: np.ndarray  # unit tangent
    out: np.ndarray  # unit horizontal, pointing into the rock
    half: np.ndarray  # (along, depth, height) half extents
    floor_z: float


def _superellipse(u, v, half_w, height):
    vc, hv = 0.4 * height, 0.6 * height
    r = ((np.abs(u) / half_w) ** 4 + (np.abs(v - vc) / hv) ** 4) ** 0.25
    return (r - 1.0) * np.minimum(half_w, hv)


class FloorModel:
    """The mine's free space and floor, as functions of position."""

    def __init__(self, net: Network, samples: list[DriftSamples], chambers: list[Chamber],
                 alcoves: list[Alcove], seed: int, rough_m: float):
        self.net, self.samples, self.chambers, self.alcoves = net, samples, chambers, alcoves
        self.seed, self.rough_m = seed, rough_m
        self.trees = [cKDTree(ds.c) for ds in samples]
        self.all_c = np.concatenate([ds.c for ds in samples])
        self.all_owner = np.concatenate([np.full(len(ds.c), k) for k, ds in enumerate(samples)])
        self.all_idx = np.concatenate([np.arange(len(ds.c)) for ds in samples])
        self.tree = cKDTree(self.all_c)
        self.all_n = np.concatenate([ds.n for ds in samples])
        self.all_w = np.concatenate([ds.w for ds in samples])
        self.reach = np.array([0.5 * ds.w.max() + 1.5 for ds in samples])
        self.d_lo = np.array([ds.c.min(0) for ds in samples]) - self.reach[:, None] - 1.0
        self.d_hi = np.array([ds.c.max(0) for ds in samples]) + self.reach[:, None] + 1.0
        self.d_hi[:, 2] += 7.0  # tunnels rise above their floor centreline
        self.c_ctr = np.array([c.centre for c in chambers]) if chambers else np.zeros((0, 3))
        self.c_rad = np.array([c.radius + 1.0 for c in chambers])

    def roughness(self, p: np.ndarray) -> np.ndarray:
        big, small = value_noise(p, 1.8, self.seed), value_noise(p, 0.6, self.seed + 1)
        return self.rough_m * (0.7 * big + 0.3 * small)

    def drift_sdf(self, k: int, p: np.ndarray, rough: np.ndarray | None = None) -> np.ndarray:
        """Signed distance (approximate, m; negative = free) of drift k's tunnel."""
        ds = self.samples[k]
        dist, idx = self.trees[k].query(p, distance_upper_bound=self.reach[k] + 1.0)
        out = np.full(len(p), 1.0)
        m = np.isfinite(dist)
        if not m.any():
            return out
        q, i = p[m], idx[m]
        d = q - ds.c[i]
        a = np.einsum("ij,ij->i", d, ds.t[i])
        u = np.einsum("ij,ij->i", d, ds.n[i])
        v = q[:, 2] - ds.c[i, 2]
        r = self.roughness(q) if rough is None else rough[m]
        shape = _superellipse(u, v, 0.5 * ds.w[i], ds.h[i]) + r
        fl = floor_offset(ds.floor, ds.key, ds.s[i], u, 0.5 * ds.w[i], ds.length, detail=False) - v
        cap = np.abs(a) - 0.75 * SAMPLE_M + r
        out[m] = np.maximum(np.maximum(shape, fl), cap)
        return out

    def chamber_sdf(self, ch: Chamber, p: np.ndarray, rough: np.ndarray) -> np.ndarray:
        d = p - ch.centre
        rho = np.hypot(d[:, 0], d[:, 1])
        shape = _superellipse(rho, d[:, 2], ch.radius, ch.height) + rough
        return np.maximum(shape, -d[:, 2])

    def alcove_sdf(self, al: Alcove, p: np.ndarray, rough: np.ndarray) -> np.ndarray:
        d = p - al.centre
        local = np.column_stack([d @ al.along, d @ al.out, p[:, 2] - al.floor_z - al.half[2]])
        q = np.abs(local) - al.half
        box = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
        return np.maximum(box + 0.5 * rough, al.floor_z - p[:, 2])

    def sdf(self, p: np.ndarray, exclude: int | None = None, chambers: bool = True) -> np.ndarray:
        """Whole-mine field at points p, optionally without drift ``exclude`` (and its alcoves)."""
        rough = self.roughness(p)
        out = np.full(len(p), 1.0)
        lo, hi = p.min(0), p.max(0)
        hit = ~((self.d_lo > hi).any(1) | (self.d_hi < lo).any(1))
        for k in np.flatnonzero(hit):
            if k == exclude:
                continue
            out = np.minimum(out, self.drift_sdf(int(k), p, rough))
        if chambers and len(self.chambers):
            r = self.c_rad[:, None]
            near = ~((self.c_ctr[:, :2] - r > hi[:2]).any(1) | (self.c_ctr[:, :2] + r < lo[:2]).any(1))
            for k in np.flatnonzero(near):
                out = np.minimum(out, self.chamber_sdf(self.chambers[k], p, rough))
        for al in self.alcoves:
            if al.drift == exclude:
                continue
            if np.any(al.centre - 3.0 > hi) or np.any(al.centre + 3.0 < lo):
                continue
            out = np.minimum(out, self.alcove_sdf(al, p, rough))
        return out

    def locate(self, p: np.ndarray, k_near: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each point: owning drift (-1 = chamber only), sample index, lateral offset u.

        The owner is the drift of the nearest sample whose cross-section contains the point in plan.
        """
        _, nn = self.tree.query(p, k=k_near)
        best = np.full(len(p), -1)
        best_u = np.zeros(len(p))
        for col in range(k_near):
            g = nn[:, col]
            u = np.einsum("ij,ij->i", p - self.all_c[g], self.all_n[g])
            ok = (best < 0) & (np.abs(u) <= 0.5 * self.all_w[g] + 0.3)
            best[ok], best_u[ok] = g[ok], u[ok]
        rest = best < 0
        own = np.full(len(p), -1)
        idx = np.zeros(len(p), np.int64)
        if rest.any():  # nearest sample, unless the point is in a junction chamber
            g = nn[rest, 0]
            u = np.einsum("ij,ij->i", p[rest] - self.all_c[g], self.all_n[g])
            inch = np.zeros(rest.sum(), bool)
            for ch in self.chambers:
                inch |= np.hypot(*(p[rest, :2] - ch.centre[:2]).T) < ch.radius
            own[rest] = np.where(inch, -1, self.all_owner[g])
            idx[rest], best_u[rest] = self.all_idx[g], u
        hit = ~rest
        own[hit], idx[hit] = self.all_owner[best[hit]], self.all_idx[best[hit]]
        return own, idx, best_u

    def height(self, p: np.ndarray, detail: bool = True, ties: bool | None = None) -> np.ndarray:
        """Floor height under points p (N, 3); z of p picks the level where drifts overlap in plan."""
        own, idx, u = self.locate(p)
        z = np.zeros(len(p))
        ch = own < 0
        if ch.any():
            zc = np.full(ch.sum(), np.nan)
            pc = p[ch]
            for c in self.chambers:
                inside = np.hypot(*(pc[:, :2] - c.centre[:2]).T) < c.radius + 0.5
                zc = np.where(inside & np.isnan(zc), c.centre[2], zc)
            z[ch] = np.nan_to_num(zc, nan=float(p[ch, 2].mean()) if ch.any() else 0.0)
        for k in np.unique(own[own >= 0]):
            m = own == k
            ds = self.samples[k]
            i = idx[m]
            uu = np.clip(u[m], -0.5 * ds.w[i], 0.5 * ds.w[i])
            z[m] = ds.c[i, 2] + floor_offset(ds.floor, ds.key, ds.s[i], uu, 0.5 * ds.w[i], ds.length,
                                             detail, ties)
        return z

    def material_of(self, p: np.ndarray) -> np.ndarray:
        """Index into FLOOR_TYPES of the floor at p (concrete in chambers)."""
        from minequad.worlds.topology import FLOOR_TYPES

        own, _, _ = self.locate(p)
        names = np.array([FLOOR_TYPES.index(ds.floor) for ds in self.samples] + [0])
        return names[np.where(own < 0, len(self.samples), own)]


def rock_surface(model: FloorModel, voxel: float, block: int = 16,
                 progress=None) -> tuple[np.ndarray, np.ndarray]:
    """Closed rock surface (vertices, faces) by marching cubes on a sparse block grid.

    Faces are wound so their normals point into the free space.
    """
    pts = [ds.c for ds in model.samples] + [ch.centre[None] for ch in model.chambers]
    pts += [al.centre[None] for al in model.alcoves]
    allp = np.concatenate(pts)
    origin = np.floor(allp.min(0) / voxel - 2 * block) * voxel
    bsize = block * voxel
    # blocks any free space can reach: around every drift sample, chamber and alcove
    lo_l, hi_l = [], []
    for k, ds in enumerate(model.samples):
        r = model.reach[k] + voxel
        lo_l.append(ds.c - [r, r, 1.0])
        hi_l.append(ds.c + np.column_stack([np.full(len(ds.c), r), np.full(len(ds.c), r), ds.h + 1.0]))
    for ch in model.chambers:
        r = ch.radius + 1.0
        lo_l.append((ch.centre - [r, r, 1.0])[None])
        hi_l.append((ch.centre + [r, r, ch.height + 1.0])[None])
    for al in model.alcoves:
        lo_l.append((al.centre - 2.0)[None])
        hi_l.append((al.centre + 3.0)[None])
    blo = np.floor((np.concatenate(lo_l) - origin) / bsize).astype(int)
    bhi = np.floor((np.concatenate(hi_l) - origin) / bsize).astype(int)
    blocks = set()
    for lo, hi in zip(blo, bhi, strict=True):
        for bx in range(lo[0], hi[0] + 1):
            for by in range(lo[1], hi[1] + 1):
                for bz in range(lo[2], hi[2] + 1):
                    blocks.add((bx, by, bz))
    blocks = sorted(blocks)
    g = np.arange(block + 1)
    local = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    # Samples exactly on (or within a hair of) the surface would leave it lying on grid nodes: a flat
    # floor on a grid plane that is also a block face then has rock on one side in one block and free
    # space in the other, both blocks look uncrossed and the floor is lost. Count such samples as rock,
    # so every crossing is strictly inside a cube edge.
    eps = 1e-3 * voxel
    verts, faces = [], []
    nv = 0
    for bi, b in enumerate(blocks):
        # from integer grid indices, so neighbouring blocks sample their shared face at identical points
        p = origin + (local + np.array(b) * block) * voxel
        f = model.sdf(p).reshape(block + 1, block + 1, block + 1)
        f = np.where(np.abs(f) < eps, eps, f)
        if progress is not None:
            progress(bi + 1, len(blocks))
        if f.min() > 0 or f.max() < 0:
            continue
        # vertices in grid-index units, so one on a shared block face comes out bit-identical from both
        # blocks; degenerate triangles are kept here and dropped only after the weld has merged their corners
        v, fc, _, _ = marching_cubes(f, level=0.0, allow_degenerate=True)
        verts.append(v.astype(np.float64) + np.array(b) * block)
        faces.append(fc + nv)
        nv += len(v)
    V = np.concatenate(verts)
    F = np.concatenate(faces)
    # weld the copies of each vertex that neighbouring blocks made on their shared face (exactly equal)
    V, inv = np.unique(V, axis=0, return_inverse=True)
    inv = inv.ravel()
    V = origin + V * voxel
    F = inv[F]
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    return V, F[:, ::-1].copy()
