"""Generating a mine directory (mine.json, mesh.npz, world.xml + assets) and loading it back."""

from __future__ import annotations

import functools
import json
import time
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import numpy as np
import pydantic

from minequad.config import BaseConfig
from minequad.errors import UserError
from minequad.resources import presets_dir, resource
from minequad.worlds import artifacts as art
from minequad.worlds.geometry import (
    RAIL_GAUGE_HALF,
    RAIL_H,
    RAIL_HALF,
    SAMPLE_M,
    TAPER_M,
    TIE_H,
    TIE_HALF,
    TIE_LEN,
    TIE_PITCH,
    Alcove,
    Chamber,
    FloorModel,
    knots_for,
    rock_surface,
    sample_drift,
)
from minequad.worlds.layout import layout_topology
from minequad.worlds.mjcf import Box, Disc, HField, textured_mesh, world_xml
from minequad.worlds.network import Network, find_conflicts
from minequad.worlds.random_mine import grow_mine
from minequad.worlds.topology import (
    ARTIFACT_TYPES,
    FLOOR_TYPES,
    MAX_ARTIFACTS,
    MAX_TOTAL_LENGTH_M,
    read_artifacts,
    read_edgelist,
)

MATERIALS: tuple[str, ...] = ("rock", *FLOOR_TYPES, "track", *ARTIFACT_TYPES)
ROCK, TRACK = 0, MATERIALS.index("track")
PRESET_DIR = presets_dir()
MAX_SEED = 2**32 - 1
MIN_LENGTH_M = 20.0  # of a random mine: the staging drift and a little more


class Preset(BaseConfig):
    """``assets/mines/presets/<name>.yaml``: inputs (packaged files, by repository path), config overrides."""

    topology: str | None = None
    artifacts: str | None = None
    config: dict = {}


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def load_preset(name: str) -> tuple[Path | None, Path | None, dict]:
    """(topology CSV, artifacts YAML, config overrides) of a named preset."""
    from minequad.config import read_yaml, validation_error

    path = PRESET_DIR / f"{name}.yaml"
    if not path.is_file():
        raise UserError(f"--preset: unknown preset {name!r} (known: {', '.join(preset_names())})")
    raw, text = read_yaml(path)
    try:
        pre = Preset.model_validate(raw or {})
    except pydantic.ValidationError as e:
        raise validation_error(path, text, e) from None
    topology = resource(pre.topology) if pre.topology else None
    return topology, resource(pre.artifacts) if pre.artifacts else None, dict(pre.config)


class MineConfig(BaseConfig):
    """How mines are generated (``configs/mine.yaml``)."""

    seed: int = pydantic.Field(0, ge=0, le=MAX_SEED)
    length_m: float = pydantic.Field(1000.0, gt=MIN_LENGTH_M, le=MAX_TOTAL_LENGTH_M)
    voxel_m: float = pydantic.Field(0.4, ge=0.1, le=1.0)
    wall_m: float = pydantic.Field(1.0, ge=0.0)  # rock kept between neighbouring drifts
    rough_m: float = pydantic.Field(0.12, ge=0.0, le=0.4)
    width_min_m: float = pydantic.Field(2.5, ge=1.5)
    width_max_m: float = pydantic.Field(5.5, le=6.0)
    height_min_m: float = pydantic.Field(2.0, ge=1.5)
    height_max_m: float = pydantic.Field(4.0, le=6.0)
    ramp_m: float = pydantic.Field(3.0, ge=0.0)  # height relief of laid-out courses
    hfield_res_m: float = pydantic.Field(0.1, ge=0.02, le=0.5)
    chunk_m: float = pydantic.Field(6.0, ge=1.0)
    n_artifacts: int = pydantic.Field(20, ge=0, le=MAX_ARTIFACTS)
    staging_radius_m: float = pydantic.Field(8.0, ge=3.0)
    friction: dict[str, float] = {"concrete": 1.0, "gravel": 0.9, "rail": 0.8, "ruts": 0.9,
                                  "mud": 0.35, "rubble": 0.8}
    floor_weights: dict[str, float] = {"concrete": 1.0, "gravel": 1.5, "rail": 1.0, "ruts": 1.0,
                                       "mud": 0.8, "rubble": 0.8}


