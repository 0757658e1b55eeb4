"""Eq. (6): Dijkstra over the C-space with L(tau) + D(tau), admissibility, goal, no path; pruning."""

import numpy as np
import pytest
import scipy.sparse
import scipy.sparse.csgraph

from minequad.geometry import wrap_angle
from minequad.planning.config import PlannerConfig
from minequad.planning.cspace import configuration_space
from minequad.planning.planner import MOVE_CELLS, MOVES, PlanStatus, line_angle, plan, step_cost
from minequad.planning.prune import path_cost, poses_cost, prune, segment_admissible

CFG = PlannerConfig(window=80, goal_distance=2.5)
C0 = CFG.window // 2


def flat(cfg=CFG, value=0.05):
    return np.full((cfg.window, cfg.window), value, np.float32)


def tunnel(cfg=CFG, half_width=1.2):
    G = flat(cfg)
    y = (np.arange(cfg.window) - cfg.window // 2) * cfg.cell
    G[:, np.abs(y) > half_width] = 5.0
    return G


def translations(path):
    d = np.diff(path, axis=0)
    moving = np.hypot(d[:, 0], d[:, 1]) > 0
    return d[moving], path[:-1][moving]


def test_sidestep_angle_is_the_angle_of_the_line_of_motion():
    assert line_angle(1.0, 0.0, 0.0) == pytest.approx(0.0)
    assert line_angle(-1.0, 0.0, 0.0) == pytest.approx(0.0)  # straight back: a reversal, not a sidestep
    assert abs(line_angle(0.0, 1.0, 0.0)) == pytest.approx(np.pi / 2)
    assert line_angle(-1.0, 0.0, np.pi) == pytest.approx(0.0)
    back = step_cost(-0.1, 0.0, 0.0, 0.0, 0.05, CFG)
    fwd = step_cost(0.1, 0.0, 0.0, 0.0, 0.05, CFG)
    side = step_cost(0.0, 0.1, 0.0, 0.0, 0.05, CFG)
    assert back - fwd == pytest.approx(CFG.L_b * 0.1)
    assert side - fwd == pytest.approx(CFG.L_s * (np.pi / 2) ** 2)


def test_goes_straight_down_a_clear_tunnel_and_stops_at_the_goal():
    C = configuration_space(tunnel(), CFG)
    p = plan(C, np.array([1.0, 0.0]), CFG)
    assert p.status is PlanStatus.OK
    end = p.path[-1]
    assert CFG.goal_distance - 1e-9 <= end[0] < CFG.goal_distance + 0.25
    assert np.allclose(p.path[:, 1], 0.0) and np.allclose(p.path[:, 2], 0.0)
    assert p.direction_cost == pytest.approx(0.0)
    assert p.cost == pytest.approx(poses_cost(p.path, C, CFG))  # the path costs what Dijkstra says


def test_avoids_a_wall_and_never_enters_an_inadmissible_cell():
    G = tunnel()
    i = C0 + 12  # a wall across the right 3/4 of the tunnel, 1.2 m ahead
    y = (np.arange(CFG.window) - C0) * CFG.cell
    G[i:i + 2, y < 0.6] = 5.0
    C = configuration_space(G, CFG)
    p = plan(C, np.array([1.0, 0.0]), CFG)
    assert p.status is PlanStatus.OK
    K = CFG.headings
    k = np.rint(p.path[:, 2] / (2 * np.pi / K)).astype(int) % K
    ii = np.rint(p.path[:, 0] / CFG.cell).astype(int) + C0
    jj = np.rint(p.path[:, 1] / CFG.cell).astype(int) + C0
    assert np.all(C[k, ii, jj][1:] <= CFG.cost_threshold)
    crossing = np.abs(p.path[:, 0] - 1.25) < 0.15
    assert crossing.any() and np.all(p.path[crossing, 1] > 0.6)  # through the gap on the left


@pytest.mark.parametrize("d_des", [(0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)])
def test_prefers_turning_and_walking_forward_over_sidestepping_or_reversing(d_des):
    C = configuration_space(flat(), CFG)
    p = plan(C, np.array(d_des), CFG)
    assert p.status is PlanStatus.OK
    d, at = translations(p.path)
    fwd = d[:, 0] * np.cos(at[:, 2]) + d[:, 1] * np.sin(at[:, 2])
    side = np.abs(line_angle(d[:, 0], d[:, 1], at[:, 2]))
    dist = np.hypot(d[:, 0], d[:, 1])
    assert np.sum(dist[fwd < 0]) == 0.0  # never walks backwards
    assert np.sum(dist[side > 0.5]) == 0.0  # never sidesteps by more than ~30 deg
    goal_heading = np.arctan2(d_des[1], d_des[0])
    assert abs(wrap_angle(p.path[-1, 2] - goal_heading)) < 0.2


def test_reports_no_path_when_boxed_in():
    G = flat()
    G[C0 - 12:C0 + 13, C0 - 12:C0 + 13] = 5.0
    G[C0 - 10:C0 + 11, C0 - 10:C0 + 11] = 0.05
    p = plan(configuration_space(G, CFG), np.array([1.0, 0.0]), CFG)
    assert p.status is PlanStatus.NO_PATH and not p.ok and len(p.path) == 0
    assert 0 < p.expanded < 21 * 21 * CFG.headings
    G = flat()
    G[C0 + 8:, :] = np.nan  # unknown blocks like an obstacle
    assert plan(configuration_space(G, CFG), np.array([1.0, 0.0]), CFG).status is PlanStatus.NO_PATH


def test_a_robot_inside_an_obstacle_band_backs_out_downhill_but_never_into_another():
    G = tunnel()
    G[C0 + 3:C0 + 6, C0 - 3:C0 + 4] = 2.0  # a rock touching the robot's nose: the start is inadmissible
    C = configuration_space(G, CFG)
    assert C[0, C0, C0] > CFG.cost_threshold
    p = plan(C, np.array([1.0, 0.0]), CFG)
    assert p.status is PlanStatus.OK
    ii = np.rint(p.path[:, 0] / CFG.cell).astype(int) + C0
    jj = np.rint(p.path[:, 1] / CFG.cell).astype(int) + C0
    kk = np.rint(p.path[:, 2] / (2 * np.pi / CFG.headings)).astype(int) % CFG.headings
    c = C[kk, ii, jj]
    first_in = int(np.argmax(c <= CFG.cost_threshold))
    assert np.all(np.diff(c[:first_in + 1]) <= 0)  # out of the band without climbing
    assert np.all(c[first_in:] <= CFG.cost_threshold)  # and never back into one
    assert first_in > 0
    x = (np.arange(CFG.window) - C0) * CFG.cell
    G = 0.5 + np.hypot(x[:, None], x[None, :]).astype(np.float32)  # every way out climbs
    assert plan(configuration_space(G, CFG), np.array([1.0, 0.0]), CFG).status is PlanStatus.NO_PATH


def test_reports_cost_too_high_when_going_on_is_too_dear():
    cfg = PlannerConfig(window=80, goal_distance=2.5, max_cost_per_m=0.5)
    p = plan(configuration_space(flat(cfg, 0.9), cfg), np.array([1.0, 0.0]), cfg)
    assert p.status is PlanStatus.COST_TOO_HIGH and len(p.path) > 0


def _brute_force(C, d_des, cfg):
    """The same optimum by scipy's Dijkstra on the explicit lattice graph plus one virtual goal node."""
    K, n, _ = C.shape
    N = K * n * n
    half = n // 2
    thr = cfg.cost_threshold
    rows, cols, w = [], [], []
    theta = 2 * np.pi * np.arange(K) / K
    x = (np.arange(n) - half) * cfg.cell

    def allowed(c_to, c_from):  # into T, or out of it downhill on known ground
        return c_to <= thr or (c_from > thr and c_to <= c_from and np.isfinite(c_to))

    for k in range(K):
        for i in range(n):
            for j in range(n):
                v = (k * n + i) * n + j
                along = x[i] * d_des[0] + x[j] * d_des[1]
                if along >= cfg.goal_distance - 1e-9:
                    rows.append(v)
                    cols.append(N)
                    w.append(cfg.L_D * (np.hypot(x[i], x[j]) - along))
                    continue
                here = C[k, i, j]
                for (di, dj), cells in zip(MOVES, MOVE_CELLS, strict=True):
                    i2, j2 = i + di, j + dj
                    if not (0 <= i2 < n and 0 <= j2 < n) or not allowed(C[k, i2, j2], here):
                        continue
                    if all(allowed(C[k, i + a, j + b], here) for a, b in cells):
                        rows.append(v)
                        cols.append((k * n + i2) * n + j2)
                        w.append(float(step_cost(di * cfg.cell, dj * cfg.cell, 0, theta[k], here, cfg)))
                for k2 in ((k + 1) % K, (k - 1) % K):
                    if allowed(C[k2, i, j], here):
                        rows.append(v)
                        cols.append((k2 * n + i) * n + j)
                        w.append(cfg.L_theta * 2 * np.pi / K)
    g = scipy.sparse.csr_matrix((w, (rows, cols)), shape=(N + 1, N + 1))
    dist = scipy.sparse.csgraph.dijkstra(g, indices=(0 * n + half) * n + half)
    return dist[N]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_search_finds_the_exact_optimum_of_L_plus_D(seed):
    cfg = PlannerConfig(window=24, headings=8, goal_distance=0.8, blur_sigma=0)
    rng = np.random.default_rng(seed)
    G = rng.uniform(0.0, 0.6, (24, 24)).astype(np.float32)
    G[rng.random((24, 24)) < 0.08] = 3.0
    G[9:15, 9:15] = 0.05  # room to start
    C = configuration_space(G, cfg)
    d_des = np.array([np.cos(seed), np.sin(seed)])
    p = plan(C, d_des, cfg)
    best = _brute_force(C, d_des, cfg)
    if np.isinf(best):
        assert p.status is PlanStatus.NO_PATH
    else:
        assert p.cost + p.direction_cost == pytest.approx(best, rel=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_pruning_never_raises_the_cost_nor_leaves_the_admissible_set(seed):
    rng = np.random.default_rng(seed)
    G = tunnel(half_width=1.8)
    G += rng.uniform(0, 0.3, G.shape).astype(np.float32)
    for _ in range(6):
        i, j = rng.integers(C0 + 4, C0 + 24), rng.integers(C0 - 15, C0 + 15)
        G[i:i + 2, j:j + 3] = 5.0
    C = configuration_space(G, CFG)
    p = plan(C, np.array([np.cos(0.3 * seed - 0.6), np.sin(0.3 * seed - 0.6)]), CFG)
    assert p.status is PlanStatus.OK
    wp = prune(p.path, C, CFG)
    assert np.array_equal(wp[0], p.path[0]) and np.array_equal(wp[-1], p.path[-1])
    assert len(wp) < len(p.path)
    assert path_cost(wp, C, CFG) <= p.cost + 1e-9
    for m in range(len(wp) - 1):
        assert segment_admissible(wp[m], wp[m + 1], C, CFG, allow_start=(m == 0))


def test_pruning_a_straight_run_leaves_its_ends():
    C = configuration_space(tunnel(), CFG)
    p = plan(C, np.array([1.0, 0.0]), CFG)
    wp = prune(p.path, C, CFG)
    assert len(wp) == 2


def test_configs_planner_yaml_is_the_defaults():
    # configs/planner.yaml says it holds every field at its default: the model is their one home.
    from pathlib import Path

    from minequad.config import load_config

    yaml = Path(__file__).resolve().parents[1] / "configs" / "planner.yaml"
    assert load_config(PlannerConfig, yaml).model_dump() == PlannerConfig().model_dump()
