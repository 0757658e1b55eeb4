"""Embedding a listed topology in 3-D so drifts keep their listed lengths and never cross.

1. Stress layout of the nodes in plan (Kamada-Kawai on listed lengths, refined by
   gradient descent): each drift's chord is pulled to its listed length (a chord up
   to 7 % longer stays a straight drift), nodes, chords and drifts at a junction are
   pushed apart.
2. Gentle ramps: node heights from a smooth random field (grades of a few %).
3. A drift whose chord is shorter than listed becomes a wavy polyline
   (``A sin(k pi t) sin(pi t)`` off the chord, leaving each node along the chord)
   whose amplitude is solved so the built
   length is the listed length + 1 %; never shorter.
4. Clearance check (:func:`find_conflicts`); conflicting drifts try other lobe
   counts and sides and are straightened in the next relaxation; a folded drawing
   (crossing chords) is repaired by reflecting nodes back across the chord they
   crossed; failing all that the layout is retried from another start.
"""

from __future__ import annotations

import logging

import networkx as nx
import numpy as np
import torch

from minequad.worlds.network import (
    Drift,
    Network,
    SegmentSet,
    find_conflicts,
    pair_conflict,
    segment_distance,
)
from minequad.worlds.topology import Topology

log = logging.getLogger(__name__)

LENGTH_MARGIN = 0.01  # a bent drift is built at listed * (1 + margin): never shorter, well inside 10 %
# chord / listed length the layout aims for: a chord a little longer than listed stays a straight drift
# (at most 8 % long), a shorter one bends to take up the length
R_LO, R_AIM, R_HI = 0.85, 1.02, 1.07


