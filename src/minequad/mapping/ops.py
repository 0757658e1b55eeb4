"""Where the mapper's arithmetic runs: the numpy reference, compiled CPU kernels, or torch.

Three interchangeable implementations of the hot path (projective association and the
point-to-plane normal equations of an ICP step, the keyframe update, the coverage check and the
re-rendering of a keyframe at a new origin), chosen by ``MapperConfig.device``:

- ``numpy``: the vectorised reference, float64 arithmetic, the definition of the results;
- ``numba``: the same arithmetic point by point in one compiled pass (:mod:`.kernels`), the
  fastest on a CPU;
- ``cpu`` / ``cuda``: torch on that device (:mod:`.torch_ops`), float64, with explicit transfers:
  a keyframe's depth goes to the device once per registration, only the 6x6 normal equations
  come back per iteration, and an updated keyframe comes back after each fusion;
- ``auto``: ``cuda`` when torch sees a GPU, otherwise ``numba``.

Keyframe images stay numpy float32 arrays on the host (export, loop closure and the viewers
read them); every implementation stores the same float32 values it computed in float64.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from minequad.geometry import transform_points
from minequad.mapping.geometry import Projection

if TYPE_CHECKING:
    from minequad.mapping.config import KeyframeConfig
    from minequad.mapping.keyframe import Keyframe

DEVICES = ("auto", "numba", "numpy", "cpu", "cuda")


class Ops(Protocol):
    name: str

    def prepare_icp(self, kf: Keyframe, src: np.ndarray) -> Any: ...

    def normal_equations(
        self, ctx: Any, t: np.ndarray, gate: float, huber: float
    ) -> tuple[np.ndarray, np.ndarray, int, float, float]: ...

    def integrate(self, kf: Keyframe, points: np.ndarray, t: np.ndarray) -> dict[str, int]: ...

    def coverage(self, kf: Keyframe, points: np.ndarray, t: np.ndarray) -> float: ...

    def reproject(self, kf: Keyframe, other: Keyframe, self_from_other: np.ndarray) -> None: ...


def resolve_device(device: str) -> str:
    """The implementation ``device`` names; ``auto`` picks cuda when torch sees a GPU, else numba."""
    if device not in DEVICES:
        raise ValueError(f"device: expected one of {', '.join(DEVICES)}, got {device!r}")
    if device == "auto":
        try:
            import torch

            return "cuda" if torch.cuda.is_available() else "numba"
        except ImportError:
            return "numba"
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ValueError("device: cuda requested but torch sees no CUDA device (use auto, numba or cpu)")
    return device


_CACHE: dict[str, Ops] = {}


def make_ops(device: str = "auto") -> Ops:
    """The (shared, stateless) implementation for ``device``."""
    name = resolve_device(device)
    if name not in _CACHE:
        if name == "numpy":
            _CACHE[name] = NumpyOps()
        elif name == "numba":
            _CACHE[name] = NumbaOps()
        else:
            from minequad.mapping.torch_ops import TorchOps

            _CACHE[name] = TorchOps(name)
    return _CACHE[name]


# ---------------------------------------------------------------------- numpy reference
def surface_at(
    depth: np.ndarray, pj: Projection, rows: np.ndarray, cols: np.ndarray, params: KeyframeConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and unit normals facing the origin (N, 3, float64) of a depth image at pixels;
    normals from the neighbours ``normal_cols`` columns left and right and one row up and down."""
    h, w = depth.shape
    d = depth.ravel()
    k = params.normal_cols
    cl, cr = (cols - k) % w, (cols + k) % w  # columns are dense: a wider baseline tames range noise
    ru, rd = np.maximum(rows - 1, 0), np.minimum(rows + 1, h - 1)
    d0 = d.take(rows * w + cols).astype(np.float64)
    dl, dr = d.take(rows * w + cl).astype(np.float64), d.take(rows * w + cr).astype(np.float64)
    du, dd = d.take(ru * w + cols).astype(np.float64), d.take(rd * w + cols).astype(np.float64)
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
    t = dd * ced - du * ceu
    b = np.stack([t * ca, t * sa, dd * sed - du * seu], axis=1)
    n = np.cross(a, b)
    norm = np.sqrt(np.einsum("ij,ij->i", n, n))
    lim = params.edge_rel * d0 + 0.05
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
    scale = np.where(ok, 1.0, 0.0) / np.maximum(norm, 1e-12)
    scale[np.einsum("ij,ij->i", n, v) > 0] *= -1
    return v, n * scale[:, None]


