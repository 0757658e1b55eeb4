"""``minequad mine check``: is a mine directory sound? Every problem is one line."""

from __future__ import annotations

from pathlib import Path

import networkx as nx
import numpy as np
import pydantic
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector

from minequad.worlds.mine import Mine, load_mine
from minequad.worlds.network import Drift, crossings
from minequad.worlds.topology import ArtifactType, Point


class _Edge(pydantic.BaseModel):
    """What the check reads of a ``mine.json`` drift (other keys are not its business)."""

    id: int
    from_: int = pydantic.Field(alias="from")
    to: int
    length_m: pydantic.FiniteFloat
    width_m: pydantic.FiniteFloat
    polyline: list[Point] = pydantic.Field(min_length=2)


class _Artifact(pydantic.BaseModel):
    id: int
    type: ArtifactType
    position: Point


class _Start(pydantic.BaseModel):
    position: Point


class _Meta(pydantic.BaseModel):
    edges: list[_Edge] = pydantic.Field(min_length=1)
    artifacts: list[_Artifact] = []
    start: _Start


def meta_problems(path: Path, meta: object, most: int = 10) -> list[str]:
    """One line per field of ``mine.json`` the check cannot use (missing, wrong type, unknown artifact)."""
    try:
        _Meta.model_validate(meta)
    except pydantic.ValidationError as e:
        out = []
        for err in e.errors()[:most]:
            loc = tuple(err["loc"])
            while len(loc) > 2 and isinstance(loc[-1], int):  # the field, not pydantic's index into it
                loc = loc[:-1]
            msg = err["msg"].removeprefix("Value error, ")
            if loc and loc[-1] in ("position", "polyline"):
                msg = f"expected [x, y, z] in metres ({msg})"
            out.append(f"{path}: {'.'.join(str(p) for p in loc) or '(top level)'}: {msg}")
        if e.error_count() > most:
            out.append(f"{path}: {e.error_count() - most} more fields like these")
        return out
    return []


def sphere_dirs(n: int = 48) -> np.ndarray:
    """Fibonacci-sphere directions."""
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    th = np.pi * (1 + 5 ** 0.5) * k
    return np.column_stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)])