def _optimize(pos0: np.ndarray, edges: np.ndarray, lengths: np.ndarray, clear: float,
              r_lo: np.ndarray, cross: np.ndarray, iters: int = 300) -> np.ndarray:
    """Refine plan positions: chord ratios in [0.82, 0.97] of listed length, nodes and chords apart."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny tensors: threads only add overhead (and steal shared cores)
    try:
        return _optimize1(pos0, edges, lengths, clear, r_lo, cross, iters)
    finally:
        torch.set_num_threads(threads)


def _optimize1(pos0: np.ndarray, edges: np.ndarray, lengths: np.ndarray, clear: float,
               r_lo: np.ndarray, cross: np.ndarray, iters: int) -> np.ndarray:
    n = len(pos0)
    X = torch.tensor(pos0, dtype=torch.float64, requires_grad=True)
    A = torch.tensor(edges[:, 0])
    B = torch.tensor(edges[:, 1])
    L = torch.tensor(lengths, dtype=torch.float64)
    RLO = torch.tensor(r_lo, dtype=torch.float64)
    XC1 = torch.tensor(cross[:, 0] if len(cross) else np.zeros(0, int))
    XC2 = torch.tensor(cross[:, 1] if len(cross) else np.zeros(0, int))
    adj = np.zeros((n, n), bool)
    adj[edges[:, 0], edges[:, 1]] = adj[edges[:, 1], edges[:, 0]] = True
    iu, ju = np.triu_indices(n, 1)
    m = ~adj[iu, ju]
    NI, NJ = torch.tensor(iu[m]), torch.tensor(ju[m])
    # node vs chord it is not on
    nv, ne = np.meshgrid(np.arange(n), np.arange(len(edges)), indexing="ij")
    nv, ne = nv.ravel(), ne.ravel()
    m = (edges[ne, 0] != nv) & (edges[ne, 1] != nv)
    PV, PE = torch.tensor(nv[m]), torch.tensor(ne[m])
    # chord vs chord without a shared node
    e1, e2 = np.triu_indices(len(edges), 1)
    share = ((edges[e1, 0] == edges[e2, 0]) | (edges[e1, 0] == edges[e2, 1])
             | (edges[e1, 1] == edges[e2, 0]) | (edges[e1, 1] == edges[e2, 1]))
    e1, e2 = e1[~share], e2[~share]
    # only chord pairs that start near each other matter; the refinement moves nodes little
    near = segment_distance(pos0[edges[e1, 0]], pos0[edges[e1, 1]], pos0[edges[e2, 0]],
                            pos0[edges[e2, 1]]) < 2.5 * clear
    E1, E2 = torch.tensor(e1[near]), torch.tensor(e2[near])
    # pairs of drifts at one node
    inc: list[tuple[int, int, int]] = []
    for v in range(n):
        es = np.flatnonzero((edges[:, 0] == v) | (edges[:, 1] == v))
        for x in range(len(es)):
            for y in range(x + 1, len(es)):
                inc.append((v, es[x], es[y]))
    inc_t = torch.tensor(inc if inc else np.zeros((0, 3), int))
    ts = torch.linspace(0.05, 0.95, 5, dtype=torch.float64)

    def point_seg(p, a, b):
        ab = b - a
        t = ((p - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-9)
        t = t.clamp(0, 1)
        return (p - (a + t[..., None] * ab)).norm(dim=-1)

    def other(v, e):
        return torch.where(A[e] == v, B[e], A[e])

    def loss():
        d = (X[A] - X[B]).norm(dim=1)
        r = d / L
        f = 200 * torch.relu(r - R_HI).pow(2).sum() + 100 * torch.relu(RLO - r).pow(2).sum()
        f = f + 0.5 * (r - R_AIM).pow(2).sum()
        dn = (X[NI] - X[NJ]).norm(dim=1)
        f = f + 20 * torch.relu(1 - dn / (1.6 * clear)).pow(2).sum()
        dv = point_seg(X[PV], X[A[PE]], X[B[PE]])
        f = f + 20 * torch.relu(1 - dv / (1.4 * clear)).pow(2).sum()
        if len(E1):
            pts = X[A[E1]][:, None] + ts[None, :, None] * (X[B[E1]] - X[A[E1]])[:, None]
            de = point_seg(pts, X[A[E2]][:, None], X[B[E2]][:, None]).min(dim=1).values
            pts2 = X[A[E2]][:, None] + ts[None, :, None] * (X[B[E2]] - X[A[E2]])[:, None]
            de2 = point_seg(pts2, X[A[E1]][:, None], X[B[E1]][:, None]).min(dim=1).values
            f = f + 20 * torch.relu(1 - torch.minimum(de, de2) / (1.3 * clear)).pow(2).sum()
        if len(XC1):  # untangle: pull the nearest endpoint of each crossing pair across the other chord
            a1, b1, a2, b2 = X[A[XC1]], X[B[XC1]], X[A[XC2]], X[B[XC2]]
            dd = torch.stack([point_seg(a1, a2, b2), point_seg(b1, a2, b2),
                              point_seg(a2, a1, b1), point_seg(b2, a1, b1)], 1).min(1).values
            f = f + 50 * (dd / clear + 0.5).pow(2).sum()
        if len(inc_t):
            v, ea, eb = inc_t[:, 0], inc_t[:, 1], inc_t[:, 2]
            ua = X[other(v, ea)] - X[v]
            ub = X[other(v, eb)] - X[v]
            cos = (ua * ub).sum(1) / (ua.norm(dim=1) * ub.norm(dim=1)).clamp_min(1e-9)
            f = f + 30 * torch.relu(cos - np.cos(np.radians(60))).pow(2).sum()
        return f

    opt = torch.optim.LBFGS([X], lr=1.0, max_iter=iters, line_search_fn="strong_wolfe",
                            tolerance_grad=1e-9, tolerance_change=1e-12, history_size=20)

    def closure():
        opt.zero_grad()
        f = loss()
        f.backward()
        return f

    opt.step(closure)
    return X.detach().numpy().copy()


def _chords_cross(P: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Pairs (e1, e2) of straight chords that properly intersect."""
    def orient(a, b, c):
        return np.sign((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1])
                       - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))
    e1, e2 = np.triu_indices(len(edges), 1)
    A1, B1, A2, B2 = edges[e1, 0], edges[e1, 1], edges[e2, 0], edges[e2, 1]
    share = (A1 == A2) | (A1 == B2) | (B1 == A2) | (B1 == B2)
    e1, e2 = e1[~share], e2[~share]
    a, b, c, d = P[edges[e1, 0]], P[edges[e1, 1]], P[edges[e2, 0]], P[edges[e2, 1]]
    x = (orient(a, b, c) * orient(a, b, d) < 0) & (orient(c, d, a) * orient(c, d, b) < 0)
    return np.stack([e1[x], e2[x]], 1)


