"""Mine worlds: generated directory contract, determinism, floors, MuJoCo world, and `mine check`."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from minequad.worlds import FLOOR_TYPES, MATERIALS, MineConfig, generate, load_mine, write_mine
from minequad.worlds.check import check_mine
from minequad.worlds.mine import write_npz

SMALL = {"length_m": 380.0, "voxel_m": 0.45, "n_artifacts": 10}


def _make(out: Path, seed: int = 3) -> Path:
    cfg = MineConfig(seed=seed, **SMALL)
    write_mine(generate(cfg), out)
    return out


@pytest.fixture(scope="module")
def mine_dir(tmp_path_factory) -> Path:
    return _make(tmp_path_factory.mktemp("mine") / "m")


def test_directory_contract(mine_dir):
    mine = load_mine(mine_dir)
    meta = mine.meta
    for key in ("nodes", "edges", "artifacts", "start", "total_length_m", "materials", "seed"):
        assert key in meta
    assert meta["materials"] == list(MATERIALS)
    assert mine.vertices.dtype == np.float32 and mine.vertices.shape[1] == 3
    assert mine.faces.dtype == np.int32 and mine.faces.max() < len(mine.vertices)
    assert mine.face_material.dtype == np.uint8 and mine.face_material.max() < len(MATERIALS)
    assert mine.face_instance.dtype == np.int32
    assert set(np.unique(mine.face_instance)) == {-1, *range(len(meta["artifacts"]))}
    for e in meta["edges"]:
        assert 2.5 <= e["width_m"] <= 6.0 and 2.0 <= e["height_m"] <= 4.0
        assert e["floor"] in FLOOR_TYPES
        pl = np.array(e["polyline"])
        assert np.linalg.norm(pl[0] - meta["nodes"][[n["id"] for n in meta["nodes"]].index(e["from"])]
                              ["position"]) < 1e-3
    g = mine.graph()
    assert g.number_of_edges() == len(meta["edges"]) and 1 in g and 2 in g
    assert abs(meta["total_length_m"] - SMALL["length_m"]) < 60.0
    types = {a["type"] for a in meta["artifacts"]}
    assert types == {"fire_extinguisher", "backpack", "drill", "cell_phone", "survivor"}
    # artifact triangles carry their type's material
    for a in meta["artifacts"]:
        mats = np.unique(mine.face_material[mine.face_instance == a["id"]])
        assert list(mats) == [MATERIALS.index(a["type"])]


def test_every_floor_type_present(mine_dir):
    mine = load_mine(mine_dir)
    floors = {e["floor"] for e in mine.meta["edges"]}
    assert floors == set(FLOOR_TYPES)
    # and the ray mesh shows them: floor faces carry each floor's material
    present = {MATERIALS[m] for m in np.unique(mine.face_material[mine.face_instance < 0])}
    assert set(FLOOR_TYPES) <= present and "rock" in present and "track" in present


def test_world_compiles_with_faithful_collision(mine_dir):
    mine = load_mine(mine_dir)
    m = mujoco.MjModel.from_xml_path(str(mine.world_xml))
    gt = m.geom_type
    vis = (m.geom_group == 0)
    # the full mesh is visual only; collision comes from hfields, boxes and cylinders in group 3
    assert np.all(gt[vis] == mujoco.mjtGeom.mjGEOM_MESH)
    assert np.all(m.geom_contype[vis] == 0) and np.all(m.geom_conaffinity[vis] == 0)
    col = m.geom_group == 3
    assert {int(x) for x in np.unique(gt[col])} <= {int(mujoco.mjtGeom.mjGEOM_HFIELD),
                                                    int(mujoco.mjtGeom.mjGEOM_BOX),
                                                    int(mujoco.mjtGeom.mjGEOM_CYLINDER)}
    assert (gt[col] == mujoco.mjtGeom.mjGEOM_HFIELD).sum() > 10
    assert m.nlight == 0
    for a in mine.meta["artifacts"]:
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"artifact_{a['id']}")
        assert b >= 0 and np.all(m.geom_group[m.geom_bodyid == b] == 1)
    # mud is slippery
    mud = [e for e in mine.meta["edges"] if e["floor"] == "mud"]
    assert mud and mud[0]["friction"] < min(e["friction"] for e in mine.meta["edges"] if e["floor"] != "mud")
    # floor height fields agree with the ray mesh: a ray down from a drift centreline hits both at ~same z
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    from minequad.worlds.check import Rays

    rays = Rays(mine)
    gid = np.zeros(1, np.int32)
    diffs = []
    for e in mine.meta["edges"]:
        pl = np.array(e["polyline"])
        p = pl[len(pl) // 2] + [0.3, 0.2, 1.5]
        group = np.array([0, 0, 0, 1, 0, 0], np.uint8)
        dm = mujoco.mj_ray(m, d, p, np.array([0.0, 0, -1]), group, 1, -1, gid)
        _, dr = rays.first(p[None], np.array([[0.0, 0, -1]]))
        if dm > 0 and np.isfinite(dr[0]):
            diffs.append(abs(dm - dr[0]))
    assert len(diffs) >= len(mine.meta["edges"]) - 1
    assert np.median(diffs) < 0.05 and max(diffs) < 0.35


def test_check_accepts_generated_mine(mine_dir):
    assert check_mine(mine_dir) == []


def test_check_rejects_hole_in_wall(mine_dir, tmp_path):
    bad = tmp_path / "holed"
    shutil.copytree(mine_dir, bad)
    mine = load_mine(bad)
    e = mine.meta["edges"][2]
    pl = np.array(e["polyline"])
    c = pl[len(pl) // 2]
    t = pl[len(pl) // 2 + 1] - pl[len(pl) // 2 - 1]
    n = np.array([-t[1], t[0], 0]) / np.linalg.norm(t[:2])
    wall = c + n * 0.5 * e["width_m"] + [0, 0, 1.2]
    cen = mine.vertices[mine.faces].mean(1)
    keep = np.linalg.norm(cen - wall, axis=1) > 0.8
    assert (~keep).sum() > 4
    write_npz(bad / "mesh.npz", vertices=mine.vertices, faces=mine.faces[keep],
              face_material=mine.face_material[keep], face_instance=mine.face_instance[keep])
    problems = check_mine(bad)
    assert any("open edges" in p for p in problems), problems


def test_check_rejects_artifact_in_rock(mine_dir, tmp_path):
    bad = tmp_path / "buried"
    shutil.copytree(mine_dir, bad)
    meta = json.loads((bad / "mine.json").read_text())
    a = meta["artifacts"][0]
    e = meta["edges"][a["drift"]]
    pl = np.array(e["polyline"])
    k = len(pl) // 2
    t = pl[k + 1] - pl[k - 1]
    n = np.array([-t[1], t[0], 0]) / np.linalg.norm(t[:2])
    a["position"] = list(pl[k] + n * (0.5 * e["width_m"] + 2.5) + [0, 0, 1.0])
    (bad / "mine.json").write_text(json.dumps(meta))
    problems = check_mine(bad)
    assert any(f"artifact {a['id']}" in p and "inside rock" in p for p in problems), problems


def test_same_seed_same_bytes(mine_dir, tmp_path):
    again = _make(tmp_path / "again")
    files = sorted(p.relative_to(mine_dir) for p in mine_dir.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for f in files:
        assert (mine_dir / f).read_bytes() == (again / f).read_bytes(), f


def test_view_writes_valid_rrd(mine_dir, tmp_path):
    import subprocess

    from minequad.worlds.view import log_mine

    rrd = log_mine(mine_dir, tmp_path / "mine.rrd")
    assert rrd.stat().st_size > 10_000
    rerun = Path(sys.executable).with_name("rerun")
    r = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_textures_fine_seamless_and_distinct():
    from minequad.worlds.mjcf import TEXEL_M, TEXTURE_PX, TEXTURES, texture_image

    means = []
    for name in TEXTURES:
        img = texture_image(name).astype(float).mean(axis=2)
        assert img.shape == (TEXTURE_PX, TEXTURE_PX)
        step = np.abs(np.diff(img, axis=1)).mean()  # texel-to-texel contrast: grain SGBM can match
        assert step > 6.0, name
        # Seamless: across the wrap-around seam the image changes as it does between neighbours.
        assert np.abs(img[:, 0] - img[:, -1]).mean() < 1.3 * step, name
        assert np.abs(img[0] - img[-1]).mean() < 1.3 * np.abs(np.diff(img, axis=0)).mean(), name
        means.append(texture_image(name).reshape(-1, 3).mean(axis=0))
    means = np.array(means)
    gaps = np.linalg.norm(means[:, None] - means[None], axis=2) + 1e9 * np.eye(len(means))
    assert gaps.min() > 8.0  # materials look different
    assert 0.003 <= TEXEL_M <= 0.008


def test_textured_mesh_projects_each_face_once():
    from minequad.worlds.mjcf import TEXEL_M, TEXTURE_PX, textured_mesh

    # A floor square and a wall square sharing an edge: the shared vertices are split.
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [1, 0, 1], [1, 1, 1]], float)
    F = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]])
    V2, F2, uv, n = textured_mesh(V, F)
    assert len(V2) == 8 and F2.shape == F.shape
    assert np.allclose(V2[F2], V[F])
    period = TEXEL_M * TEXTURE_PX
    floor, wall = F2[:2].ravel(), F2[2:].ravel()
    assert np.allclose(uv[floor] * period, V2[floor][:, :2])
    assert np.allclose(uv[wall] * period, V2[wall][:, 1:])
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
