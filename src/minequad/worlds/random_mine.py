"""Random mines grown drift by drift: straight and curved drifts, 3- and 4-way junctions,
loops, dead ends and ramps, until the network reaches the wanted total length.

Every new drift is accepted only if it keeps clear (half widths + wall) of every
existing drift away from the junction it starts from, so tunnel volumes never
intersect except at their nodes.
"""

from __future__ import annotations

import numpy as np

from minequad.geometry import wrap_angle
from minequad.worlds.layout import wavy
from minequad.worlds.network import Drift, Network, SegmentSet, pair_conflict

MIN_ANGLE = np.radians(60)


def _arc(p0: np.ndarray, heading: float, length: float, turn: float, grade: float,
         step: float = 0.5) -> np.ndarray:
    n = max(8, int(np.ceil(length / step)) + 1)
    s = np.linspace(0.0, length, n)
    hd = heading + turn * s / length
    ds = np.diff(s, prepend=0.0)
    xy = p0[:2] + np.column_stack([np.cumsum(np.cos(hd) * ds), np.cumsum(np.sin(hd) * ds)])
    xy[0] = p0[:2]
    sh = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    return np.column_stack([xy, p0[2] + grade * sh])


def _dirs(drifts: list[Drift], v: int) -> list[float]:
    out = []
    for d in drifts:
        if v in (d.a, d.b):
            p = d.polyline if d.a == v else d.polyline[::-1]
            k = min(6, len(p) - 1)
            out.append(float(np.arctan2(*(p[k, :2] - p[0, :2])[::-1])))
    return out


def _angle_ok(dirs: list[float], h: float) -> bool:
    return all(abs(wrap_angle(h - x)) >= MIN_ANGLE for x in dirs)


def grow_mine(length_m: float, rng: np.random.Generator, width_of, wall_m: float,
              max_tries: int = 6000) -> Network:
    """A random network of total length about ``length_m``; ``width_of(rng)`` draws a drift's max width."""
    nodes = {1: np.zeros(3), 2: np.array([12.0, 0.0, 0.0])}
    drifts = [Drift(1, 2, 12.0, _arc(nodes[1], 0.0, 12.0, 0.0, 0.0), width_knots=np.array([5.0]))]
    sets = [SegmentSet(drifts[0])]
    total = 12.0
    open_nodes = [2]

    def clear(cand: Drift, skip: set[int] = frozenset()) -> bool:
        cs = SegmentSet(cand)
        for k, other in enumerate(sets):
            if k in skip:
                continue
            if pair_conflict(cs, other, wall_m, nodes) is not None:
                return False
        return True

    def add(d: Drift) -> None:
        nonlocal total
        drifts.append(d)
        sets.append(SegmentSet(d))
        total += d.length_m

    tries = 0
    while total < length_m and tries < max_tries and open_nodes:
        tries += 1
        r = rng.random()
        busy = [u for u in open_nodes if 2 <= len(_dirs(drifts, u)) <= 3 and u != 2]
        if r < 0.25 and busy:
            v = busy[int(rng.integers(len(busy)))]
        elif r < 0.6:
            v = open_nodes[int(rng.integers(len(open_nodes)))]
        else:
            v = open_nodes[-1]
        dirs = _dirs(drifts, v)
        if len(dirs) >= 4 or (v == 2 and len(dirs) >= 3):
            open_nodes.remove(v)
            continue
        back = dirs[0] + np.pi
        if len(dirs) >= 2 and rng.random() < 0.6:  # branch off a drift: T- and then X-junctions
            h = dirs[int(rng.integers(len(dirs)))] + rng.choice([np.pi / 2, -np.pi / 2])
            h += rng.normal(0, np.radians(6))
        else:
            turn_choice = rng.choice([0.0, 0.0, np.pi / 2, -np.pi / 2, np.pi / 3, -np.pi / 3])
            h = back + turn_choice + rng.normal(0, np.radians(12))
        if not _angle_ok(dirs, h):
            continue
        ln = float(rng.uniform(15.0, min(60.0, max(16.0, length_m - total + 5))))
        grade = float(rng.uniform(0.04, 0.10) * rng.choice([-1, 1])) if rng.random() < 0.25 \
            else float(rng.uniform(-0.01, 0.01))
        kind = rng.random()
        turn = float(rng.uniform(-1, 1) * np.radians(60)) if kind < 0.4 else 0.0
        poly = _arc(nodes[v], h, ln, turn, grade)
        if 0.4 <= kind < 0.65:  # wiggly drift that leaves and arrives along its chord
            end = poly[-1]
            poly = wavy(nodes[v], end, ln * float(rng.uniform(1.03, 1.10)), 1, float(rng.choice([-1, 1])))
        end = poly[-1]
        if abs(end[2]) > 25.0:
            continue
        if min(np.linalg.norm(end[:2] - p[:2]) for p in nodes.values()) < 14.0:
            continue
        w = width_of(rng)
        nid = max(nodes) + 1
        cand = Drift(v, nid, float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum()), poly,
                     width_knots=np.array([w]))
        nodes[nid] = end
        if not clear(cand):
            del nodes[nid]
            continue
        add(cand)
        open_nodes.append(nid)
        if rng.random() < 0.45:
            _try_loop(nid, nodes, drifts, rng, width_of, clear, add)
    return Network(nodes=nodes, drifts=drifts, notes={"tries": tries})


def _try_loop(nid, nodes, drifts, rng, width_of, clear, add) -> None:
    """Close a loop from the new node to a nearby existing one, if a clear drift fits."""
    p = nodes[nid]
    adj = {d.a for d in drifts if d.b == nid} | {d.b for d in drifts if d.a == nid}
    cands = sorted((float(np.linalg.norm(q[:2] - p[:2])), k) for k, q in nodes.items()
                   if k not in adj and k not in (1, nid))
    for dist, k in cands[:4]:
        if not 18.0 <= dist <= 60.0 or abs(nodes[k][2] - p[2]) / dist > 0.10:
            continue
        dk, dn = _dirs(drifts, k), _dirs(drifts, nid)
        if len(dk) >= 4:
            continue
        h = float(np.arctan2(*(nodes[k][:2] - p[:2])[::-1]))
        if not (_angle_ok(dn, h) and _angle_ok(dk, h + np.pi)):
            continue
        ln = dist * float(rng.uniform(1.0, 1.06))
        poly = wavy(p, nodes[k], ln, 1, float(rng.choice([-1, 1])))
        cand = Drift(nid, k, float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum()), poly,
                     width_knots=np.array([width_of(rng)]))
        if clear(cand):
            add(cand)
            return
