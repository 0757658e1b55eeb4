"""Ray casting shared by the LiDAR, the ToF cameras and every range-like sensor.

The static mine (rock surfaces and artifacts, ``mesh.npz``) goes into one Embree
scene built once; each moving body (a rigid body of the robots' visual geoms,
group 2) into a small Embree scene in its own frame, also built once, that rays
are moved into at the body's live MuJoCo pose; the nearest hit wins.
``mujoco.mj_multiRay`` gives the same ranges (it is the reference in the tests
and the benchmark) but is far slower on mine-sized meshes and casts from a
single origin per call.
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
             max_range: float | np.ndarray = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """Distance (inf = miss) and face id (-1 = miss) per ray; ``directions`` must be unit and
        ``max_range`` may be per ray."""
        o = np.ascontiguousarray(origins, dtype=np.float32).reshape(-1, 3)
        d = np.ascontiguousarray(directions, dtype=np.float32).reshape(-1, 3)
        if len(o) != len(d):
            o = np.ascontiguousarray(np.broadcast_to(o, d.shape))
        if len(d) == 0:
            return np.zeros(0), np.zeros(0, np.int32)
        tfar = np.array(np.broadcast_to(max_range, len(d)), np.float32)  # Embree writes the hits into it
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


def body_triangles(model: mujoco.MjModel, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of ``geoms``, all on one body, in that body's frame (their offsets are constant)."""
    verts, faces, n = [], [], 0
    for g in geoms:
        v, f = geom_triangles(model, int(g))
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.geom_quat[g])
        verts.append(v @ rot.reshape(3, 3).T + model.geom_pos[g])
        faces.append(f + n)
        n += len(v)
    return np.concatenate(verts), np.concatenate(faces)