@dataclass
class Built:
    meta: dict
    vertices: np.ndarray
    faces: np.ndarray
    face_material: np.ndarray
    face_instance: np.ndarray
    model: FloorModel
    hfields: list
    boxes: list
    discs: list
    timings: dict


Progress = Callable[[str, float], None]


def _floors(n: int, rng: np.random.Generator, weights: dict[str, float], fixed: list[str | None],
            staging: set[int], all_types: bool) -> list[str]:
    names = list(FLOOR_TYPES)
    w = np.array([weights.get(f, 0.0) for f in names])
    if w.sum() <= 0:
        w = np.ones(len(names))
    out = [str(rng.choice(names, p=w / w.sum())) for _ in range(n)]
    free = [i for i in range(n) if fixed[i] is None and i not in staging]
    if all_types and len(free) >= len(names):
        for f, i in zip(rng.permutation(names), rng.permutation(free)[: len(names)], strict=False):
            out[int(i)] = str(f)
    for i in range(n):
        if fixed[i] is not None:
            out[i] = fixed[i]
        elif i in staging:
            out[i] = "concrete"
    return out


def generate(cfg: MineConfig, topology: Path | None = None, artifacts_yaml: Path | None = None,
             progress: Progress | None = None) -> Built:
    """Lay out (or grow) the network, build the rock surface, collision pieces and artifacts."""
    t0 = time.perf_counter()
    tick = progress or (lambda stage, frac: None)
    rng = np.random.default_rng(cfg.seed)
    specs = read_artifacts(artifacts_yaml) if artifacts_yaml is not None else None
    tick("layout", 0.0)
    w_max = cfg.width_max_m
    layout_info: dict = {}
    if topology is not None:
        topo = read_edgelist(topology)
        widths = {k: float(rng.uniform(max(cfg.width_min_m + 0.5, w_max - 1.5), w_max))
                  for k in range(len(topo.edges))}
        net, layout_info = layout_topology(topo, rng, widths, cfg.wall_m, cfg.ramp_m)
        fixed = [e.floor for e in topo.edges]
        source = {"kind": "edgelist", "file": str(topology)}
    else:
        net = grow_mine(cfg.length_m, rng, lambda r: float(r.uniform(max(cfg.width_min_m + 0.5, w_max - 1.5),
                                                                      w_max)), cfg.wall_m)
        fixed = [None] * len(net.drifts)
        source = {"kind": "random", "length_m": cfg.length_m}
    staging = {i for i, d in enumerate(net.drifts) if 1 in (d.a, d.b)}
    floors = _floors(len(net.drifts), rng, cfg.floor_weights, fixed, staging, topology is None)
    for d, f in zip(net.drifts, floors, strict=True):
        d.floor = f
        d.reserve_m = d.max_width
        wk, hk = knots_for(d.length_m, rng, d.max_width, cfg.width_min_m,
                           (cfg.height_min_m, cfg.height_max_m))
        d.width_knots, d.height_knots = wk, hk
    t_layout = time.perf_counter() - t0
    tick("layout", 1.0)

    samples = [sample_drift(d, i, 1000 + i) for i, d in enumerate(net.drifts)]
    chambers = _chambers(net, samples, cfg)
    # artifacts: plan first, since alcoves are carved into the rock
    if specs is not None:
        types = [s.type for s in specs]
        targets = [float(np.hypot(s.position[0], s.position[1])) for s in specs]
    else:
        types = art.default_types(cfg.n_artifacts, rng)
        targets = None
    plans = art.plan_artifacts(net, rng, types, targets) if types else []
    alcoves = []
    for p in plans:
        if p.mode == "alcove":
            ds = samples[p.drift]
            i = min(int(round(p.s / SAMPLE_M)), len(ds.s) - 1)
            out = p.side * ds.n[i]
            half = np.array([0.55, 0.5, 0.65])
            centre = ds.c[i] + out * (0.5 * ds.w[i] * 0.95 + half[1] - 0.25)
            fz = ds.c[i, 2] + p.ledge
            alcoves.append(Alcove(p.drift, np.array([centre[0], centre[1], fz]), ds.t[i], out, half, fz))
            p.extra["alcove"] = len(alcoves) - 1
    model = FloorModel(net, samples, chambers, alcoves, cfg.seed, cfg.rough_m)

    t1 = time.perf_counter()
    V, F = rock_surface(model, cfg.voxel_m, progress=lambda k, n: tick("rock", k / n))
    fmat = np.zeros(len(F), np.uint8)
    # floor faces take the floor's material and lie exactly on the floor function
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
    cen = V[F].mean(1)
    up = fn[:, 2] > 0.55
    hz = model.height(cen[up], detail=False)
    fl = np.flatnonzero(up)[np.abs(cen[up, 2] - hz) < 0.6 * cfg.voxel_m + 0.1]
    fmat[fl] = 1 + model.material_of(cen[fl])
    vsel = np.unique(F[fl])
    vz = model.height(V[vsel], detail=True, ties=False)
    close = np.abs(V[vsel, 2] - vz) < 0.6 * cfg.voxel_m + 0.1
    V[vsel[close], 2] = vz[close]
    t_rock = time.perf_counter() - t1
    tick("rock", 1.0)

    parts_v, parts_f, parts_m, parts_i = [V], [F], [fmat], [np.full(len(F), -1, np.int32)]
    nv = len(V)
    tv, tf = _track_parts(model)
    if len(tv):
        parts_v.append(tv)
        parts_f.append(tf + nv)
        parts_m.append(np.full(len(tf), TRACK, np.uint8))
        parts_i.append(np.full(len(tf), -1, np.int32))
        nv += len(tv)
    ground = _Ground(np.concatenate(parts_v), np.concatenate(parts_f))
    placed = _place_artifacts(model, plans, rng, cfg, ground)
    for k, a in enumerate(placed):
        m = art.artifact_mesh(a["model"], np.array(a["base"]), a["yaw"])
        parts_v.append(np.asarray(m.vertices))
        parts_f.append(np.asarray(m.faces) + nv)
        parts_m.append(np.full(len(m.faces), MATERIALS.index(a["type"]), np.uint8))
        parts_i.append(np.full(len(m.faces), k, np.int32))
        nv += len(m.vertices)
    tick("collision", 0.0)
    t2 = time.perf_counter()
    hfields, boxes, discs = _collision(model, cfg)
    t_coll = time.perf_counter() - t2
    tick("collision", 1.0)

    node1 = net.nodes[1]
    to2 = net.nodes[2] - node1
    lengths = [d.length_m for d in net.drifts]
    errs = np.array([d.length_m / d.listed_m - 1 for d in net.drifts])
    conflicts = find_conflicts(net.drifts, cfg.wall_m)
    meta = {
        "format": "minequad-mine/1",
        "seed": cfg.seed,
        "source": source,
        "materials": list(MATERIALS),
        "nodes": [{"id": int(k), "position": _r(p), "degree": int(net.graph().degree(k)),
                   "role": {1: "staging", 2: "entrance"}.get(int(k), "junction")}
                  for k, p in sorted(net.nodes.items())],
        "edges": [{"id": i, "from": int(d.a), "to": int(d.b), "length_m": round(lengths[i], 3),
                   "listed_length_m": round(d.listed_m, 3),
                   "width_m": round(float(samples[i].w.mean()), 3),
                   "height_m": round(float(samples[i].h.mean()), 3),
                   "width_range_m": _r([samples[i].w.min(), samples[i].w.max()]),
                   "height_range_m": _r([samples[i].h.min(), samples[i].h.max()]),
                   "floor": d.floor, "friction": cfg.friction[d.floor],
                   "polyline": [_r(p) for p in d.polyline[:: max(1, len(d.polyline) // 200)]]
                   + ([_r(d.polyline[-1])] if (len(d.polyline) - 1) % max(1, len(d.polyline) // 200) else [])}
                  for i, d in enumerate(net.drifts)],
        "artifacts": placed,
        "artifact_placement": ("DARPA-frame positions do not fit this layout: each artifact is placed at "
                               "about the same path distance from the entrance as its listed position's "
                               "distance from the DARPA origin (target_distance_m)") if specs is not None
        else "random: spread over the network, floors, walls and alcoves, some just past junctions",
        "start": {"position": _r(node1), "yaw": round(float(np.arctan2(to2[1], to2[0])), 5),
                  "staging_radius_m": cfg.staging_radius_m},
        "total_length_m": round(float(sum(lengths)), 3),
        "layout": {"edge_length_error": {"p50": round(float(np.percentile(errs, 50)), 5),
                                         "p90": round(float(np.percentile(errs, 90)), 5),
                                         "max": round(float(np.abs(errs).max()), 5),
                                         "min": round(float(errs.min()), 5)},
                   "clearance_conflicts": [[c.i, c.j, round(c.distance, 3), round(c.needed, 3)]
                                           for c in conflicts],
                   **layout_info},
        "config": cfg.model_dump(mode="json"),
    }
    timings = {"layout_s": t_layout, "rock_s": t_rock, "collision_s": t_coll,
               "total_s": time.perf_counter() - t0}
    return Built(meta, np.concatenate(parts_v).astype(np.float32), np.concatenate(parts_f).astype(np.int32),
                 np.concatenate(parts_m), np.concatenate(parts_i), model, hfields, boxes, discs, timings)


def _r(p) -> list[float]:
    return [round(float(x), 4) for x in p]


def _chambers(net: Network, samples, cfg: MineConfig) -> list[Chamber]:
    out = []
    g = net.graph()
    for v in sorted(net.nodes):
        if v == 1:
            out.append(Chamber(1, net.nodes[1].copy(), cfg.staging_radius_m, 5.0))
            continue
        if g.degree(v) < 2:
            continue
        ws, hs = [], []
        for i, d in enumerate(net.drifts):
            if v in (d.a, d.b):
                j = 0 if d.a == v else -1
                ws.append(samples[i].w[j])
                hs.append(samples[i].h[j])
        out.append(Chamber(int(v), net.nodes[v].copy(), 0.5 * max(ws) * 1.1, max(hs)))
    return out


def _box_mesh(centre: np.ndarray, t: np.ndarray, n: np.ndarray,
              half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    z = np.array([0.0, 0.0, 1.0])
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float) * half
    V = centre + corners[:, :1] * t + corners[:, 1:2] * n + corners[:, 2:3] * z
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return V, F


def _track_parts(model: FloorModel) -> tuple[np.ndarray, np.ndarray]:
    """Ties and rails of rail-track floors as explicit boxes (the voxel mesh is too coarse for them)."""
    vs, fs = [], []
    nv = 0
    for ds in model.samples:
        if ds.floor != "rail":
            continue
        lo, hi = 1.0 + TAPER_M, ds.length - 1.0 - TAPER_M
        for s0 in np.arange(np.ceil(lo / TIE_PITCH) * TIE_PITCH, hi - TIE_LEN, TIE_PITCH):
            sm = s0 + TIE_LEN / 2
            i = min(int(round(sm / SAMPLE_M)), len(ds.s) - 1)
            c = ds.c[i] + ds.t[i] * (sm - ds.s[i])
            t = ds.t[i].copy()
            t[2] = 0
            t /= np.linalg.norm(t)
            half = np.array([TIE_LEN / 2, TIE_HALF, TIE_H / 2 + 0.02])
            v, f = _box_mesh(c + [0, 0, TIE_H / 2 - 0.02], t, ds.n[i], half)
            vs.append(v)
            fs.append(f + nv)
            nv += 8
        for s0 in np.arange(lo, hi - 1.0, 1.0):
            i0, i1 = int(round(s0 / SAMPLE_M)), min(int(round((s0 + 1.0) / SAMPLE_M)), len(ds.s) - 1)
            a, b = ds.c[i0], ds.c[i1]
            t = b - a
            ln = np.linalg.norm(t)
            t /= ln
            n = np.array([-t[1], t[0], 0.0])
            n /= np.linalg.norm(n)
            for side in (-1, 1):
                c = 0.5 * (a + b) + side * RAIL_GAUGE_HALF * n + [0, 0, TIE_H + RAIL_H / 2]
                v, f = _box_mesh(c, t, n, np.array([ln / 2 + 0.01, RAIL_HALF, RAIL_H / 2]))
                vs.append(v)
                fs.append(f + nv)
                nv += 8
    if not vs:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return np.concatenate(vs), np.concatenate(fs)


class _Ground:
    """Height of the ray mesh's floor under a point (what a camera sees an artifact stand on)."""

    def __init__(self, V: np.ndarray, F: np.ndarray):
        import trimesh
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        self.ray = RayMeshIntersector(trimesh.Trimesh(V, F, process=False))

    def below(self, p: np.ndarray, up: float = 0.8) -> np.ndarray:
        o = p + [0, 0, up]
        d = np.tile([0.0, 0.0, -1.0], (len(p), 1))
        _, ray, loc = self.ray.intersects_id(o, d, multiple_hits=False, return_locations=True)
        z = p[:, 2].copy()
        z[ray] = loc[:, 2]
        return z


def _place_artifacts(model: FloorModel, plans, rng: np.random.Generator, cfg: MineConfig,
                     ground: _Ground) -> list[dict]:
    out = []
    dist = art._entrance_distance(model.net, [d.length_m for d in model.net.drifts])
    for k, p in enumerate(plans):
        ds = model.samples[p.drift]
        i = min(int(round(p.s / SAMPLE_M)), len(ds.s) - 1)
        c, n, W, H = ds.c[i], ds.n[i], 0.5 * ds.w[i], ds.h[i]
        m = art.artifact_mesh(p.model, np.zeros(3), 0.0)
        ext = m.extents
        depth = {"survivor": 0.25, "survivor_lying": 0.3}.get(p.model, 0.5 * max(ext[0], ext[1]))
        yaw = float(np.arctan2(-p.side * n[1], -p.side * n[0]))  # facing the drift's centre
        if p.model == "survivor_lying":  # lies along the drift, beside the wall
            yaw = float(np.arctan2(ds.t[i, 1], ds.t[i, 0]))
        mode = p.mode
        if mode == "alcove":
            al = model.alcoves[p.extra["alcove"]]
            base = al.centre.copy()
            base[:2] -= al.out[:2] * 0.05
            base[2] = al.floor_z + 0.3
            base[2] = float(ground.below(base[None], up=0.0).max())
        elif mode == "wall":
            zr = float(rng.uniform(1.0, min(1.6, 0.75 * H)))
            vc, hv = 0.4 * H, 0.6 * H
            uw = W * (1 - min(((zr + 0.3 - vc) / hv) ** 4, 0.99)) ** 0.25
            u = p.side * (uw - cfg.rough_m - depth - 0.08)
            base = c + u * n
            base[2] = c[2] + zr
        else:
            u = p.side * (0.9 * W - depth - cfg.rough_m - 0.15)
            base = c + u * n
            lo, hi = m.bounds[0, :2] * 0.9, m.bounds[1, :2] * 0.9  # footprint in the model frame
            corners = np.array([[0, 0], [lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]])
            cy, sy = np.cos(yaw), np.sin(yaw)
            foot = base[None] + np.column_stack([corners @ [cy, sy], corners @ [-sy, cy], np.zeros(5)])
            foot[:, 2] = float(model.height(foot, detail=True).max())
            base[2] = float(ground.below(foot).max())
        mw = art.artifact_mesh(p.model, base, yaw)
        centre = mw.bounds.mean(0)
        out.append({
            "id": k, "type": p.type, "model": p.model, "position": _r(centre), "base": _r(base),
            "yaw": round(yaw, 5),
            "placement": mode, "height_above_floor_m": round(float(base[2] - c[2]), 3),
            "drift": int(p.drift), "s_m": round(float(p.s), 3),
            "path_distance_m": round(float(min(dist[model.net.drifts[p.drift].a] + p.s,
                                               dist[model.net.drifts[p.drift].b] + ds.length - p.s)), 2),
            "target_distance_m": None if p.target_m is None else round(float(p.target_m), 2),
            "past_corner": bool(p.extra.get("past_corner", False)),
            "size_m": _r(ext),
        })
    return out


def _chunks(ds, chunk_m: float, max_turn_deg: float = 12.0) -> list[tuple[int, int]]:
    out, i0 = [], 0
    cos_max = np.cos(np.radians(max_turn_deg))
    for i in range(1, len(ds.s)):
        th = ds.t[i, :2] @ ds.t[i0, :2] / (np.linalg.norm(ds.t[i, :2]) * np.linalg.norm(ds.t[i0, :2]))
        if ds.s[i] - ds.s[i0] > chunk_m or th < cos_max:
            out.append((i0, i - 1 if i - 1 > i0 else i))
            i0 = out[-1][1]
    if i0 < len(ds.s) - 1:
        out.append((i0, len(ds.s) - 1))
    return out


def _collision(model: FloorModel, cfg: MineConfig):
    hfields, boxes, discs = [], [], []
    walls = []
    res = cfg.hfield_res_m
    for k, ds in enumerate(model.samples):
        for (i0, i1) in _chunks(ds, cfg.chunk_m):
            a, b = ds.c[i0], ds.c[i1]
            ch = b[:2] - a[:2]
            ln = float(np.linalg.norm(ch))
            if ln < 1e-6:
                continue
            ex = np.array([ch[0], ch[1], 0.0]) / ln
            ey = np.array([-ex[1], ex[0], 0.0])
            yaw = float(np.arctan2(ex[1], ex[0]))
            wmax = 0.5 * float(ds.w[i0:i1 + 1].max())
            hmax = float(ds.h[i0:i1 + 1].max())
            wmin = 0.5 * float(ds.w[i0:i1 + 1].min())
            rx, ry = ln / 2 + 0.35, wmax + 0.3
            ncol, nrow = int(np.ceil(2 * rx / res)) + 1, int(np.ceil(2 * ry / res)) + 1
            xs, ys = np.linspace(-rx, rx, ncol), np.linspace(-ry, ry, nrow)
            X, Y = np.meshgrid(xs, ys)  # rows along y
            mid = 0.5 * (a + b)
            zline = mid[2] + (b[2] - a[2]) * X / max(ln, 1e-9)
            P = mid + X.ravel()[:, None] * ex + Y.ravel()[:, None] * ey
            P[:, 2] = zline.ravel() + 0.3
            h = model.height(P, detail=True, ties=True).reshape(nrow, ncol)
            z0 = float(h.min())
            hfields.append(HField(f"floor_{k}_{i0}", np.array([mid[0], mid[1], z0]), yaw, (rx, ry),
                                  (h - z0).astype(np.float32), cfg.friction[ds.floor]))
            # wall pieces of at most 2 m; none where another tunnel or junction opens
            npiece = max(1, int(np.ceil(ln / 2.0)))
            for side in (-1, 1):
                for q in range(npiece):
                    x0, x1 = -ln / 2 + q * ln / npiece, -ln / 2 + (q + 1) * ln / npiece
                    xm = 0.5 * (x0 + x1)
                    zc = mid[2] + (b[2] - a[2]) * xm / ln
                    inner = mid + xm * ex + side * (0.97 * wmin + 0.15) * ey
                    probe = np.array([inner + dx * ex for dx in (x0 - xm, 0.0, x1 - xm)])
                    probe[:, 2] = zc + 1.0
                    pos = mid + xm * ex + side * (0.97 * wmin + 0.25) * ey
                    pos[2] = zc + 0.5 * hmax
                    half = np.array([(x1 - x0) / 2 + 0.05, 0.25, 0.5 * hmax + 0.3])
                    walls.append((k, probe, Box(pos, yaw, half, "wall")))
            pos = mid.copy()
            pos[2] = min(a[2], b[2]) + hmax + cfg.rough_m + 0.25
            boxes.append(Box(pos, yaw, np.array([ln / 2 + 0.3, wmax + 0.6, 0.25]), "roof"))
    for k in range(len(model.samples)):
        mine_w = [w for w in walls if w[0] == k]
        if not mine_w:
            continue
        f = model.sdf(np.concatenate([w[1] for w in mine_w]), exclude=k).reshape(len(mine_w), -1)
        boxes.extend(w[2] for w, fv in zip(mine_w, f, strict=True) if not (fv < -0.05).any())
    cw = []
    for chm in model.chambers:
        discs.append(Disc(chm.centre.copy(), chm.radius + 0.3))
        nseg = 24 if chm.node == 1 else 16
        for q in range(nseg):
            th = 2 * np.pi * (q + 0.5) / nseg
            d = np.array([np.cos(th), np.sin(th), 0.0])
            probe = chm.centre + d * (chm.radius + 0.15)
            pos = chm.centre + d * (chm.radius * 0.97 + 0.25) + [0, 0, 0.5 * chm.height]
            half = np.array([chm.radius * np.pi / nseg + 0.1, 0.25, 0.5 * chm.height + 0.3])
            probes = np.array([probe + [0, 0, 1.0], probe + [0, 0, 0.5]])
            cw.append((probes, Box(pos, float(th + np.pi / 2), half, "wall")))
    if cw:
        f = model.sdf(np.concatenate([c[0] for c in cw]), chambers=False).reshape(len(cw), -1)
        boxes.extend(c[1] for c, fv in zip(cw, f, strict=True) if not (fv < -0.05).any())
    for chm in model.chambers:
        # roof over the chamber, like the drifts' roof boxes: two squares at 0 and 45 deg cover its disc;
        # a corner that would reach into another tunnel's free space shrinks to the inscribed square
        z = chm.centre[2] + chm.height + cfg.rough_m
        for yaw in (0.0, np.pi / 4):
            half = chm.radius + 0.3
            c, s = np.cos(yaw), np.sin(yaw)
            corners = chm.centre[:2] + half * np.array([[c - s, s + c], [c + s, s - c], [-c + s, -s - c],
                                                        [-c - s, -s + c]])
            probe = np.column_stack([corners, np.full(4, z)])
            if (model.sdf(probe, chambers=False) < -0.05).any():
                half = chm.radius / np.sqrt(2) + 0.3
            boxes.append(Box(np.array([chm.centre[0], chm.centre[1], z + 0.25]), yaw,
                             np.array([half, half, 0.25]), "roof"))
    return hfields, boxes, discs


def write_npz(path: Path, **arrays: np.ndarray) -> None:
    """Like np.savez_compressed, but byte-identical for identical arrays (fixed zip timestamps)."""
    import io

    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, arr in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, buf.getvalue())


def write_mine(b: Built, out: Path, full_mesh_collision: bool = False) -> Path:
    """Write mine.json, mesh.npz, world.xml and assets into ``out``."""
    out = Path(out)
    # allow_nan=False: a NaN would be written as a token JSON readers refuse; fail before making anything
    meta = json.dumps(b.meta, indent=1, allow_nan=False) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "mine.json").write_text(meta)
    write_npz(out / "mesh.npz", vertices=b.vertices, faces=b.faces, face_material=b.face_material,
              face_instance=b.face_instance)
    visual = {}
    rock = b.face_instance < 0
    for m, name in enumerate(MATERIALS):
        sel = rock & (b.face_material == m)
        if not sel.any():
            continue
        F = b.faces[sel]
        used, inv = np.unique(F, return_inverse=True)
        V = b.vertices[used]
        F2 = inv.reshape(-1, 3)
        visual[name] = textured_mesh(V, F2)
    xml = world_xml(out, list(MATERIALS), visual, b.hfields, b.boxes, b.discs, b.meta["artifacts"],
                    b.meta["config"]["friction"], full_mesh_collision)
    name = "world_naive.xml" if full_mesh_collision else "world.xml"
    (out / name).write_text(xml)
    return out / name


@dataclass
class Mine:
    """A generated mine read back from its directory."""

    path: Path
    meta: dict
    vertices: np.ndarray
    faces: np.ndarray
    face_material: np.ndarray
    face_instance: np.ndarray

    @property
    def world_xml(self) -> Path:
        return self.path / "world.xml"

    @property
    def materials(self) -> list[str]:
        return list(self.meta["materials"])

    @functools.cached_property
    def rock_scene(self):
        """The rock surface as a ray-cast scene (line of sight, for scoring against ground truth)."""
        from minequad.sensors.raycast import MeshScene

        return MeshScene(self.vertices, self.faces)

    def graph(self) -> nx.Graph:
        """Topology: nodes with ``position``, edges with ``length``, ``floor``, ``polyline``, ``index``."""
        g = nx.Graph()
        for n in self.meta["nodes"]:
            g.add_node(n["id"], position=np.array(n["position"]), role=n.get("role"))
        for e in self.meta["edges"]:
            g.add_edge(e["from"], e["to"], index=e["id"], length=e["length_m"], floor=e["floor"],
                       width=e["width_m"], height=e["height_m"], polyline=np.array(e["polyline"]))
        return g


def load_mine(path: Path | str) -> Mine:
    """Read a mine directory written by ``minequad mine generate``."""
    path = Path(path)
    try:
        meta = json.loads((path / "mine.json").read_text())
    except OSError as e:
        raise UserError(f"{path / 'mine.json'}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise UserError(f"{path / 'mine.json'}: not UTF-8 text") from None
    except json.JSONDecodeError as e:
        raise UserError(f"{path / 'mine.json'}:{e.lineno}: invalid JSON: {e.msg}") from None
    try:
        with np.load(path / "mesh.npz") as z:
            arrays = {k: z[k] for k in ("vertices", "faces", "face_material", "face_instance")}
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        # a truncated or damaged file: BadZipFile or EOFError (empty) or zlib.error (bad deflate data)
        raise UserError(f"{path / 'mesh.npz'}: cannot read: {e}") from None
    return Mine(path, meta, **arrays)