def _untangle(P: np.ndarray, edges: np.ndarray, rounds: int = 40) -> np.ndarray:
    """Greedy repair of a folded drawing: reflect one endpoint of a crossing pair across the other
    chord (or pull it to its neighbours' centroid) when that lowers the number of crossings."""
    P = P.copy()
    nbrs = [np.concatenate([edges[edges[:, 0] == v, 1], edges[edges[:, 1] == v, 0]]) for v in range(len(P))]
    for _ in range(rounds):
        cross = _chords_cross(P, edges)
        if len(cross) == 0:
            break
        base = len(cross)
        best = (base, None, None)
        for e1, e2 in cross[:8]:
            for mover, other in ((e1, e2), (e2, e1)):
                a, b = P[edges[other, 0]], P[edges[other, 1]]
                u = (b - a) / max(np.linalg.norm(b - a), 1e-9)
                for v in edges[mover]:
                    rel = P[v] - a
                    refl = a + 2 * (rel @ u) * u - rel
                    for cand in (refl + 0.1 * (refl - P[v]), P[nbrs[v]].mean(0)):
                        Q = P.copy()
                        Q[v] = cand
                        n = len(_chords_cross(Q, edges))
                        if n < best[0]:
                            best = (n, v, cand)
        if best[1] is None:
            break
        P[best[1]] = best[2]
    return P


def wavy(pa: np.ndarray, pb: np.ndarray, length: float, lobes: int, side: float,
         step: float = 0.5) -> np.ndarray:
    """Polyline from pa to pb (3-D) of 3-D length ``length``, bowed off the chord.

    z follows the horizontal arc length linearly (a constant-grade ramp).
    """
    dz = pb[2] - pa[2]
    chord = pb[:2] - pa[:2]
    d = float(np.linalg.norm(chord))
    ux = chord / max(d, 1e-9)
    uy = np.array([-ux[1], ux[0]])
    lh = np.sqrt(max(length ** 2 - dz ** 2, 0.0))  # horizontal length wanted
    n = max(8, int(np.ceil(max(lh, d) / step)) + 1)
    t = np.linspace(0.0, 1.0, n)
    shape = np.sin(lobes * np.pi * t) * np.sin(np.pi * t)

    def plan(amp: float) -> np.ndarray:
        return pa[:2] + t[:, None] * chord + (side * amp * shape)[:, None] * uy

    def hlen(amp: float) -> float:
        return float(np.linalg.norm(np.diff(plan(amp), axis=0), axis=1).sum())

    amp = 0.0
    if lh > d * (1 + 1e-6):
        lo, hi = 0.0, 0.05 * d
        while hlen(hi) < lh:
            hi *= 2.0
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if hlen(mid) < lh else (lo, mid)
        amp = hi  # the upper end: never shorter than wanted
    xy = plan(amp)
    sh = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    z = pa[2] + dz * sh / max(sh[-1], 1e-9)
    return np.column_stack([xy, z])


def _height_field(rng: np.random.Generator, amplitude: float):
    k = rng.uniform(2 * np.pi / 260, 2 * np.pi / 140, size=3)
    th = rng.uniform(0, 2 * np.pi, size=3)
    ph = rng.uniform(0, 2 * np.pi, size=3)
    a = amplitude * np.array([0.5, 0.3, 0.2])

    def f(xy: np.ndarray) -> np.ndarray:
        proj = xy[:, :1] * np.cos(th) + xy[:, 1:2] * np.sin(th)
        return (a * np.sin(k * proj + ph)).sum(1)
    return f