def _tolerance(params: KeyframeConfig, d: np.ndarray) -> np.ndarray:
    return np.maximum(params.agree_abs_m, params.agree_rel * d)


def _along_pixel_ray(pj: Projection, rows, cols, n, q, r) -> np.ndarray:
    """Range along each pixel's own ray of the surface seen at ``q`` with normal ``n``.

    A point only falls near its pixel's centre ray; on a floor seen at grazing incidence half a
    pixel of elevation is ~10 cm of range, so averaging raw ranges would bend the surface.
    Sliding the observation along the surface's plane to the pixel ray removes that; without a
    normal (or a wild result) the raw range is used.
    """
    ce = pj.cos_el.take(rows)
    u = np.stack([ce * pj.cos_az.take(cols), ce * pj.sin_az.take(cols), pj.sin_el.take(rows)], axis=1)
    nu = np.einsum("ij,ij->i", n, u)
    nq = np.einsum("ij,ij->i", n, q)
    good = np.abs(nu) > 0.05
    with np.errstate(divide="ignore", invalid="ignore"):
        rc = np.where(good, nq / np.where(good, nu, 1.0), r)
    bad = ~np.isfinite(rc) | (rc <= 0) | (np.abs(rc - r) > 0.5)
    return np.where(bad, r, rc)


