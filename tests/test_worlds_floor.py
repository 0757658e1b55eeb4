"""The rock surface is closed and has its floor at every voxel size: the `small` preset others build on,
small random mines at voxel sizes 0.3-0.5 m (a floor plane falling exactly on a grid plane that is also a
block face used to lose the staging-area floor), and the staging chamber's roof in the collision geoms."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from minequad.worlds import MineConfig, generate, load_mine, write_mine
from minequad.worlds.check import Rays, check_mine
from minequad.worlds.mine import load_preset


def _floor_points(meta: dict, along_m: float = 14.0, step_m: float = 1.0) -> np.ndarray:
    """Floor-centreline points from the start along the staging drift (drift 0 in random mines)."""
    e = next(e for e in meta["edges"] if 1 in (e["from"], e["to"]))
    pl = np.array(e["polyline"])
    if e["from"] != 1:
        pl = pl[::-1]
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pl, axis=0), axis=1))])
    t = np.arange(0.0, min(along_m, s[-1]) + 1e-9, step_m)
    return np.column_stack([np.interp(t, s, pl[:, k]) for k in range(3)])


def _assert_sound(out: Path) -> None:
    problems = check_mine(out)
    assert problems == [], problems
    mine = load_mine(out)
    rays = Rays(mine)
    start = np.array(mine.meta["start"]["position"], float)
    floor = np.vstack([start, _floor_points(mine.meta)])
    o = floor + [0, 0, 1.0]
    down = np.tile([0.0, 0.0, -1.0], (len(o), 1))
    face, dist = rays.first(o, down)
    assert (face >= 0).all(), f"no floor under {o[face < 0][:3]}"
    # the hit is the floor (an upward-facing face about 1 m below), not rock further down
    assert np.all(np.abs(dist - 1.0) < 0.3), dist
    assert np.all(rays.normals[face, 2] > 0.5)
    face, dist = rays.first(o, -down)
    assert (face >= 0).all() and np.all(dist < 6.0)


def _build(out: Path, **cfg) -> Path:
    write_mine(generate(MineConfig(**cfg)), out)
    return out


def test_small_preset_is_sound(tmp_path):
    topo, arts, cfg = load_preset("small")
    assert topo is None and arts is None
    _assert_sound(_build(tmp_path / "small", **cfg))


@pytest.mark.parametrize("voxel,seed", [(0.3, 1), (0.5, 2)])
def test_random_mines_sound_at_voxel_sizes(tmp_path, voxel, seed):
    _assert_sound(_build(tmp_path / "m", length_m=90.0, voxel_m=voxel, n_artifacts=2, seed=seed))


@pytest.mark.slow
@pytest.mark.parametrize("voxel", [0.3, 0.35, 0.4, 0.45, 0.5])
@pytest.mark.parametrize("seed", [0, 4, 7])
def test_random_mines_sound_sweep(tmp_path, voxel, seed):
    _assert_sound(_build(tmp_path / "m", length_m=200.0, voxel_m=voxel, n_artifacts=4, seed=seed))


def test_staging_chamber_has_roof_collision(tmp_path):
    out = _build(tmp_path / "m", length_m=90.0, voxel_m=0.45, n_artifacts=0, seed=5)
    mine = load_mine(out)
    m = mujoco.MjModel.from_xml_path(str(mine.world_xml))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    group = np.array([0, 0, 0, 1, 0, 0], np.uint8)
    gid = np.zeros(1, np.int32)
    start = np.array(mine.meta["start"]["position"], float)
    radius = mine.meta["start"]["staging_radius_m"]
    rays = Rays(mine)
    follows = 0
    for dx, dy in [(0, 0), (0.5 * radius, 0), (0, -0.5 * radius), (-0.4 * radius, 0.4 * radius),
                   (0.3 * radius, -0.6 * radius), (-0.7 * radius, -0.2 * radius)]:
        p = start + [dx, dy, 1.0]
        up = mujoco.mj_ray(m, d, p, np.array([0.0, 0, 1]), group, 1, -1, gid)
        _, dr = rays.first(p[None], np.array([[0.0, 0, 1]]))
        assert up > 0, f"no roof collision above {p}"
        # at least 2 m of headroom (drift 0's own roof reaches into the chamber at the drift's height),
        # and no higher than just above the rock roof
        assert 1.0 < up < dr[0] + 1.5, (p, up, dr[0])
        follows += abs(up - dr[0]) < 0.5
    assert follows >= 3  # away from drift 0's mouth the chamber roof itself is hit, at the rock roof
