"""Eq. (1)-(2) on hand-built point clouds with known answers."""

import numpy as np
import pytest

from minequad.planning.config import PlannerConfig
from minequad.planning.heightmap import cell_centres, height_map, height_map_reference

CFG = PlannerConfig(window=40)


def grid_points(x0, x1, y0, y1, step, z_fn, rng=None, jitter=0.0):
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step), indexing="ij")
    x, y = x.ravel(), y.ravel()
    if rng is not None:
        x = x + rng.uniform(-jitter, jitter, x.shape)
        y = y + rng.uniform(-jitter, jitter, y.shape)
    return np.stack([x, y, z_fn(x, y)], axis=1)


def interior(margin):
    c = cell_centres(CFG)
    return np.abs(c) <= margin


def test_flat_floor_gives_its_height_inside_and_unknown_far_outside():
    pts = grid_points(-1.0, 1.0, -1.0, 1.0, 0.05, lambda x, y: np.full_like(x, -0.5))
    h = height_map(pts, CFG)
    m = interior(0.8)
    assert np.allclose(h[np.ix_(m, m)], -0.5, atol=1e-9)
    c = cell_centres(CFG)
    far = np.abs(c) > 1.0 + CFG.T_d
    assert np.isnan(h[far, :]).all() and np.isnan(h[:, far]).all()


def test_step_takes_the_lowest_surface_and_is_exact_beyond_T_d():
    rng = np.random.default_rng(1)
    pts = grid_points(-1.5, 1.5, -1.0, 1.0, 0.04, lambda x, y: np.where(x < 0.0, 0.0, 0.2), rng, 0.01)
    h = height_map(pts, CFG)
    c = cell_centres(CFG)
    cols = np.abs(c) <= 0.5
    low = (c < -CFG.T_d) & (c > -1.2)
    high = (c > CFG.T_d) & (c < 1.2)
    assert np.allclose(h[np.ix_(low, cols)], 0.0, atol=1e-9)
    assert np.allclose(h[np.ix_(high, cols)], 0.2, atol=1e-9)
    band = (c >= -1.2) & (c <= 1.2)
    prof = h[np.ix_(band, cols)]
    assert np.all(np.isclose(prof, 0.0, atol=1e-9) | np.isclose(prof, 0.2, atol=1e-9))
    assert np.all(np.diff(prof, axis=0) >= -1e-12)  # one step up, in x


def test_ramp_heights_follow_the_slope():
    rng = np.random.default_rng(2)
    slope = 0.25
    pts = grid_points(-1.5, 1.5, -1.5, 1.5, 0.03, lambda x, y: slope * x, rng, 0.01)
    h = height_map(pts, CFG)
    m = interior(1.0)
    c = cell_centres(CFG)
    expect = slope * c[m][:, None] * np.ones(m.sum())[None, :]
    assert np.nanmax(np.abs(h[np.ix_(m, m)] - expect)) < 0.01
    assert np.isfinite(h[np.ix_(m, m)]).all()


def test_ceiling_above_the_floor_is_ignored():
    floor = grid_points(-1.0, 1.0, -1.0, 1.0, 0.05, lambda x, y: np.full_like(x, -0.5))
    roof = grid_points(-1.0, 1.0, -1.0, 1.0, 0.03, lambda x, y: np.full_like(x, 0.8))
    h = height_map(np.concatenate([roof, floor]), CFG)
    m = interior(0.8)
    assert np.allclose(h[np.ix_(m, m)], -0.5, atol=1e-9)
    # without the floor, the roof is the lowest surface there is
    assert np.allclose(height_map(roof, CFG)[np.ix_(m, m)], 0.8, atol=1e-9)


def test_overhang_over_part_of_the_floor_keeps_the_floor():
    floor = grid_points(-1.0, 1.0, -1.0, 1.0, 0.05, lambda x, y: np.zeros_like(x))
    shelf = grid_points(0.0, 1.0, -1.0, 1.0, 0.02, lambda x, y: np.full_like(x, 0.6))
    h = height_map(np.concatenate([shelf, floor]), CFG)
    m = interior(0.8)
    assert np.allclose(h[np.ix_(m, m)], 0.0, atol=1e-9)


def test_lone_sparse_point_is_removed_by_T_f():
    # at a cell corner the point is 0.0707 m from four centres: d_z = 200 < T_f = 250
    corner = np.array([[0.05, 0.05, 0.0]])
    assert np.isnan(height_map(corner, CFG)).all()
    # the failure the paper notes: at a cell centre the point passes any T_f
    centre = np.array([[0.1, 0.2, 0.0]])
    h = height_map(centre, CFG)
    assert np.isfinite(h).sum() == 1
    i, j = np.argwhere(np.isfinite(h))[0]
    assert (cell_centres(CFG)[i], cell_centres(CFG)[j]) == pytest.approx((0.1, 0.2))
    # and a lone point beside a floor does not change the floor
    floor = grid_points(-1.0, 1.0, -1.0, 1.0, 0.05, lambda x, y: np.zeros_like(x))
    spike = np.array([[0.33, 0.27, 0.5]])
    m = interior(0.8)
    assert np.allclose(height_map(np.concatenate([floor, spike]), CFG)[np.ix_(m, m)], 0.0, atol=1e-9)


def test_points_reach_only_cells_within_T_d():
    # a dense little cluster at one spot: known cells are exactly those with centre closer than T_d
    rng = np.random.default_rng(3)
    p = np.array([0.32, -0.41])
    pts = np.concatenate([p + rng.normal(0, 1e-4, (200, 2)), np.full((200, 1), 0.1)], axis=1)
    h = height_map(pts, CFG)
    c = cell_centres(CFG)
    dist = np.hypot(c[:, None] - p[0], c[None, :] - p[1])
    assert not np.isfinite(h[dist > CFG.T_d + 1e-3]).any()
    assert np.isfinite(h[dist < CFG.T_d - 1e-3]).all()


def test_compiled_accumulation_equals_the_literal_sums():
    rng = np.random.default_rng(4)
    cfg = PlannerConfig(window=20, T_f=100.0)
    n = 1500
    pts = np.stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-1.2, 1.2, n),
                    np.where(rng.random(n) < 0.7, rng.normal(-0.4, 0.03, n), rng.uniform(-0.4, 0.9, n))], 1)
    a = height_map(pts, cfg)
    b = height_map_reference(pts, cfg)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    assert np.allclose(a[np.isfinite(a)], b[np.isfinite(b)], atol=1e-5)
    assert np.isfinite(a).mean() > 0.5