class NumpyOps:
    """The vectorised reference (float64 arithmetic)."""

    name = "numpy"

    def prepare_icp(self, kf: Keyframe, src: np.ndarray) -> Any:
        return kf, np.asarray(src, np.float64)

    def normal_equations(self, ctx, t, gate, huber):
        kf, src = ctx
        q = transform_points(t, src)
        rows, cols, _, ok = kf.projection.pixels(q)
        v, n = kf.surface_at(rows, cols)
        diff = q - v
        ok &= (np.abs(n).sum(axis=1) > 0) & (np.einsum("ij,ij->i", diff, diff) < gate**2)
        q, v, n = q[ok], v[ok], n[ok]
        e = np.einsum("ij,ij->i", n, q - v)
        a = np.abs(e)
        w = np.where(a <= huber, 1.0, huber / np.maximum(a, 1e-12))
        jac = np.concatenate([np.cross(q, n), n], axis=1)  # d e / d (rotation, translation), left
        jw = jac * w[:, None]
        return jw.T @ jac, jw.T @ e, len(e), float(w.sum()), float(e @ e)

    def integrate(self, kf, points, t):
        pr, pj = kf.params, kf.projection
        q = transform_points(t, np.asarray(points, np.float64))
        rows, cols, rng, ok, off = pj.pixels_offset(q)
        w = kf.depth.shape[1]
        lin = (rows * w + cols)[ok]
        q, rng, off = q[ok], rng[ok], off[ok]
        # One observation per pixel: the one nearest the pixel's centre ray (the first of a tie).
        # Not the nearest range (the minimum of noisy ranges is biased short), nor the first or last
        # in sweep order (which favours one side of the sweep: a shear, i.e. a yaw bias, when moving).
        best = np.full(kf.depth.size, np.inf)
        np.minimum.at(best, lin, off)
        idx = np.arange(len(lin))
        cand = off == best[lin]
        first = np.full(kf.depth.size, len(lin), np.int64)
        np.minimum.at(first, lin[cand], idx[cand])
        win = np.flatnonzero(first[lin] == idx)
        px = lin[win]
        r_, c_ = px // w, px % w
        _, n = kf.surface_at(r_, c_)
        r = _along_pixel_ray(pj, r_, c_, n, q[win], rng[win])
        d = kf.depth.ravel()[px].astype(np.float64)
        c = kf.confidence.ravel()[px].astype(np.float64)
        empty = c <= 0
        agree = ~empty & (np.abs(r - d) <= _tolerance(pr, d))
        disagree = ~empty & ~agree
        d_out, c_out = d.copy(), c.copy()
        d_out[empty], c_out[empty] = r[empty], 1.0
        d_out[agree] = (c[agree] * d[agree] + r[agree]) / (c[agree] + 1.0)
        c_out[agree] = np.minimum(c[agree] + 1.0, pr.max_confidence)
        c_out[disagree] = c[disagree] - 1.0
        gone = disagree & (c_out <= 0)  # contradicted until no confidence is left: take the new range
        d_out[gone], c_out[gone] = r[gone], 1.0
        kf.depth.ravel()[px] = d_out
        kf.confidence.ravel()[px] = c_out
        return {
            "new": int(empty.sum()),
            "agree": int(agree.sum()),
            "disagree": int(disagree.sum()),
            "replaced": int(gone.sum()),
        }

    def coverage(self, kf, points, t):
        rows, cols, rng, ok = kf.projection.pixels(transform_points(t, np.asarray(points, np.float64)))
        d = kf.depth[rows, cols].astype(np.float64)
        good = ok & (d > 0) & (np.abs(rng - d) <= 3.0 * _tolerance(kf.params, d))
        return float(good.mean())

    def reproject(self, kf, other, self_from_other):
        rows_o, cols_o = np.nonzero(other.depth > 0)
        v, n = other.surface_at(rows_o, cols_o)
        conf = other.confidence[rows_o, cols_o]
        t = np.asarray(self_from_other, float)
        pts = transform_points(t, v)
        nrm = n @ t[:3, :3].T
        pj = kf.projection
        rows, cols, rng, ok = pj.pixels(pts)
        w = kf.depth.shape[1]
        lin = (rows * w + cols)[ok]
        rng, conf, pts, nrm = rng[ok], conf[ok], pts[ok], nrm[ok]
        d = np.full(kf.depth.size, np.inf)
        np.minimum.at(d, lin, rng)
        won = d[lin] == rng  # the nearest inherited surface of each pixel (the first of a tie)
        lin, first = np.unique(lin[won], return_index=True)
        rng, conf, pts, nrm = rng[won][first], conf[won][first], pts[won][first], nrm[won][first]
        rc = _along_pixel_ray(pj, lin // w, lin % w, nrm, pts, rng)
        depth = np.zeros(kf.depth.size, np.float32)
        c = np.zeros(kf.depth.size, np.float32)
        depth[lin] = rc
        c[lin] = np.maximum(np.floor(conf / 2.0), 1.0)  # inherited ranges count for less
        kf.depth = depth.reshape(kf.depth.shape)
        kf.confidence = c.reshape(kf.confidence.shape)


# ---------------------------------------------------------------------- numba kernels
class NumbaOps:
    """The reference arithmetic compiled point by point (:mod:`minequad.mapping.kernels`)."""

    name = "numba"

    def __init__(self) -> None:
        from minequad.mapping import kernels

        self.k = kernels
        self._scratch: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _buffers(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        if size not in self._scratch:  # reused sweep after sweep: no per-call allocation
            self._scratch[size] = (np.empty(size, np.int64), np.empty(size, np.float64))
        return self._scratch[size]

    @staticmethod
    def _points(p: np.ndarray) -> np.ndarray:
        p = np.asarray(p)
        if p.dtype not in (np.float32, np.float64):
            p = p.astype(np.float64)
        return np.ascontiguousarray(p)

    def prepare_icp(self, kf, src):
        from minequad.mapping.kernels import projection_args

        return kf, self._points(src), projection_args(kf.projection), np.zeros((6, 6)), np.zeros(6)

    def normal_equations(self, ctx, t, gate, huber):
        kf, src, pa, h, g = ctx
        p = kf.params
        n, wsum, e2 = self.k.icp_normal_equations(
            src, np.ascontiguousarray(t, np.float64), kf.depth, *pa,
            p.normal_cols, p.edge_rel, float(gate), float(huber), h, g,
        )
        return h.copy(), g.copy(), int(n), float(wsum), float(e2)

    def integrate(self, kf, points, t):
        p = kf.params
        el, uni, az0, step, ce, se, ca, sa = self.k.projection_args(kf.projection)
        slot, best = self._buffers(kf.depth.size)
        new, agree, dis, gone = self.k.integrate(
            self._points(points), np.ascontiguousarray(t, np.float64), kf.depth, kf.confidence,
            el, uni, az0, step, ce, se, ca, sa, p.normal_cols, p.edge_rel,
            float(p.agree_abs_m), float(p.agree_rel), float(p.max_confidence), slot, best,
        )
        return {"new": int(new), "agree": int(agree), "disagree": int(dis), "replaced": int(gone)}

    def coverage(self, kf, points, t):
        el, uni, az0, step, *_ = self.k.projection_args(kf.projection)
        p = kf.params
        return float(
            self.k.coverage(
                self._points(points), np.ascontiguousarray(t, np.float64), kf.depth, el, uni, az0, step,
                float(p.agree_abs_m), float(p.agree_rel),
            )
        )

    def reproject(self, kf, other, self_from_other):
        p = kf.params
        _, dmin = self._buffers(kf.depth.size)
        self.k.reproject(
            other.depth, other.confidence, np.ascontiguousarray(self_from_other, np.float64),
            kf.depth, kf.confidence, *self.k.projection_args(kf.projection),
            p.normal_cols, p.edge_rel, dmin,
        )