def layout_topology(topo: Topology, rng: np.random.Generator, widths: dict[int, float],
                    wall_m: float, ramp_m: float = 3.0, attempts: int = 3) -> tuple[Network, dict]:
    """Lay out ``topo``; ``widths`` gives each edge's maximum width (by edge index)."""
    ids = sorted(topo.nodes)
    index = {v: k for k, v in enumerate(ids)}
    edges = np.array([[index[e.a], index[e.b]] for e in topo.edges])
    lengths = np.array([e.length_m for e in topo.edges])
    clear = max(widths.values()) + wall_m
    g = nx.Graph()
    g.add_nodes_from(range(len(ids)))
    for (a, b), ln in zip(edges, lengths, strict=True):
        g.add_edge(int(a), int(b), length=float(ln))
    best = None
    for attempt in range(attempts):
        if attempt == 0:
            planar, _ = nx.check_planarity(g)
            init = nx.planar_layout(g) if planar else None
        else:
            init = {v: rng.uniform(-1, 1, 2) for v in g.nodes}
        pos = nx.kamada_kawai_layout(g, pos=init, weight="length")
        P = np.array([pos[v] for v in range(len(ids))], float)
        d = np.linalg.norm(P[edges[:, 0]] - P[edges[:, 1]], axis=1)
        P *= R_AIM * (d * lengths).sum() / max((d * d).sum(), 1e-12)
        zf = _height_field(rng, ramp_m)
        r_lo = np.full(len(edges), R_LO)
        prev = None
        for rnd in range(5):
            P = _optimize(P, edges, lengths, clear, r_lo, _chords_cross(P, edges))
            if len(_chords_cross(P, edges)):
                P = _optimize(_untangle(P, edges), edges, lengths, clear, r_lo, _chords_cross(P, edges))
            P -= P[index[2]]
            ncross = len(_chords_cross(P, edges))
            z = zf(P)
            z -= z[index[2]]
            z[index[1]] = 0.0  # the staging pad is level with the entrance
            P3 = np.column_stack([P, z])
            drifts, conf = _bend_all(topo, P3, index, widths, wall_m)
            err = np.array([dr.length_m / dr.listed_m - 1 for dr in drifts])
            score = (ncross + len(conf), int(np.mean(err <= 0.10) < 0.9), float(np.mean(err)))
            log.debug("layout attempt %d.%d: %d chord crossings, %d conflicts, %.0f %% within 10 %%",
                      attempt, rnd, ncross, len(conf), 100 * np.mean(err <= 0.10))
            if best is None or score < best[0]:
                best = (score, P3, drifts, attempt)
            if ncross + len(conf) == 0 or (ncross > 0 and prev is not None and ncross >= prev):
                break  # done, or this start is stuck folded: try another
            prev = ncross
            # drifts that had to bend into their neighbours: straighten them and relax again
            for c in conf:
                for k in (c.i, c.j):
                    r_lo[k] = min(0.995, r_lo[k] + 0.05)
        if best[0][0] == 0:
            break
    _, P3, drifts, attempt = best
    nodes = {v: P3[index[v]] for v in ids}
    net = Network(nodes=nodes, drifts=drifts)
    conflicts = find_conflicts(drifts, wall_m)
    return net, {"attempts": attempt + 1, "conflicts": len(conflicts)}


def _bend_all(topo: Topology, P3: np.ndarray, index: dict[int, int], widths: dict[int, float],
              wall_m: float) -> tuple[list[Drift], int]:
    centre = P3[:, :2].mean(0)
    drifts: list[Drift | None] = [None] * len(topo.edges)
    order = np.argsort([-e.length_m for e in topo.edges], kind="stable")

    def options(k: int):
        e = topo.edges[k]
        pa, pb = P3[index[e.a]], P3[index[e.b]]
        d = float(np.linalg.norm(pb[:2] - pa[:2]))
        lobes = max(1, int(round(d / 35.0)))
        mid = 0.5 * (pa[:2] + pb[:2])
        ch = (pb[:2] - pa[:2]) / max(d, 1e-9)
        outward = np.sign(np.array([-ch[1], ch[0]]) @ (mid - centre)) or 1.0
        for lo in (lobes, lobes + 1, lobes + 2, max(1, lobes - 1)):
            for side in (outward, -outward):
                yield wavy(pa, pb, e.length_m * (1 + LENGTH_MARGIN), lo, side)

    def make(k: int, poly: np.ndarray) -> Drift:
        e = topo.edges[k]
        return Drift(e.a, e.b, e.length_m, poly, width_knots=np.array([widths[k]]))

    placed: list[SegmentSet] = []
    for k in order:
        best = None
        for poly in options(int(k)):
            cand = make(int(k), poly)
            cs = SegmentSet(cand)
            n = sum(pair_conflict(cs, other, wall_m) is not None for other in placed)
            if best is None or n < best[0]:
                best = (n, cand)
            if n == 0:
                break
        drifts[k] = best[1]
        placed.append(SegmentSet(best[1]))
    final = [d for d in drifts if d is not None]
    return final, find_conflicts(final, wall_m)