def near_spheres(along: np.ndarray, oc2: np.ndarray, radii: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """(spheres, rays): whether each ray comes within each sphere before ``limit``, from how far along
    the ray the centre lies (``along``) and the squared origin-centre distances (``oc2``). Spheres
    first: numpy's inner loops then run over the rays, several times faster than over a few spheres."""
    t = np.clip(along, 0.0, limit[None])
    return oc2 - t * (2 * along - t) <= radii[:, None] ** 2


def passes_spheres(centres: np.ndarray, radii: np.ndarray, origins: np.ndarray, directions: np.ndarray,
                   limit: np.ndarray) -> np.ndarray:
    """``near_spheres`` for rays (unit directions) from their own origins: a ray that passes no sphere
    around a body cannot hit it. Expanded into matrix products rather than forming every
    ray-to-centre vector."""
    along = centres @ directions.T - np.einsum("ij,ij->i", origins, directions)[None]
    oc2 = np.einsum("ij,ij->i", centres, centres)[:, None] - 2 * centres @ origins.T + \
        np.einsum("ij,ij->i", origins, origins)[None]
    return near_spheres(along, oc2, radii, limit)


def passes_spheres_from_box(centres: np.ndarray, radii: np.ndarray, origins: np.ndarray,
                            directions: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """A superset of ``passes_spheres``, cheaper for rays that start close together (a LiDAR sweep,
    a camera): the rays are cast from the centre of their origins' box against the spheres grown by
    half its diagonal (moving a ray by at most that moves each of its points by at most that)."""
    lo, hi = np.array([(c.min(), c.max()) for c in origins.T]).T  # per column: axis-0 reductions are slow
    oc = centres - (lo + hi) / 2
    grown = radii + np.linalg.norm(hi - lo) / 2
    return near_spheres(oc @ directions.T, np.einsum("ij,ij->i", oc, oc)[:, None], grown, limit)


class BodyCaster:
    """Rays against the robots' visual geoms (geom group 2) where they are now: the moving bodies.

    Each rigid body's geoms form one Embree scene in the body's own frame, built once: a cast moves
    the rays that pass a body's bounding sphere into that body's frame instead of moving the
    triangles, so nothing is rebuilt when the robots move (rebuilding every frame cost a LiDAR scan
    ~20-30 ms, more than the static mine). Distances survive the rigid transform (directions stay
    unit) and the nearest hit over the bodies wins. Primitive curved surfaces are tessellated finely
    enough to stay within ~1 mm of MuJoCo's rays.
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
        mine = np.flatnonzero(geom_robot >= 0)
        self._body = np.unique(model.geom_bodyid[mine])  # bodies carrying robot geoms
        self._body_robot = np.zeros(len(self._body), np.int16)
        self._scenes, centres, radii = [], [], []
        for j, b in enumerate(self._body):
            geoms = mine[model.geom_bodyid[mine] == b]
            self._body_robot[j] = geom_robot[geoms[0]]
            v, f = body_triangles(model, geoms)
            self._scenes.append(MeshScene(v, f))
            c = (v.min(axis=0) + v.max(axis=0)) / 2
            centres.append(c)
            radii.append(np.linalg.norm(v - c, axis=1).max())
        self._centre = np.reshape(centres, (-1, 3))  # bounding sphere per body, in its frame
        self._radius = np.asarray(radii, float)

    def _spheres(self, robots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World bounding sphere centre per body, and (centre, radius) per robot of ``robots`` around
        its bodies' spheres."""
        rot = self.data.xmat[self._body].reshape(-1, 3, 3)
        centre = np.einsum("bij,bj->bi", rot, self._centre) + self.data.xpos[self._body]
        robot_c, robot_r = np.zeros((len(robots), 3)), np.zeros(len(robots))
        for j, k in enumerate(robots):
            mine = self._body_robot == k
            robot_c[j] = centre[mine].mean(axis=0)
            robot_r[j] = np.max(np.linalg.norm(centre[mine] - robot_c[j], axis=1) + self._radius[mine])
        return centre, robot_c, robot_r

    def cast(self, origins: np.ndarray, directions: np.ndarray, max_range: float | np.ndarray,
             exclude_robot: int = -1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance (inf = miss), robot index (-1) and |cos incidence| per ray, ignoring
        robot ``exclude_robot`` (the one carrying the sensor). ``max_range`` may be per ray (e.g.
        the static scene's hit distance: a body behind the rock cannot be seen)."""
        n = len(directions)
        origins = np.broadcast_to(np.asarray(origins, np.float64), directions.shape)
        limit = np.broadcast_to(np.asarray(max_range, np.float64), (n,))
        dist, robot, cos_inc = np.full(n, np.inf), np.full(n, -1, np.int16), np.zeros(n)
        robots = np.setdiff1d(self._body_robot, [exclude_robot])
        if n == 0 or len(robots) == 0:
            return dist, robot, cos_inc
        centre, robot_c, robot_r = self._spheres(robots)
        near = passes_spheres_from_box(robot_c, robot_r, origins, directions, limit)
        for k, passing in zip(robots, near, strict=True):
            rays = np.flatnonzero(passing)
            if len(rays) == 0:
                continue
            bodies = np.flatnonzero(self._body_robot == k)
            reach = passes_spheres(centre[bodies], self._radius[bodies], origins[rays], directions[rays],
                                   limit[rays])
            for j, i in enumerate(bodies):
                sub = rays[reach[j]]
                if len(sub) == 0:
                    continue
                # into the body frame: row vectors times R are R^T applied to each
                rot, pos = self.data.xmat[self._body[i]].reshape(3, 3), self.data.xpos[self._body[i]]
                d_body = directions[sub] @ rot
                scene = self._scenes[i]
                d, face = scene.cast((origins[sub] - pos) @ rot, d_body, np.minimum(limit[sub], dist[sub]))
                hit = face >= 0  # nearer than anything found so far: tfar was the best distance
                h = sub[hit]
                dist[h], robot[h] = d[hit], k
                cos_inc[h] = np.abs(np.einsum("ij,ij->i", scene.face_normals[face[hit]], d_body[hit]))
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
