"""The mapper's hot path in torch (a CUDA GPU where one exists, or the CPU): float64, the numpy
reference's arithmetic (:class:`minequad.mapping.ops.NumpyOps`) operation for operation.

Transfers are explicit and few: a registration uploads the keyframe depth and the sweep points
once, and each Gauss-Newton iteration brings back only the 6x6 normal matrix, the gradient and
three scalars; a fusion or re-rendering uploads the keyframe images and writes the result back
into the host's float32 arrays. Selection masks become zero weights on the device, so no
iteration waits on a data-dependent shape.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from minequad.mapping.geometry import Projection

_F = torch.float64


class TorchOps:
    def __init__(self, device: str = "cpu") -> None:
        if device == "cuda" and not torch.cuda.is_available():
            raise ValueError("device: cuda requested but torch sees no CUDA device")
        self.name = device
        self.device = torch.device(device)
        self._tables: dict[int, tuple[Projection, dict[str, Any]]] = {}

    # ------------------------------------------------------------------ transfers
    def _to(self, a: np.ndarray, dtype: torch.dtype = _F) -> torch.Tensor:
        """Host array -> device tensor (a copy: device work never aliases host arrays)."""
        return torch.as_tensor(np.ascontiguousarray(a)).to(self.device, dtype, copy=True)

    def _proj(self, pj: Projection) -> dict[str, Any]:
        hit = self._tables.get(id(pj))
        if hit is None or hit[0] is not pj:
            names = ("elevations", "cos_el", "sin_el", "cos_az", "sin_az")
            tab: dict[str, Any] = {k: self._to(getattr(pj, k)) for k in names}
            tab["uniform"] = pj._uniform_el
            tab["az0"] = float(pj.azimuths[0])
            tab["step"] = float(pj.azimuths[0] - pj.azimuths[1])
            tab["h"], tab["w"] = pj.shape
            hit = (pj, tab)
            self._tables[id(pj)] = hit
        return hit[1]

    # ------------------------------------------------------------------ geometry
    @staticmethod
    def _transform(t: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        return p @ t[:3, :3].T + t[:3, 3]

    def _pixels(self, tab: dict[str, Any], p: torch.Tensor):
        h, w = tab["h"], tab["w"]
        rng = torch.sqrt(p[:, 0] * p[:, 0] + p[:, 1] * p[:, 1] + p[:, 2] * p[:, 2])
        el = torch.asin(torch.clamp(p[:, 2] / torch.clamp(rng, min=1e-9), -1.0, 1.0))
        az = torch.atan2(p[:, 1], p[:, 0])
        e = tab["elevations"]
        if tab["uniform"]:
            rowf = (el - e[0]) / (e[1] - e[0])
        else:
            sign = -1.0 if float(e[0]) > float(e[-1]) else 1.0
            xp, x = sign * e, sign * el
            j = torch.clamp(torch.searchsorted(xp, x, right=True) - 1, 0, h - 2)
            rowf = j.to(_F) + (x - xp[j]) / (xp[j + 1] - xp[j])
        colf = (tab["az0"] - az) / tab["step"]
        cr, rr = torch.round(colf), torch.round(rowf)
        cols = cr.long() % w
        rows = rr.long()
        ok = (rowf > -0.5) & (rowf < h - 0.5) & (rng > 0)
        off = (rowf - rr) ** 2 + (colf - cr) ** 2  # squared distance from the pixel centre
        return torch.clamp(rows, 0, h - 1), cols, rng, ok, off

    @staticmethod
    def _surface(tab: dict[str, Any], depth: torch.Tensor, rows, cols, params):
        """As ops.surface_at, on a flat float64 device depth."""
        h, w = tab["h"], tab["w"]
        k = params.normal_cols
        cl, cr = (cols - k) % w, (cols + k) % w
        ru, rd = torch.clamp(rows - 1, min=0), torch.clamp(rows + 1, max=h - 1)
        d0, dl, dr = depth[rows * w + cols], depth[rows * w + cl], depth[rows * w + cr]
        du, dd = depth[ru * w + cols], depth[rd * w + cols]
        cos_el, sin_el, cos_az, sin_az = tab["cos_el"], tab["sin_el"], tab["cos_az"], tab["sin_az"]
        ce, se, ca, sa = cos_el[rows], sin_el[rows], cos_az[cols], sin_az[cols]
        v = torch.stack([d0 * ce * ca, d0 * ce * sa, d0 * se], dim=1)
        a = torch.stack(
            [
                ce * (dr * cos_az[cr] - dl * cos_az[cl]),
                ce * (dr * sin_az[cr] - dl * sin_az[cl]),
                se * (dr - dl),
            ],
            dim=1,
        )
        t = dd * cos_el[rd] - du * cos_el[ru]
        b = torch.stack([t * ca, t * sa, dd * sin_el[rd] - du * sin_el[ru]], dim=1)
        n = torch.linalg.cross(a, b, dim=1)
        norm = torch.sqrt((n * n).sum(dim=1))
        lim = params.edge_rel * d0 + 0.05
        ok = (
            (d0 > 0) & (dl > 0) & (dr > 0) & (du > 0) & (dd > 0) & (ru != rows) & (rd != rows)
            & ((dl - d0).abs() < lim) & ((dr - d0).abs() < lim) & ((du - d0).abs() < lim)
            & ((dd - d0).abs() < lim) & (norm > 1e-12)
        )
        scale = torch.where(ok, 1.0, 0.0) / torch.clamp(norm, min=1e-12)
        scale = torch.where((n * v).sum(dim=1) > 0, -scale, scale)
        return v, n * scale[:, None]

    @staticmethod
    def _along_pixel_ray(tab, rows, cols, n, q, r):
        ce = tab["cos_el"][rows]
        u = torch.stack([ce * tab["cos_az"][cols], ce * tab["sin_az"][cols], tab["sin_el"][rows]], dim=1)
        nu = (n * u).sum(dim=1)
        nq = (n * q).sum(dim=1)
        good = nu.abs() > 0.05
        rc = torch.where(good, nq / torch.where(good, nu, 1.0), r)
        bad = ~torch.isfinite(rc) | (rc <= 0) | ((rc - r).abs() > 0.5)
        return torch.where(bad, r, rc)

    # ------------------------------------------------------------------ ICP
    def prepare_icp(self, kf, src: np.ndarray) -> Any:
        tab = self._proj(kf.projection)
        return tab, self._to(kf.depth.ravel()), self._to(src), kf.params

    def normal_equations(self, ctx, t, gate, huber):
        tab, depth, src, params = ctx
        q = self._transform(self._to(t), src)
        rows, cols, _, ok, _ = self._pixels(tab, q)
        v, n = self._surface(tab, depth, rows, cols, params)
        diff = q - v
        ok = ok & (n.abs().sum(dim=1) > 0) & ((diff * diff).sum(dim=1) < gate**2)
        e = (n * diff).sum(dim=1)
        a = e.abs()
        w = torch.where(a <= huber, 1.0, huber / torch.clamp(a, min=1e-12)) * ok  # 0: not a pair
        jac = torch.cat([torch.linalg.cross(q, n, dim=1), n], dim=1)
        jw = jac * w[:, None]
        e = e * ok
        out = torch.cat([(jw.T @ jac).ravel(), jw.T @ e, torch.stack([ok.sum().to(_F), w.sum(), e @ e])])
        o = out.cpu().numpy()  # the one device -> host transfer of the iteration
        return o[:36].reshape(6, 6), o[36:42], int(o[42]), float(o[43]), float(o[44])

    # ------------------------------------------------------------------ keyframe update
    def integrate(self, kf, points, t):
        tab, pr = self._proj(kf.projection), kf.params
        size = kf.depth.size
        depth, conf = self._to(kf.depth.ravel()), self._to(kf.confidence.ravel())
        q = self._transform(self._to(t), self._to(points))
        rows, cols, rng, ok, off = self._pixels(tab, q)
        keep = torch.nonzero(ok).ravel()
        lin, q, rng, off = (rows * tab["w"] + cols)[keep], q[keep], rng[keep], off[keep]
        order = torch.arange(len(lin), device=self.device)
        best = torch.full((size,), float("inf"), dtype=_F, device=self.device)
        best.scatter_reduce_(0, lin, off, "amin")  # the observation nearest the pixel centre ...
        cand = torch.nonzero(off == best[lin]).ravel()
        first = torch.full((size,), len(lin), dtype=torch.long, device=self.device)
        first.scatter_reduce_(0, lin[cand], order[cand], "amin")  # ... the first of a tie
        win = torch.nonzero(first[lin] == order).ravel()
        px = lin[win]
        r_, c_ = px // tab["w"], px % tab["w"]
        _, n = self._surface(tab, depth, r_, c_, pr)
        r = self._along_pixel_ray(tab, r_, c_, n, q[win], rng[win])
        d, c = depth[px], conf[px]
        empty = c <= 0
        agree = ~empty & ((r - d).abs() <= torch.clamp(pr.agree_rel * d, min=pr.agree_abs_m))
        disagree = ~empty & ~agree
        avg = (c * d + r) / (c + 1.0)
        d_out = torch.where(empty, r, torch.where(agree, avg, d))
        c_up = torch.clamp(c + 1.0, max=pr.max_confidence)
        c_out = torch.where(empty, 1.0, torch.where(agree, c_up, c - 1.0))
        gone = disagree & (c_out <= 0)  # contradicted until no confidence is left: take the new range
        d_out = torch.where(gone, r, d_out)
        c_out = torch.where(gone, 1.0, c_out)
        depth[px], conf[px] = d_out, c_out
        kf.depth[...] = depth.view(kf.depth.shape).to(torch.float32).cpu().numpy()
        kf.confidence[...] = conf.view(kf.depth.shape).to(torch.float32).cpu().numpy()
        counts = torch.stack([empty.sum(), agree.sum(), disagree.sum(), gone.sum()]).cpu().numpy()
        return dict(zip(("new", "agree", "disagree", "replaced"), (int(x) for x in counts), strict=True))

    def coverage(self, kf, points, t):
        tab = self._proj(kf.projection)
        rows, cols, rng, ok, _ = self._pixels(tab, self._transform(self._to(t), self._to(points)))
        d = self._to(kf.depth.ravel())[rows * tab["w"] + cols]
        tol = torch.clamp(kf.params.agree_rel * d, min=kf.params.agree_abs_m)
        good = ok & (d > 0) & ((rng - d).abs() <= 3.0 * tol)
        return float(good.to(_F).mean().cpu())

    def reproject(self, kf, other, self_from_other):
        tab, size = self._proj(kf.projection), kf.depth.size
        w = tab["w"]
        depth_o, conf_o = self._to(other.depth.ravel()), self._to(other.confidence.ravel())
        idx = torch.nonzero(depth_o > 0).ravel()  # row-major, as numpy's nonzero
        v, n = self._surface(tab, depth_o, idx // w, idx % w, other.params)
        t = self._to(self_from_other)
        pts, nrm = self._transform(t, v), n @ t[:3, :3].T
        rows, cols, rng, ok, _ = self._pixels(tab, pts)
        keep = torch.nonzero(ok).ravel()
        lin, rng, cf, pts, nrm = (rows * w + cols)[keep], rng[keep], conf_o[idx][keep], pts[keep], nrm[keep]
        dmin = torch.full((size,), float("inf"), dtype=_F, device=self.device)
        dmin.scatter_reduce_(0, lin, rng, "amin")
        won = torch.nonzero(dmin[lin] == rng).ravel()  # the nearest inherited surface ...
        first = torch.full((size,), len(lin), dtype=torch.long, device=self.device)
        first.scatter_reduce_(0, lin[won], won, "amin")  # ... the first of a tie
        sel = won[first[lin[won]] == won]
        p = lin[sel]
        rc = self._along_pixel_ray(tab, p // w, p % w, nrm[sel], pts[sel], rng[sel])
        depth = torch.zeros(size, dtype=_F, device=self.device)
        c = torch.zeros(size, dtype=_F, device=self.device)
        depth[p] = rc
        c[p] = torch.clamp(torch.floor(cf[sel] / 2.0), min=1.0)  # inherited ranges count for less
        kf.depth = depth.view(kf.depth.shape).to(torch.float32).cpu().numpy()
        kf.confidence = c.view(kf.depth.shape).to(torch.float32).cpu().numpy()