class Rays:
    """Embree ray casts against the rock (artifacts excluded); normals point into the free space."""

    def __init__(self, mine: Mine):
        rock = mine.face_instance < 0
        self.mesh = trimesh.Trimesh(mine.vertices.astype(np.float64), mine.faces[rock], process=False)
        self.normals = self.mesh.face_normals
        self.ray = RayMeshIntersector(self.mesh)

    def first(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(face index or -1, distance or inf) of the first hit per ray."""
        tri, ray, loc = self.ray.intersects_id(o, d, multiple_hits=False, return_locations=True)
        face = np.full(len(o), -1)
        dist = np.full(len(o), np.inf)
        face[ray] = tri
        dist[ray] = np.linalg.norm(loc - o[ray], axis=1)
        return face, dist

    def inside_free(self, p: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Fraction of rays from each point that leave through a surface facing it (free space = 1)."""
        o = np.repeat(p, len(dirs), axis=0)
        d = np.tile(dirs, (len(p), 1))
        face, _ = self.first(o + 1e-4 * d, d)
        good = (face >= 0) & (np.einsum("ij,ij->i", self.normals[np.maximum(face, 0)], d) < 0)
        return good.reshape(len(p), len(dirs)).mean(1)


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    u, cnt = np.unique(e, axis=0, return_counts=True)
    return u[cnt != 2]


def check_mine(path: Path | str, spacing_m: float = 8.0) -> list[str]:
    path = Path(path)
    problems: list[str] = []
    mine = load_mine(path)
    meta = mine.meta
    if bad := meta_problems(path / "mine.json", meta):
        return bad
    V, F = mine.vertices, mine.faces
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or not len(F):
        return [f"{path / 'mesh.npz'}: vertices and faces must be non-empty N x 3 arrays"]
    if F.min() < 0 or F.max() >= len(V):
        return [f"{path / 'mesh.npz'}: faces index vertices that do not exist"]
    if not (len(mine.face_material) == len(F) == len(mine.face_instance)):
        return [f"{path / 'mesh.npz'}: face_material/face_instance lengths differ from faces"]
    rock = mine.face_instance < 0
    # 1. a closed surface: every rock edge shared by exactly two triangles
    be = boundary_edges(F[rock])
    if len(be):
        at = V[be[:, 0]]
        problems.append(f"rock surface has {len(be)} open edges (a hole in the tunnel wall) near "
                        f"({at[0, 0]:.1f}, {at[0, 1]:.1f}, {at[0, 2]:.1f})")
    rays = Rays(mine)
    dirs = sphere_dirs(48)
    # 2. no ray from inside the drifts escapes to the outside
    origins, owner = [], []
    for e in meta["edges"]:
        pl = np.array(e["polyline"])
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pl, axis=0), axis=1))])
        for t in np.arange(0.5 * spacing_m, s[-1], spacing_m):
            origins.append([np.interp(t, s, pl[:, k]) for k in range(3)])
            owner.append(e["id"])
    O = np.array(origins) + [0, 0, 1.0]
    o = np.repeat(O, len(dirs), axis=0)
    d = np.tile(dirs, (len(O), 1))
    face, _ = rays.first(o, d)
    leak = np.flatnonzero(face < 0)
    if len(leak):
        k = leak[0]
        problems.append(f"{len(leak)} rays escape the mine (no rock hit), e.g. from "
                        f"({o[k, 0]:.1f}, {o[k, 1]:.1f}, {o[k, 2]:.1f}) in drift {owner[k // len(dirs)]} "
                        "towards "
                        f"({d[k, 0]:.2f}, {d[k, 1]:.2f}, {d[k, 2]:.2f})")
    back = (face >= 0) & (np.einsum("ij,ij->i", rays.normals[np.maximum(face, 0)], d) > 0)
    frac_back = back.reshape(len(O), len(dirs)).mean(1)
    for k in np.flatnonzero(frac_back > 0.5)[:5]:
        problems.append(f"drift {owner[k]} centreline point ({O[k, 0]:.1f}, {O[k, 1]:.1f}, {O[k, 2]:.1f}) "
                        f"is inside rock")
    # 3. drifts meet only at their nodes
    drifts = [Drift(e["from"], e["to"], e.get("listed_length_m", e["length_m"]), np.array(e["polyline"]),
                    width_knots=np.array([e.get("width_range_m", [e["width_m"]] * 2)[1]]))
              for e in meta["edges"]]
    for i, j in crossings(drifts):
        problems.append(f"drifts {i} ({drifts[i].a}-{drifts[i].b}) and {j} ({drifts[j].a}-{drifts[j].b}) "
                        "cross away from their nodes")
    # 4. artifacts inside a drift and reachable from the entrance
    g = nx.Graph()
    for e in meta["edges"]:
        g.add_edge(e["from"], e["to"])
    reach = nx.node_connected_component(g, 2) if 2 in g else set()
    cl, cl_edge = [], []
    for e in meta["edges"]:
        pl = np.array(e["polyline"])
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(pl, axis=0), axis=1))])
        for t in np.arange(0, s[-1], 1.0):
            cl.append([np.interp(t, s, pl[:, k]) for k in range(3)])
            cl_edge.append(e)
    C = np.array(cl) + [0, 0, 1.0]
    arts = meta.get("artifacts", [])
    if arts:
        P = np.array([a["position"] for a in arts], float)
        free = rays.inside_free(P, dirs)
        for a, f, p in zip(arts, free, P, strict=True):
            where = f"artifact {a['id']} ({a['type']}) at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f})"
            if f < 0.75:
                problems.append(f"{where} is inside rock, not in a drift ({100 * (1 - f):.0f} % of rays "
                                f"from it hit rock from behind)")
                continue
            near = np.argsort(np.linalg.norm(C - p, axis=1))[:8]
            seg = C[near] - p
            ln = np.linalg.norm(seg, axis=1)
            fc, dist = rays.first(np.repeat(p[None], len(near), 0), seg / ln[:, None])
            ok = dist >= ln - 1e-3
            if not ok.any():
                problems.append(f"{where} cannot be seen or reached from any drift centreline "
                                "(rock in between)")
                continue
            e = cl_edge[near[int(np.argmax(ok))]]
            if e["from"] not in reach:
                problems.append(f"{where} lies in drift {e['id']} which is not connected to the entrance")
    # 5. the start is in the staging area's free space
    st = np.array(meta["start"]["position"], float) + [0, 0, 0.5]
    if rays.inside_free(st[None], dirs)[0] < 0.75:
        problems.append(f"start position ({st[0]:.1f}, {st[1]:.1f}, {st[2]:.1f}) is not in free space")
    # 6. the MuJoCo world compiles, with one body per artifact
    import mujoco

    try:
        model = mujoco.MjModel.from_xml_path(str(mine.world_xml))
    except Exception as e:  # MuJoCo reports compile errors as ValueError
        problems.append(f"{mine.world_xml}: does not compile: {str(e).splitlines()[0]}")
    else:
        for a in arts:
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"artifact_{a['id']}") < 0:
                problems.append(f"{mine.world_xml}: body artifact_{a['id']} missing")
    return problems
