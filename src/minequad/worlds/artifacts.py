"""The five SubT artifact types as primitive models, and where DARPA would have put them.

Each model is a list of primitives in the artifact's frame (x forward, z up,
origin on the ground); the same list becomes MuJoCo geoms and ray-mesh triangles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import trimesh

from minequad.errors import UserError
from minequad.worlds.topology import ARTIFACT_TYPES

RED, BLACK, ORANGE = (0.78, 0.05, 0.04, 1), (0.05, 0.05, 0.05, 1), (0.95, 0.4, 0.05, 1)
GREY, YELLOW, HIVIS = (0.2, 0.2, 0.22, 1), (0.95, 0.75, 0.05, 1), (0.8, 1.0, 0.1, 1)
NAVY, SKIN = (0.1, 0.12, 0.3, 1), (0.85, 0.65, 0.5, 1)


@dataclass
class Prim:
    kind: str  # box | cylinder | capsule | sphere (MuJoCo sizes: half sizes, radius + half length)
    size: tuple[float, ...]
    pos: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)  # xyz, radians


H = np.pi / 2
MODELS: dict[str, list[Prim]] = {
    "fire_extinguisher": [
        Prim("cylinder", (0.085, 0.23), (0, 0, 0.23), RED),
        Prim("sphere", (0.085,), (0, 0, 0.46), RED),
        Prim("cylinder", (0.022, 0.045), (0, 0, 0.57), BLACK),
        Prim("box", (0.07, 0.015, 0.008), (0.03, 0, 0.62), BLACK),
        Prim("capsule", (0.012, 0.16), (0.1, 0, 0.4), BLACK, (0, 0.15, 0)),
    ],
    "backpack": [
        Prim("box", (0.1, 0.175, 0.25), (0, 0, 0.25), ORANGE),
        Prim("box", (0.045, 0.14, 0.12), (0.14, 0, 0.17), GREY),
        Prim("box", (0.012, 0.025, 0.21), (-0.11, 0.08, 0.27), BLACK),
        Prim("box", (0.012, 0.025, 0.21), (-0.11, -0.08, 0.27), BLACK),
        Prim("capsule", (0.015, 0.05), (0, 0, 0.52), BLACK, (H, 0, 0)),
    ],
    "drill": [
        Prim("box", (0.105, 0.035, 0.045), (0, 0, 0.195), YELLOW),
        Prim("cylinder", (0.02, 0.03), (0.135, 0, 0.195), BLACK, (0, H, 0)),
        Prim("box", (0.03, 0.028, 0.065), (-0.03, 0, 0.1), BLACK),
        Prim("box", (0.065, 0.042, 0.03), (-0.02, 0, 0.03), YELLOW),
    ],
    "cell_phone": [
        Prim("box", (0.075, 0.036, 0.005), (0, 0, 0.005), BLACK),
        Prim("box", (0.068, 0.031, 0.0008), (0, 0, 0.0105), (0.15, 0.3, 0.6, 1)),
    ],
    "survivor": [  # a sitting mannequin in a hi-vis vest; about 1.7 m standing height
        Prim("box", (0.12, 0.19, 0.28), (-0.05, 0, 0.58), HIVIS),
        Prim("box", (0.13, 0.17, 0.09), (0.0, 0, 0.17), NAVY),
        Prim("sphere", (0.105,), (-0.05, 0, 0.98), SKIN),
        Prim("sphere", (0.115,), (-0.05, 0, 1.03), YELLOW),
        Prim("capsule", (0.075, 0.38), (0.42, 0.1, 0.09), NAVY, (0, H, 0)),
        Prim("capsule", (0.075, 0.38), (0.42, -0.1, 0.09), NAVY, (0, H, 0)),
        Prim("capsule", (0.05, 0.24), (0.05, 0.26, 0.55), HIVIS, (0, 0.5, 0)),
        Prim("capsule", (0.05, 0.24), (0.05, -0.26, 0.55), HIVIS, (0, 0.5, 0)),
    ],
    "survivor_lying": [  # the same mannequin on its back, head towards +x; about 1.8 m long
        Prim("box", (0.28, 0.19, 0.12), (0.0, 0, 0.12), HIVIS),
        Prim("box", (0.1, 0.17, 0.1), (-0.36, 0, 0.1), NAVY),
        Prim("sphere", (0.105,), (0.4, 0, 0.11), SKIN),
        Prim("sphere", (0.115,), (0.46, 0, 0.12), YELLOW),
        Prim("capsule", (0.075, 0.38), (-0.85, 0.1, 0.075), NAVY, (0, H, 0)),
        Prim("capsule", (0.075, 0.38), (-0.85, -0.1, 0.075), NAVY, (0, H, 0)),
        Prim("capsule", (0.05, 0.24), (0.0, 0.27, 0.06), HIVIS, (0, H, 0)),
        Prim("capsule", (0.05, 0.24), (0.0, -0.27, 0.06), HIVIS, (0, H, 0)),
    ],
}
# artifact type -> the models it may be shown as
VARIANTS: dict[str, tuple[str, ...]] = {t: (t,) for t in ARTIFACT_TYPES}
VARIANTS["survivor"] = ("survivor", "survivor_lying")

# how each type is displayed in the course: (placement, weight)
PLACEMENTS: dict[str, list[tuple[str, float]]] = {
    "fire_extinguisher": [("wall", 0.5), ("floor", 0.3), ("alcove", 0.2)],
    "backpack": [("floor", 0.5), ("alcove", 0.3), ("wall", 0.2)],
    "drill": [("alcove", 0.5), ("floor", 0.5)],
    "cell_phone": [("alcove", 0.5), ("floor", 0.5)],
    "survivor": [("floor", 1.0)],
}


def _rot(euler) -> np.ndarray:
    return trimesh.transformations.euler_matrix(*euler, axes="sxyz")


def prim_mesh(p: Prim) -> trimesh.Trimesh:
    if p.kind == "box":
        m = trimesh.creation.box(extents=2 * np.array(p.size))
    elif p.kind == "cylinder":
        m = trimesh.creation.cylinder(radius=p.size[0], height=2 * p.size[1], sections=16)
    elif p.kind == "capsule":
        m = trimesh.creation.capsule(height=2 * p.size[1], radius=p.size[0], count=[8, 8])
    elif p.kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=1, radius=p.size[0])
    else:
        raise ValueError(p.kind)
    T = _rot(p.euler)
    T[:3, 3] = p.pos
    m.apply_transform(T)
    return m


def artifact_mesh(kind: str, pos: np.ndarray, yaw: float) -> trimesh.Trimesh:
    """The surface of model ``kind`` (a key of MODELS) in the world frame."""
    parts = [prim_mesh(p) for p in MODELS[kind]]
    m = trimesh.util.concatenate(parts)
    T = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
    T[:3, 3] = pos
    m.apply_transform(T)
    return m


@dataclass
class Placement:
    type: str
    drift: int
    s: float
    side: int  # +1 left wall, -1 right wall
    mode: str  # floor | wall | alcove
    ledge: float = 0.0
    target_m: float | None = None
    model: str = ""
    extra: dict = field(default_factory=dict)


def _entrance_distance(net, lengths: list[float]) -> dict[int, float]:
    g = nx.Graph()
    for i, d in enumerate(net.drifts):
        g.add_edge(d.a, d.b, w=lengths[i])
    return nx.single_source_dijkstra_path_length(g, 2, weight="w")


def plan_artifacts(net, rng: np.random.Generator, types: list[str], targets: list[float] | None,
                   min_gap_m: float = 8.0) -> list[Placement]:
    """Choose drift, arc position, side and display for each artifact.

    ``targets`` are wanted path distances from the entrance (mapped from a
    DARPA course); without them the artifacts spread over the whole network.
    About a fifth go just past a junction, out of sight until the robot turns.
    """
    lengths = [d.length_m for d in net.drifts]
    dist = _entrance_distance(net, lengths)
    deg = dict(net.graph().degree())
    cand = []  # (drift, s, path distance, past_corner)
    for i, d in enumerate(net.drifts):
        if 1 in (d.a, d.b) or lengths[i] < 9.0:
            continue
        for s in np.arange(4.0, lengths[i] - 4.0, 2.0):
            pd = min(dist[d.a] + s, dist[d.b] + lengths[i] - s)
            corner = (s < 10 and deg[d.a] >= 3) or (lengths[i] - s < 10 and deg[d.b] >= 3)
            cand.append((i, float(s), float(pd), corner))
    if not cand:
        raise UserError("no drift is long enough for artifacts: one of at least 9 m, not ending in the "
                        "staging area (node 1), is needed (or ask for none: no --artifacts, "
                        "--set n_artifacts=0)")
    C = np.array([(c[0], c[1], c[2], c[3]) for c in cand])
    if targets is None:
        far = C[:, 2].max()
        targets = list(np.sort(rng.uniform(15.0, far, len(types))))
        order = list(rng.permutation(len(types)))
        types = [types[k] for k in order]
    chosen: list[Placement] = []
    pos_of = {}
    for k, (kind, tgt) in enumerate(zip(types, targets, strict=True)):
        want_corner = rng.random() < 0.25
        score = np.abs(C[:, 2] - tgt) + np.where(C[:, 3] == want_corner, 0.0, 6.0) + rng.uniform(0, 3, len(C))
        for j in np.argsort(score, kind="stable"):
            i, s = int(C[j, 0]), float(C[j, 1])
            p = _point(net, i, s)
            if all(np.linalg.norm(p - q) >= min_gap_m for q in pos_of.values()):
                break
        modes, w = zip(*PLACEMENTS[kind], strict=True)
        mode = str(rng.choice(modes, p=np.array(w) / sum(w)))
        ledge = float(rng.choice([0.0, 0.6, 1.1])) if mode == "alcove" else 0.0
        model = str(rng.choice(VARIANTS[kind]))
        chosen.append(Placement(kind, i, s, int(rng.choice([-1, 1])), mode, ledge, target_m=float(tgt),
                                model=model, extra={"past_corner": bool(C[j, 3])}))
        pos_of[k] = p
    return chosen


def _point(net, i: int, s: float) -> np.ndarray:
    poly = net.drifts[i].polyline
    seg = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    return np.array([np.interp(s, seg, poly[:, k]) for k in range(3)])


def default_types(n: int, rng: np.random.Generator) -> list[str]:
    """n artifacts covering all five types as evenly as possible."""
    base = [ARTIFACT_TYPES[k % len(ARTIFACT_TYPES)] for k in range(n)]
    return [base[k] for k in rng.permutation(n)]
