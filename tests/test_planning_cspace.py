"""Eq. (5): rotated-footprint maximum, unknown blocks, blur, and the naive / torch versions agree."""

import numpy as np
import pytest

from minequad.planning.config import PlannerConfig
from minequad.planning.cspace import (
    blur_y,
    configuration_space,
    configuration_space_torch,
    fill_blind,
    footprint_max,
    footprint_max_naive,
    footprints,
)

CFG = PlannerConfig(window=40)


def test_footprint_is_the_robot_rectangle_in_cells():
    k0 = footprints(CFG)[0]
    rows, cols = np.nonzero(k0)
    assert (rows.max() - rows.min() + 1, cols.max() - cols.min() + 1) == (9, 5)  # 0.9 x 0.5 m
    k90 = footprints(CFG)[CFG.headings // 4]
    rows, cols = np.nonzero(k90)
    assert (rows.max() - rows.min() + 1, cols.max() - cols.min() + 1) == (5, 9)
    for k, kern in enumerate(footprints(CFG)):
        assert np.array_equal(kern, kern[::-1, ::-1]), k  # a rectangle is symmetric about its centre
        assert 40 <= kern.sum() <= 50


@pytest.mark.parametrize("k", range(0, 32, 3))
def test_single_obstacle_cell_gives_the_rotated_footprint(k):
    G = np.zeros((40, 40), np.float32)
    G[18, 23] = 1.0
    C = footprint_max(G, CFG)
    kern = footprints(CFG)[k]
    r = kern.shape[0] // 2
    expect = np.zeros((40, 40), bool)
    expect[18 - r:18 + r + 1, 23 - r:23 + r + 1] = kern[::-1, ::-1]
    inner = np.zeros((40, 40), bool)
    inner[r:-r, r:-r] = True  # away from the window edge (outside the window is unknown)
    assert np.array_equal((C[k] == 1.0)[inner], expect[inner])
    assert np.all(C[k][inner & ~expect] == 0.0)


def test_unknown_cells_block_and_the_window_edge_is_unknown():
    G = np.zeros((40, 40), np.float32)
    G[20, 20] = np.nan
    C = footprint_max(G, CFG)
    assert np.isinf(C[0, 16:25, 18:23]).all()  # every pose whose rectangle covers it
    assert np.isfinite(C[0, 10, 20])
    assert np.isinf(C[0, 1, 20]) and np.isinf(C[0, 20, 1])  # rectangle sticks out of the window
    Cb = configuration_space(G, CFG)
    assert np.array_equal(np.isinf(Cb), np.isinf(C))


def test_ours_equals_the_straightforward_definition():
    rng = np.random.default_rng(0)
    G = 1.5 * rng.random((40, 40)).astype(np.float32)
    G[rng.random((40, 40)) < 0.03] = np.nan
    ours = footprint_max(G, CFG)
    naive = footprint_max_naive(G, CFG)
    assert np.array_equal(ours, naive)
    # the slice-by-slice volume is exactly the blur of the footprint maximum
    assert np.array_equal(configuration_space(G, CFG), blur_y(naive, CFG))
    cfg = PlannerConfig(window=40, blur_sigma=0)
    assert np.array_equal(configuration_space(G, cfg), naive)


def test_torch_path_gives_the_same_volume():
    pytest.importorskip("torch")
    rng = np.random.default_rng(1)
    G = rng.random((40, 40)).astype(np.float32)
    G[rng.random((40, 40)) < 0.03] = np.nan
    ours = configuration_space(G, CFG)
    theirs = configuration_space_torch(G, CFG, device="cpu").numpy()
    assert np.array_equal(np.isinf(ours), np.isinf(theirs))
    fin = np.isfinite(ours)
    assert np.allclose(ours[fin], theirs[fin], rtol=0, atol=1e-6)
    cfg = PlannerConfig(window=40, blur_sigma=0)
    assert np.array_equal(configuration_space_torch(G, cfg).numpy(), footprint_max(G, cfg))


def test_blur_is_across_the_robot_y_axis_only_and_keeps_inf():
    C = np.zeros((CFG.headings, 40, 40), np.float32)
    C[:, 10, :] = 0.8  # varies along i (robot x) only: the blur must leave it alone
    assert np.allclose(blur_y(C, CFG), C, atol=1e-6)
    C = np.zeros((CFG.headings, 40, 40), np.float32)
    C[:, :, 30:] = np.inf  # a wall on the robot's right... in j
    B = blur_y(C, CFG)
    assert np.isinf(B[:, :, 30:]).all()
    row = B[0, 20, :30]
    assert np.all(np.diff(row[20:]) >= 0) and row[29] > row[20] >= 0  # dearer towards the wall


def test_unknown_ground_next_to_the_robot_counts_as_flat_but_seen_ground_is_kept():
    cfg = PlannerConfig(window=40, blind_radius=1.0)
    G = np.full((40, 40), np.nan, np.float32)
    G[30, 20] = 0.7  # seen, 1.0 m ahead
    G[21, 20] = 2.0  # seen, right under the robot's nose
    F = fill_blind(G, cfg)
    x = (np.arange(40) - 20) * cfg.cell
    near = np.hypot(x[:, None], x[None, :]) <= 1.0 + 1e-9
    assert F[21, 20] == 2.0 and F[30, 20] == 0.7
    assert np.all(F[near & np.isnan(G)] == 0.0)
    assert np.isnan(F[~near & np.isnan(G)]).all()
    C = configuration_space(F, cfg)
    assert np.isfinite(C[:, 20, 20]).all() and C[0, 20, 20] == 2.0
    assert np.array_equal(fill_blind(G, PlannerConfig(window=40, blind_radius=0)), G, equal_nan=True)
