"""Dijkstra over the configuration space, paper eq. (6).

tau' = argmin_tau { L(tau) + D(tau) | tau in T }: the lattice is (i, j, k) = (cell x, cell y,
heading); a step either turns in place by one heading or moves to one of the 16 cells around (the
8 neighbours and the 8 knight moves, so that 32 headings have a move within ~13 deg) keeping the
heading. A step from tau(t) costs, as eq. (6) writes it,

    L_theta |d theta| + L_xy |d| + L_G log C(tau(t)) |d|
        + L_s (arctan(d_y / d_x) - theta)^2 + L_b max(-d . [cos theta, sin theta], 0)

where arctan(d_y/d_x) is the angle of the line of motion, so the sidestep angle is taken modulo pi
into [-pi/2, pi/2] (walking straight back is a reversal, paid by L_b, not a sidestep); a turn in
place has no line of motion and pays no sidestep. log C is taken of max(C, C_min) (a flat floor
has C = 0) and the config makes L_xy + L_G log C_min > 0 so every step costs more than zero.
T, the admissible set, is every path whose nodes, and the cells its knight moves pass between
them, have C at most the cost threshold. Our one relaxation: a robot that finds itself in an
inadmissible pose (an obstacle seen late puts it inside the obstacle's inflation) may leave it by
steps that never raise C and never enter an unknown cell, until it is back in T; from inside T a
path can never leave it. Without this no path exists at all from such a pose, and the robot
would stand there for good.

The direction cost D(tau) = L_D (|Delta| - Delta . d_des), Delta = tau_xy(T) - tau_xy(0), depends
only on the end node, so it is the weight of an edge from every terminal node (one at least
goal_distance along d_des) to one virtual goal node; Dijkstra stops when it pops that virtual
node, which is the exact argmin of L + D over admissible paths ending at a terminal node, reached
just after the first terminal nodes are settled.

The queue is ordered by cost-so-far plus the potential h = (L_xy + L_G log C_min) x (distance still
to go along d_des): no step costs less than that per metre, so h is consistent and this is
Dijkstra's algorithm on potential-reduced step costs (A*): it settles nodes in the same order of
true cost towards the goal and returns the same optimum, with fewer nodes settled. Compiled with
numba.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numba
import numpy as np

from minequad.planning.config import PlannerConfig

MOVES = np.array([(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1),
                  (2, 1), (2, -1), (-2, 1), (-2, -1), (1, 2), (1, -2), (-1, 2), (-1, -2)], dtype=np.int64)
MAX_STEP_CELLS = math.sqrt(5.0)


def _move_cells() -> np.ndarray:
    """Per move, the lattice cells its straight line passes (sampled every half cell, nearest
    cell), end excluded: a move is admissible when these and its end are. Padded with (0, 0)."""
    out = np.zeros((len(MOVES), 4, 2), dtype=np.int64)
    for m, (di, dj) in enumerate(MOVES):
        n = math.ceil(math.hypot(di, dj) / 0.5 - 1e-9)
        cells = []
        for t in np.linspace(0, 1, n + 1)[1:-1]:
            c = (int(np.rint(t * di)), int(np.rint(t * dj)))
            if c != (0, 0) and c != (di, dj) and c not in cells:
                cells.append(c)
        for q, c in enumerate(cells):
            out[m, q] = c
    return out


MOVE_CELLS = _move_cells()


class PlanStatus(enum.Enum):
    OK = "ok"
    COST_TOO_HIGH = "cost_too_high"  # a path exists, but going on costs more than max_cost_per_m allows
    NO_PATH = "no_path"  # no admissible path reaches goal_distance along d_des


@dataclass(frozen=True)
class Plan:
    """Result of one search. ``path`` is (M, 3) (x, y, theta) in the robot frame of the C-space."""

    status: PlanStatus
    path: np.ndarray
    cost: float  # L(tau) of the path
    direction_cost: float  # D(tau)
    expanded: int  # nodes settled

    @property
    def ok(self) -> bool:
        return self.status is PlanStatus.OK


def line_angle(dx: float | np.ndarray, dy: float | np.ndarray, theta: float | np.ndarray):
    """arctan(dy/dx) - theta, as an angle between a line and the heading: in [-pi/2, pi/2]."""
    a = np.arctan2(dy, dx) - theta
    return (a + np.pi / 2) % np.pi - np.pi / 2


def geometric_step_cost(dx, dy, dtheta, theta, cfg: PlannerConfig):
    """The rotation, distance, sidestep and reversal terms of one step of L(tau)."""
    dx, dy, dtheta, theta = (np.asarray(v, dtype=float) for v in (dx, dy, dtheta, theta))
    length = np.hypot(dx, dy)
    side = np.where(length > 0, line_angle(dx, dy, theta) ** 2, 0.0)
    back = np.maximum(-(dx * np.cos(theta) + dy * np.sin(theta)), 0.0)
    return cfg.L_theta * np.abs(dtheta) + cfg.L_xy * length + cfg.L_s * side + cfg.L_b * back


def step_cost(dx, dy, dtheta, theta, c, cfg: PlannerConfig):
    """One term of the sum in L(tau): a step (dx, dy, dtheta) from heading theta where C = c."""
    logc = np.log(np.clip(np.asarray(c, dtype=float), cfg.C_min, cfg.cost_threshold))
    return geometric_step_cost(dx, dy, dtheta, theta, cfg) + cfg.L_G * logc * np.hypot(dx, dy)


def direction_cost(delta: np.ndarray, d_des: np.ndarray, cfg: PlannerConfig) -> float:
    return float(cfg.L_D * (np.hypot(delta[0], delta[1]) - delta[0] * d_des[0] - delta[1] * d_des[1]))


@numba.njit(cache=True)
def _heap_push(keys, vals, size, key, val):  # pragma: no cover - compiled
    if size == keys.shape[0]:
        k2 = np.empty(2 * size)
        v2 = np.empty(2 * size, dtype=np.int64)
        k2[:size] = keys
        v2[:size] = vals
        keys, vals = k2, v2
    i = size
    keys[i] = key
    vals[i] = val
    while i > 0:
        p = (i - 1) // 2
        if keys[p] <= keys[i]:
            break
        keys[p], keys[i] = keys[i], keys[p]
        vals[p], vals[i] = vals[i], vals[p]
        i = p
    return keys, vals, size + 1


@numba.njit(cache=True)
def _heap_pop(keys, vals, size):  # pragma: no cover - compiled
    key, val = keys[0], vals[0]
    size -= 1
    keys[0], vals[0] = keys[size], vals[size]
    i = 0
    while True:
        lft = 2 * i + 1
        if lft >= size:
            break
        m = lft
        if lft + 1 < size and keys[lft + 1] < keys[lft]:
            m = lft + 1
        if keys[i] <= keys[m]:
            break
        keys[m], keys[i] = keys[i], keys[m]
        vals[m], vals[i] = vals[i], vals[m]
        i = m
    return key, val, size


@numba.njit(cache=True)
def _allowed(c_to, c_from, thr):  # pragma: no cover - compiled
    """A step onto cost c_to from cost c_from: into T, or out of it downhill on known ground."""
    return c_to <= thr or (c_from > thr and c_to <= c_from and c_to < np.inf)


@numba.njit(cache=True)
def _dijkstra(C, i0, j0, k0, move_geo, move_len, move_di, move_dj, move_cells, rot_cost, thr, c_min, L_G,
              cell, half, dx_des, dy_des, goal, L_D, h_per_m, dist, pred, seen, gen):  # pragma: no cover
    # dist/pred of node u are valid when seen[u] >= gen, u is settled when seen[u] == gen + 1:
    # the arrays are reused across plans without clearing them.
    K, n0, n1 = C.shape
    keys = np.empty(1 << 16)
    vals = np.empty(1 << 16, dtype=np.int64)
    size = 0
    s = (k0 * n0 + i0) * n1 + j0
    dist[s] = 0.0
    pred[s] = -1
    seen[s] = gen
    keys, vals, size = _heap_push(keys, vals, size, h_per_m * goal, s)
    x0 = (i0 - half) * cell
    y0 = (j0 - half) * cell
    expanded = 0
    while size > 0:
        d, v, size = _heap_pop(keys, vals, size)
        if v < 0:  # the virtual goal: -1 - (terminal node it came from)
            return -1 - v, d, expanded
        if seen[v] == gen + 1:
            continue
        seen[v] = gen + 1
        expanded += 1
        k = v // (n0 * n1)
        i = (v // n1) % n0
        j = v % n1
        ax = (i - half) * cell - x0
        ay = (j - half) * cell - y0
        d = dist[v]
        if ax * dx_des + ay * dy_des >= goal - 1e-9:
            D = L_D * (math.sqrt(ax * ax + ay * ay) - ax * dx_des - ay * dy_des)
            keys, vals, size = _heap_push(keys, vals, size, d + D, -1 - v)
            continue  # a path ends at its terminal node
        c_here = C[k, i, j]
        c = min(max(c_here, c_min), thr)
        logc = L_G * math.log(c)
        for m in range(move_di.shape[0]):
            i2 = i + move_di[m]
            j2 = j + move_dj[m]
            if i2 < 0 or i2 >= n0 or j2 < 0 or j2 >= n1:
                continue
            if not _allowed(C[k, i2, j2], c_here, thr):
                continue
            ok = True
            for q in range(move_cells.shape[1]):
                a = i + move_cells[m, q, 0]
                b = j + move_cells[m, q, 1]
                if (a != i or b != j) and not _allowed(C[k, a, b], c_here, thr):
                    ok = False
            if not ok:
                continue
            u = (k * n0 + i2) * n1 + j2
            if seen[u] == gen + 1:
                continue
            nd = d + move_geo[m, k] + logc * move_len[m]
            if seen[u] < gen or nd < dist[u]:
                seen[u] = gen
                dist[u] = nd
                pred[u] = v
                togo = goal - ((i2 - half) * cell - x0) * dx_des - ((j2 - half) * cell - y0) * dy_des
                keys, vals, size = _heap_push(keys, vals, size, nd + h_per_m * max(togo, 0.0), u)
        for dk in (1, K - 1):
            k2 = (k + dk) % K
            if not _allowed(C[k2, i, j], c_here, thr):
                continue
            u = (k2 * n0 + i) * n1 + j
            if seen[u] == gen + 1:
                continue
            nd = d + rot_cost
            if seen[u] < gen or nd < dist[u]:
                seen[u] = gen
                dist[u] = nd
                pred[u] = v
                togo = goal - ax * dx_des - ay * dy_des
                keys, vals, size = _heap_push(keys, vals, size, nd + h_per_m * max(togo, 0.0), u)
    return -1, np.inf, expanded


class _Workspace:
    """dist / pred / seen arrays reused by every plan on a lattice of one size."""

    def __init__(self) -> None:
        self.n = -1
        self.gen = 0

    def get(self, n: int):
        if n != self.n or self.gen > 2**30:
            self.dist = np.empty(n)
            self.pred = np.empty(n, dtype=np.int32)
            self.seen = np.zeros(n, dtype=np.int32)
            self.n, self.gen = n, 0
        self.gen += 2
        return self.dist, self.pred, self.seen, self.gen


_WS = _Workspace()


def plan(C: np.ndarray, d_des: np.ndarray, cfg: PlannerConfig, start: tuple[int, int, int] | None = None
         ) -> Plan:
    """Eq. (6) on the cost volume C (headings, n, n); ``d_des`` a direction in the robot frame.

    ``start`` = (i, j, k) lattice node of the robot, by default the map centre at heading 0."""
    K, n0, n1 = C.shape
    half = cfg.window // 2
    i0, j0, k0 = start if start is not None else (half, half, 0)
    d = np.asarray(d_des, dtype=float)
    norm = float(np.hypot(d[0], d[1]))
    if not norm > 0:
        raise ValueError("d_des must be a non-zero 2-D direction")
    d = d[:2] / norm
    theta = 2 * np.pi * np.arange(K) / K
    dx = MOVES[:, 0] * cfg.cell
    dy = MOVES[:, 1] * cfg.cell
    length = np.hypot(dx, dy)
    # the part of each move's cost that does not depend on C: (moves, headings)
    geo = geometric_step_cost(dx[:, None], dy[:, None], 0.0, theta[None, :], cfg)
    rot = cfg.L_theta * 2 * np.pi / K
    dist, pred, seen, gen = _WS.get(K * n0 * n1)
    end, total, expanded = _dijkstra(
        np.ascontiguousarray(C, dtype=np.float32), i0, j0, k0, np.ascontiguousarray(geo), length,
        MOVES[:, 0].copy(), MOVES[:, 1].copy(), MOVE_CELLS, rot, cfg.cost_threshold, cfg.C_min, cfg.L_G,
        cfg.cell, half, d[0], d[1], cfg.goal_distance, cfg.L_D, cfg.L_xy + cfg.L_G * math.log(cfg.C_min),
        dist, pred, seen, gen)
    if end < 0:
        return Plan(PlanStatus.NO_PATH, np.empty((0, 3)), math.inf, math.inf, int(expanded))
    nodes = []
    v = int(end)
    while v >= 0:
        nodes.append(v)
        v = int(pred[v])
    nodes = np.array(nodes[::-1])
    k, rem = np.divmod(nodes, n0 * n1)
    i, j = np.divmod(rem, n1)
    path = np.stack([(i - half) * cfg.cell, (j - half) * cfg.cell, theta[k]], axis=1)
    L = float(dist[end])
    D = float(total) - L
    status = PlanStatus.OK if L + D <= cfg.max_cost_per_m * cfg.goal_distance else PlanStatus.COST_TOO_HIGH
    return Plan(status, path, L, D, int(expanded))
