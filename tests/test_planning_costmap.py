"""Gradient costmap, eq. (3) propagation by a known SE(2) motion and eq. (4) fusion case by case."""

import numpy as np
import pytest

from minequad.planning.config import PlannerConfig
from minequad.planning.costmap import Costmap, fuse, gradient_map, known, propagate, relative_motion, se2

NAN = np.nan


def test_gradient_is_the_slope_and_unknown_spreads_to_its_neighbours():
    cfg = PlannerConfig(window=20)
    i = np.arange(20)[:, None] * np.ones(20)[None, :]
    h = (0.3 * i * cfg.cell).astype(np.float32)
    G = gradient_map(h, cfg.cell)
    assert np.allclose(G, 0.3, atol=1e-5)
    h[10, 10] = np.nan
    G = gradient_map(h, cfg.cell)
    assert np.isnan(G[9, 10]) and np.isnan(G[11, 10]) and np.isnan(G[10, 9]) and np.isnan(G[10, 11])
    assert np.isfinite(G[5, 5])


@pytest.mark.parametrize("prop, meas, expect", [
    (NAN, 0.4, 0.4),   # G' unknown: the measurement
    (0.2, 0.4, 0.3),   # both known: their average
    (0.2, NAN, 0.2),   # only G' known: G' (the overlapping case list's intent)
    (NAN, NAN, NAN),   # neither: unknown
])
def test_fusion_eq4_each_case(prop, meas, expect):
    out = fuse(np.array([[prop]], np.float32), np.array([[meas]], np.float32))
    if np.isnan(expect):
        assert np.isnan(out[0, 0])
    else:
        assert out[0, 0] == pytest.approx(expect)


def _blob_map(cfg):
    G = np.full((cfg.window, cfg.window), np.nan, np.float32)
    c = cfg.window // 2
    G[c + 10:c + 13, c + 3:c + 5] = 0.7  # a known patch 1.0-1.2 m ahead, 0.3-0.4 m left
    return G


@pytest.mark.parametrize("linear", [True, False])
def test_propagation_by_a_known_se2_motion(linear):
    cfg = PlannerConfig(window=60, propagate_linear=linear)
    G = _blob_map(cfg)
    c = cfg.window // 2
    # the robot walks 0.5 m forward then turns left by 90 degrees
    motion = relative_motion((0.0, 0.0, 0.0), (0.5, 0.0, np.pi / 2))
    out = known(*propagate(G, motion, cfg))
    # a world point at robot-t (x, y) is at robot-t+1 (y, -(x - 0.5))
    got = np.argwhere(np.isfinite(out))
    want = set()
    for i, j in np.argwhere(np.isfinite(G)):
        x, y = (i - c) * cfg.cell, (j - c) * cfg.cell
        want.add((int(round(y / cfg.cell)) + c, int(round(-(x - 0.5) / cfg.cell)) + c))
    assert {tuple(v) for v in got} == want
    assert np.allclose(out[np.isfinite(out)], 0.7)


def test_subcell_motions_accumulate_instead_of_rounding_away():
    cfg = PlannerConfig(window=60)
    G0 = _blob_map(cfg)
    G, W = G0, None
    for k in range(1, 11):  # ten steps of 3 cm: the patch must end 0.3 m (3 cells) closer
        G, W = propagate(G, relative_motion((0.03 * (k - 1), 0, 0), (0.03 * k, 0, 0)), cfg, W)
    G = known(G, W)
    c = cfg.window // 2
    rows = np.unique(np.argwhere(np.isfinite(G))[:, 0]) - c
    assert rows.min() == 7 and rows.max() == 9
    assert np.isfinite(G).sum() >= np.isfinite(G0).sum() - 2
    assert np.allclose(G[np.isfinite(G)], 0.7, atol=1e-5)


def test_costmap_update_fuses_in_the_new_frame():
    cfg = PlannerConfig(window=40)
    cm = Costmap(cfg)
    x = (np.arange(40) - 20) * cfg.cell
    h = np.broadcast_to(0.2 * x[:, None], (40, 40)).astype(np.float32).copy()
    G1 = cm.update(h, (0.0, 0.0, 0.0))
    assert np.allclose(G1, 0.2, atol=1e-5)
    flat = np.zeros((40, 40), np.float32)
    flat[:, :20] = np.nan  # the second frame only sees the left half
    G2 = cm.update(flat, (0.0, 0.0, 0.0))
    assert np.allclose(G2[5:35, 25:35], 0.1, atol=1e-5)  # both known: average
    assert np.allclose(G2[5:35, 5:15], 0.2, atol=1e-5)   # only the old map: kept
    assert se2(1, 2, 0)[0, 2] == 1
