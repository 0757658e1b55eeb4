"""Ray casting shared by the LiDAR, the ToF cameras and every range-like sensor.

The static mine (rock surfaces and artifacts, ``mesh.npz``) goes into one Embree
scene built once; the moving bodies (other robots' visual geoms, group 2) go
into a small Embree scene rebuilt from their MuJoCo poses whenever the world
has moved, and the nearer hit wins. ``mujoco.mj_multiRay`` gives the same
ranges (it is the reference in the tests and the benchmark) but is far slower
on mine-sized meshes and casts from a single origin per call.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

ROBOT_GEOM_GROUP = 2


@dataclass
class RayHits:
    """Nearest hit per ray. ``distance`` is inf for no hit (or past ``max_range``)."""

    distance: np.ndarray  # (N,) float64 metres along the unit direction
    material: np.ndarray  # (N,) int16 index into RayCaster.materials, -1 = no hit
    instance: np.ndarray  # (N,) int32 artifact index, -1 = rock, robot or no hit
    cos_incidence: np.ndarray  # (N,) |cos| of the angle between ray and surface normal
    robot: np.ndarray  # (N,) int16 index into RayCaster.robot_names, -1 = not a robot

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.distance)


class MeshScene:
    """Embree scene over static triangles (vertices (V,3), faces (F,3))."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        faces = np.ascontiguousarray(faces, dtype=np.int32)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"MeshScene: need vertices (V,3) and faces (F,3), got {vertices.shape}, "
                             f"{faces.shape}")
        if len(faces) == 0:
            raise ValueError("MeshScene: empty mesh")
        self._scene = rtcore_scene.EmbreeScene()
        self._mesh = TriangleMesh(self._scene, vertices, faces)  # keep a reference: the scene borrows it
        tri = vertices[faces].astype(np.float64)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.face_normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        self.n_faces = len(faces)

    def cast(self, origins: np.ndarray, directions: np.ndarray,
             max_range: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """Distance (inf = miss) and face id (-1 = miss) per ray; ``directions`` must be unit."""
        o = np.ascontiguousarray(origins, dtype=np.float32).reshape(-1, 3)
        d = np.ascontiguousarray(directions, dtype=np.float32).reshape(-1, 3)
        if len(o) != len(d):
            o = np.ascontiguousarray(np.broadcast_to(o, d.shape))
        if len(d) == 0:
            return np.zeros(0), np.zeros(0, np.int32)
        tfar = None
        if np.isfinite(max_range):
            tfar = np.full(len(d), max_range, np.float32)
        res = self._scene.run(o, d, dists=tfar, output=1)
        prim = res["primID"]
        dist = res["tfar"].astype(np.float64)
        dist[prim < 0] = np.inf
        return dist, prim


def geom_triangles(model: mujoco.MjModel, g: int, sections: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of geom ``g`` in its own frame (primitives tessellated, meshes as compiled)."""
    import trimesh

    G = mujoco.mjtGeom
    t, size = int(model.geom_type[g]), model.geom_size[g]
    if t == G.mjGEOM_BOX:
        m = trimesh.creation.box(2 * size)
    elif t == G.mjGEOM_SPHERE:
        m = trimesh.creation.icosphere(2, radius=size[0])
    elif t == G.mjGEOM_ELLIPSOID:
        m = trimesh.creation.icosphere(2, radius=1.0)
        m.vertices *= size
    elif t == G.mjGEOM_CYLINDER:
        m = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=sections)
    elif t == G.mjGEOM_CAPSULE:
        m = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[sections, sections // 2])
    elif t == G.mjGEOM_MESH:
        mid = model.geom_dataid[g]
        va, vn = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        fa, fn = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        return model.mesh_vert[va:va + vn].astype(float), model.mesh_face[fa:fa + fn].astype(np.int32)
    else:
        raise ValueError(f"geom {model.geom(g).name!r}: type {t} has no triangles")
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int32)


FEW_RAYS = 256  # up to this many rays near a robot are intersected directly, without an Embree build


class BodyCaster:
    """Rays against the robots' visual geoms (geom group 2) where they are now: the moving bodies.

    Each robot's geoms are tessellated once in their own frames; a cast moves them to the live
    MuJoCo poses and builds a small Embree scene of the other robots (a few thousand triangles,
    ~1 ms), so a LiDAR scan costs one extra Embree pass instead of thousands of mj_multiRay calls.
    Primitive curved surfaces are tessellated finely enough to stay within ~1 mm of MuJoCo's rays.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, robot_names: list[str]) -> None:
        self.model, self.data = model, data
        self.robot_names = list(robot_names)
        body_names = [model.body(i).name for i in range(model.nbody)]
        geom_robot = np.full(model.ngeom, -1, np.int16)
        for g in range(model.ngeom):
            if model.geom_group[g] != ROBOT_GEOM_GROUP:
                continue
            name = body_names[model.geom_bodyid[g]]
            for k, r in enumerate(self.robot_names):
                if name.startswith(r + "/"):
                    geom_robot[g] = k
        self.geom_robot = geom_robot
        # Per robot: concatenated local vertices, faces, and which geom each vertex / face belongs to.
        self._local: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        for k in range(len(self.robot_names)):
            verts, faces, vgeom, fgeom, n = [], [], [], [], 0
            for g in np.flatnonzero(geom_robot == k):
                v, f = geom_triangles(model, int(g))
                verts.append(v)
                faces.append(f + n)
                vgeom.append(np.full(len(v), g))
                fgeom.append(np.full(len(f), g))
                n += len(v)
            if verts:
                self._local.append((np.concatenate(verts), np.concatenate(faces), np.concatenate(vgeom),
                                    np.concatenate(fgeom)))
            else:
                self._local.append((np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros(0, int),
                                    np.zeros(0, int)))
        # per robot: its geoms and each geom's reach from its own origin, for a bounding sphere
        self._geoms = [np.flatnonzero(geom_robot == k) for k in range(len(self.robot_names))]
        self._reach = np.zeros(model.ngeom)
        for v, _, vg, _ in self._local:
            if len(v):
                np.maximum.at(self._reach, vg, np.linalg.norm(v, axis=1))
        # each geom's triangles in its own frame, for the few-ray path
        self._tris: dict[int, np.ndarray] = {}
        for v, f, _, fg in self._local:
            for g in np.unique(fg):
                self._tris[int(g)] = v[f[fg == g]]  # (T, 3, 3)
        self._cache: dict[tuple[int, ...], tuple[bytes, MeshScene | None, np.ndarray]] = {}

    def _sphere(self, k: int) -> tuple[np.ndarray, float]:
        """A sphere holding every triangle of robot ``k`` where it is now."""
        g = self._geoms[k]
        pos = self.data.geom_xpos[g]
        c = pos.mean(axis=0)
        return c, float(np.max(np.linalg.norm(pos - c, axis=1) + self._reach[g]))

    def _candidates(self, origins: np.ndarray, directions: np.ndarray, limit: np.ndarray,
                    exclude_robot: int) -> tuple[list[int], np.ndarray]:
        """Robots some ray can reach before ``limit``, and which rays: a ray that passes no robot's
        bounding sphere cannot hit it, so most scans skip the body scene entirely."""
        robots, near = [], np.zeros(len(directions), bool)
        for k in range(len(self.robot_names)):
            if k == exclude_robot or len(self._local[k][1]) == 0:
                continue
            c, r = self._sphere(k)
            oc = c - origins
            t = np.clip(np.einsum("ij,ij->i", oc, directions), 0.0, limit)
            gap = oc - t[:, None] * directions
            reach = np.einsum("ij,ij->i", gap, gap) <= r * r
            if reach.any():
                robots.append(k)
                near |= reach
        return robots, near

    def _scene(self, robots: list[int]) -> tuple[MeshScene | None, np.ndarray]:
        """Embree scene of ``robots`` at their current poses, and face -> geom."""
        mine = np.concatenate([self._geoms[k] for k in robots])
        key = self.data.geom_xpos[mine].tobytes() + self.data.geom_xmat[mine].tobytes()
        hit = self._cache.get(tuple(robots))
        if hit is not None and hit[0] == key:
            return hit[1], hit[2]
        verts, faces, fgeom, n = [], [], [], 0
        for k in robots:
            v, f, vg, fg = self._local[k]
            rot = self.data.geom_xmat[vg].reshape(-1, 3, 3)
            verts.append(np.einsum("nij,nj->ni", rot, v) + self.data.geom_xpos[vg])
            faces.append(f + n)
            fgeom.append(fg)
            n += len(v)
        scene, fg_all = MeshScene(np.concatenate(verts), np.concatenate(faces)), np.concatenate(fgeom)
        self._cache[tuple(robots)] = (key, scene, fg_all)
        return scene, fg_all

    def _direct(self, robots: list[int], origins: np.ndarray, directions: np.ndarray,
                limit: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit of a few rays on the triangles of the geoms whose bounding spheres they pass
        (Moller-Trumbore, both faces, float64): cheaper than building an Embree scene for them."""
        n = len(directions)
        dist, geom, cos_inc = np.full(n, np.inf), np.full(n, -1), np.zeros(n)
        g = np.concatenate([self._geoms[k] for k in robots])
        oc = self.data.geom_xpos[g][None] - origins[:, None]
        t = np.clip(np.einsum("rgj,rj->rg", oc, directions), 0.0, limit[:, None])
        gap = oc - t[..., None] * directions[:, None]
        passes = np.einsum("rgj,rgj->rg", gap, gap) <= self._reach[g][None] ** 2
        for j in np.flatnonzero(passes.any(axis=0)):
            gj = int(g[j])
            rays = np.flatnonzero(passes[:, j])
            R = self.data.geom_xmat[gj].reshape(3, 3)
            tri = self._tris[gj] @ R.T + self.data.geom_xpos[gj]  # (T, 3, 3) world
            v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
            d, o = directions[rays][:, None], origins[rays][:, None]
            p = np.cross(d, e2[None])
            det = np.einsum("tj,rtj->rt", e1, p)
            ok = np.abs(det) > 1e-12
            inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
            sv = o - v0[None]
            u = np.einsum("rtj,rtj->rt", sv, p) * inv
            q = np.cross(sv, e1[None])
            v = np.einsum("rtj,rtj->rt", np.broadcast_to(d, q.shape), q) * inv
            tt = np.einsum("tj,rtj->rt", e2, q) * inv
            ok &= (u >= 0) & (v >= 0) & (u + v <= 1) & (tt > 0) & (tt <= limit[rays][:, None])
            tt = np.where(ok, tt, np.inf)
            k = np.argmin(tt, axis=1)
            best = tt[np.arange(len(rays)), k]
            closer = best < dist[rays]
            r = rays[closer]
            dist[r], geom[r] = best[closer], gj
            nrm = np.cross(e1[k[closer]], e2[k[closer]])
            nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
            cos_inc[r] = np.abs(np.einsum("ij,ij->i", nrm, directions[r]))
        robot = np.where(geom >= 0, self.geom_robot[np.maximum(geom, 0)], -1).astype(np.int16)
        return dist, robot, cos_inc

    def cast(self, origins: np.ndarray, directions: np.ndarray, max_range: float | np.ndarray,
             exclude_robot: int = -1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance (inf = miss), robot index (-1) and |cos incidence| per ray, ignoring
        robot ``exclude_robot`` (the one carrying the sensor). ``max_range`` may be per ray (e.g.
        the static scene's hit distance: a body behind the rock cannot be seen)."""
        n = len(directions)
        origins = np.broadcast_to(np.asarray(origins, np.float64), directions.shape)
        limit = np.broadcast_to(np.asarray(max_range, np.float64), (n,))
        dist, robot, cos_inc = np.full(n, np.inf), np.full(n, -1, np.int16), np.zeros(n)
        robots, near = self._candidates(origins, directions, np.minimum(limit, 1e9), exclude_robot)
        if not robots:
            return dist, robot, cos_inc
        idx = np.flatnonzero(near)
        if len(idx) <= FEW_RAYS:
            dist[idx], robot[idx], cos_inc[idx] = self._direct(robots, origins[idx], directions[idx],
                                                               np.minimum(limit[idx], 1e9))
            return dist, robot, cos_inc
        scene, fgeom = self._scene(robots)
        d, face = scene.cast(origins[idx], directions[idx], float(np.max(limit[idx])))
        hit = face >= 0
        dist[idx] = d
        robot[idx[hit]] = self.geom_robot[fgeom[face[hit]]]
        cos_inc[idx[hit]] = np.abs(np.einsum("ij,ij->i", scene.face_normals[face[hit]], directions[idx[hit]]))
        return dist, robot, cos_inc


class RayCaster:
    """Static mine (Embree) + moving robots (MuJoCo), nearest hit wins.

    ``materials`` is the mine's material list with ``"robot"`` appended, so a
    hit's material indexes one table for reflectivity or temperature lookups.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, face_material: np.ndarray,
                 face_instance: np.ndarray, materials: list[str], bodies: BodyCaster | None = None) -> None:
        self.mesh = MeshScene(vertices, faces)
        self.vertices = np.asarray(vertices, np.float32)
        self.faces = np.asarray(faces, np.int32)
        self.face_material = np.asarray(face_material, np.int16)
        self.face_instance = np.asarray(face_instance, np.int32)
        if len(self.face_material) != self.mesh.n_faces or len(self.face_instance) != self.mesh.n_faces:
            raise ValueError("RayCaster: face_material and face_instance need one entry per face")
        self.materials = [*materials, "robot"]
        self.robot_material = len(self.materials) - 1
        self.bodies = bodies

    @property
    def robot_names(self) -> list[str]:
        return self.bodies.robot_names if self.bodies is not None else []

    def cast(self, origins: np.ndarray, directions: np.ndarray, max_range: float = 1e3,
             exclude_robot: int = -1) -> RayHits:
        """Cast unit ``directions`` (N,3) from ``origins`` (N,3) or (3,)."""
        directions = np.asarray(directions, np.float64).reshape(-1, 3)
        origins = np.asarray(origins, np.float64)
        if origins.ndim == 1:
            origins = np.broadcast_to(origins, directions.shape)
        dist, face = self.mesh.cast(origins, directions, max_range)
        hit = face >= 0
        f = np.maximum(face, 0)  # gathers over every ray, then masked: cheaper than boolean indexing
        material = np.where(hit, self.face_material[f], np.int16(-1))
        instance = np.where(hit, self.face_instance[f], np.int32(-1))
        cos_inc = np.abs(np.einsum("ij,ij->i", self.mesh.face_normals[f], directions))
        cos_inc[~hit] = 0.0
        robot = np.full(len(dist), -1, np.int16)
        if self.bodies is not None:
            bd, br, bc = self.bodies.cast(origins, directions, np.minimum(dist, max_range), exclude_robot)
            nearer = bd < dist
            if nearer.any():
                dist[nearer] = bd[nearer]
                material[nearer] = self.robot_material
                instance[nearer] = -1
                robot[nearer] = br[nearer]
                cos_inc[nearer] = bc[nearer]
        return RayHits(dist, material, instance, cos_inc, robot)


def mesh_model(vertices: np.ndarray, faces: np.ndarray) -> mujoco.MjModel:
    """A MuJoCo model holding one static mesh geom: the mj_multiRay reference for Embree."""
    spec = mujoco.MjSpec()
    mesh = spec.add_mesh()
    mesh.name = "mine"
    mesh.uservert = np.asarray(vertices, np.float64).ravel().tolist()
    mesh.userface = np.asarray(faces, np.int32).ravel().tolist()
    geom = spec.worldbody.add_geom()
    geom.type = mujoco.mjtGeom.mjGEOM_MESH
    geom.meshname = "mine"
    geom.contype = geom.conaffinity = 0
    return spec.compile()


def mj_multiray_cast(model: mujoco.MjModel, data: mujoco.MjData, origin: np.ndarray, directions: np.ndarray,
                     max_range: float = 1e3) -> np.ndarray:
    """Distances (inf = miss) from one origin with mj_multiRay over every geom."""
    vec = np.ascontiguousarray(directions, np.float64).reshape(-1, 3)
    gid = np.zeros(len(vec), np.int32)
    dist = np.zeros(len(vec))
    mujoco.mj_multiRay(model, data, np.ascontiguousarray(origin, np.float64), vec.ravel(), None, 1, -1,
                       gid, dist, None, len(vec), max_range)
    dist[gid < 0] = np.inf
    return dist


def static_scene(model: mujoco.MjModel, data: mujoco.MjData, groups: tuple[int, ...] = (0, 1),
                 plane_half_m: float = 200.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """Triangles of the geoms welded to the world in ``groups`` (test terrains without a mesh.npz).

    Returns vertices, faces, face material index and the material names (MuJoCo material of each
    geom, or ``default``). Planes become squares of ``plane_half_m`` (or their own size).
    """
    import trimesh

    G = mujoco.mjtGeom
    verts, faces, mats = [], [], []
    names: list[str] = ["default"]
    n = 0
    for g in range(model.ngeom):
        if model.body_weldid[model.geom_bodyid[g]] != 0 or int(model.geom_group[g]) not in groups:
            continue
        t, size = int(model.geom_type[g]), model.geom_size[g]
        if t == G.mjGEOM_PLANE:
            hx = size[0] if size[0] > 0 else plane_half_m
            hy = size[1] if size[1] > 0 else plane_half_m
            v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], float)
            f = np.array([[0, 1, 2], [0, 2, 3]])
        elif t == G.mjGEOM_BOX:
            m = trimesh.creation.box(2 * size)
            v, f = m.vertices, m.faces
        elif t == G.mjGEOM_SPHERE:
            m = trimesh.creation.icosphere(3, radius=size[0])
            v, f = m.vertices, m.faces
        elif t == G.mjGEOM_CYLINDER:
            m = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=64)
            v, f = m.vertices, m.faces
        elif t == G.mjGEOM_CAPSULE:
            m = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[32, 32])
            v, f = m.vertices, m.faces
        elif t == G.mjGEOM_MESH:
            mid = model.geom_dataid[g]
            va, vn = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
            fa, fn = model.mesh_faceadr[mid], model.mesh_facenum[mid]
            v = model.mesh_vert[va:va + vn].astype(float)
            f = model.mesh_face[fa:fa + fn].astype(int)
        elif t == G.mjGEOM_HFIELD:
            h = model.geom_dataid[g]
            nrow, ncol = int(model.hfield_nrow[h]), int(model.hfield_ncol[h])
            rx, ry, top, _ = model.hfield_size[h]
            z = model.hfield_data[model.hfield_adr[h]:model.hfield_adr[h] + nrow * ncol].reshape(nrow, ncol)
            X, Y = np.meshgrid(np.linspace(-rx, rx, ncol), np.linspace(-ry, ry, nrow))
            v = np.stack([X.ravel(), Y.ravel(), (z * top).ravel()], 1)
            i = np.arange(nrow * ncol).reshape(nrow, ncol)
            a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
            f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        else:
            continue
        r = data.geom_xmat[g].reshape(3, 3)
        verts.append(np.asarray(v, float) @ r.T + data.geom_xpos[g])
        faces.append(np.asarray(f, int) + n)
        n += len(v)
        mat = model.material(model.geom_matid[g]).name if model.geom_matid[g] >= 0 else "default"
        if mat not in names:
            names.append(mat)
        mats.append(np.full(len(f), names.index(mat), np.uint8))
    if not verts:
        raise ValueError("static_scene: no static geoms to cast rays at")
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(mats), names
