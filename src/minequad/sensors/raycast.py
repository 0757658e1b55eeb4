"""Ray casting shared by the LiDAR, the ToF cameras and every range-like sensor.

The static mine (rock surfaces and artifacts, ``mesh.npz``) goes into one Embree
scene built once; the moving bodies (other robots) are cast each frame with
``mujoco.mj_multiRay`` restricted to the robots' visual geoms (geom group 2),
and the nearer hit wins. ``mj_multiRay`` over the whole mine mesh is ~30-100x
slower than Embree (see ``benchmarks/sensors.py``), so MuJoCo only sees the
few rays whose line passes near another robot's bounding sphere.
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


class BodyCaster:
    """Rays against the robots' visual geoms in a live MuJoCo model (the moving bodies)."""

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
        self._geoms = [np.flatnonzero(geom_robot == k) for k in range(len(self.robot_names))]
        self._group = np.zeros(6, np.uint8)
        self._group[ROBOT_GEOM_GROUP] = 1

    def bounding_spheres(self) -> tuple[np.ndarray, np.ndarray]:
        """(R,3) centres and (R,) radii enclosing each robot's visual geoms now."""
        centres = np.zeros((len(self._geoms), 3))
        radii = np.zeros(len(self._geoms))
        for k, g in enumerate(self._geoms):
            if len(g) == 0:
                radii[k] = -1.0
                continue
            pos = self.data.geom_xpos[g]
            c = pos.mean(axis=0)
            centres[k] = c
            radii[k] = float(np.max(np.linalg.norm(pos - c, axis=1) + self.model.geom_rbound[g]))
        return centres, radii

    def cast(self, origins: np.ndarray, directions: np.ndarray, max_range: float,
             exclude_robot: int = -1) -> tuple[np.ndarray, np.ndarray]:
        """Distance (inf = miss) and robot index (-1) per ray, ignoring robot ``exclude_robot``."""
        n = len(directions)
        dist = np.full(n, np.inf)
        robot = np.full(n, -1, np.int16)
        origins = np.broadcast_to(origins, directions.shape)
        centres, radii = self.bounding_spheres()
        cand = np.zeros(n, bool)
        for k in range(len(centres)):
            if k == exclude_robot or radii[k] <= 0:
                continue
            oc = centres[k] - origins
            t = np.einsum("ij,ij->i", oc, directions)
            miss2 = np.einsum("ij,ij->i", oc, oc) - t * t
            cand |= (miss2 <= radii[k] ** 2) & (t > -radii[k]) & (t - radii[k] < max_range)
        idx = np.flatnonzero(cand)
        if len(idx) == 0:
            return dist, robot
        own = self._geoms[exclude_robot] if exclude_robot >= 0 else np.zeros(0, int)
        saved = self.model.geom_group[own].copy()
        self.model.geom_group[own] = 5  # hide the casting robot from its own rays
        try:
            o = origins[idx]
            # mj_multiRay casts from one point: group the candidate rays by origin (a LiDAR column).
            _, first, inverse = np.unique(o, axis=0, return_index=True, return_inverse=True)
            inverse = inverse.ravel()
            for u in range(len(first)):
                sel = idx[inverse == u]
                vec = np.ascontiguousarray(directions[sel], dtype=np.float64)
                gid = np.zeros(len(sel), np.int32)
                dd = np.zeros(len(sel))
                mujoco.mj_multiRay(self.model, self.data, np.ascontiguousarray(o[first[u]], np.float64),
                                   vec.ravel(), self._group, 0, -1, gid, dd, None, len(sel), max_range)
                ok = gid >= 0
                dist[sel[ok]] = dd[ok]
                robot[sel[ok]] = self.geom_robot[gid[ok]]
        finally:
            self.model.geom_group[own] = saved
        return dist, robot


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
        material = np.full(len(dist), -1, np.int16)
        instance = np.full(len(dist), -1, np.int32)
        cos_inc = np.zeros(len(dist))
        material[hit] = self.face_material[face[hit]]
        instance[hit] = self.face_instance[face[hit]]
        cos_inc[hit] = np.abs(np.einsum("ij,ij->i", self.mesh.face_normals[face[hit]], directions[hit]))
        robot = np.full(len(dist), -1, np.int16)
        if self.bodies is not None:
            bd, br = self.bodies.cast(origins, directions, max_range, exclude_robot)
            nearer = bd < dist
            if nearer.any():
                dist[nearer] = bd[nearer]
                material[nearer] = self.robot_material
                instance[nearer] = -1
                robot[nearer] = br[nearer]
                cos_inc[nearer] = 1.0  # robot surfaces: no normal from mj_multiRay, treat as facing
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
