"""Scripted traverses through tunnel meshes: LiDAR, IMU and T265 streams with ground truth.

For tests and benchmarks that need many sweeps quickly, without a MuJoCo
world: a rough tunnel mesh is swept along a centreline, the robot body moves
along it on a smooth scripted trajectory (with a little gait bob), and the
sensor models of :mod:`minequad.sensors` (Embree LiDAR with per-column
motion distortion and the OS-1 noise model, IMU, T265 drift) measure it.
Sensor sites sit where the Vision 60 MJCF puts them.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from minequad.mapping.geometry import LIDAR_OFFSET, T265_OFFSET
from minequad.messages import Imu, LidarScan, OdomPose, Pose
from minequad.sensors.imu import ImuConfig, ImuModel
from minequad.sensors.lidar import LidarConfig, column_stamps, lidar_scan
from minequad.sensors.materials import default_materials, reflectivity_table
from minequad.sensors.motion import GRAVITY
from minequad.sensors.raycast import RayCaster
from minequad.sensors.t265 import T265Config, T265Model

BODY_HEIGHT_M = 0.47  # trunk above the floor when walking


def resample(poly: np.ndarray, step: float, closed: bool = False) -> np.ndarray:
    """Points every ``step`` metres along a polyline (closed: back to the start)."""
    p = np.asarray(poly, float)
    if closed:
        p = np.vstack([p, p[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    n = max(int(np.ceil(s[-1] / step)), 1)
    si = np.linspace(0.0, s[-1], n + 1)
    if closed:
        si = si[:-1]
    return np.stack([np.interp(si, s, p[:, k]) for k in range(3)], axis=1)


def _tangents(c: np.ndarray, closed: bool) -> np.ndarray:
    if closed:
        t = np.roll(c, -1, axis=0) - np.roll(c, 1, axis=0)
    else:
        t = np.gradient(c, axis=0)
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def tunnel_mesh(
    centreline: np.ndarray,
    width_m: float = 4.0,
    height_m: float = 3.0,
    roughness_m: float = 0.12,
    seed: int = 0,
    closed: bool = False,
    step_m: float = 0.25,
    ring: int = 48,
    end_caps: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of a tunnel of rounded-rectangle section whose floor follows ``centreline``.

    ``roughness_m`` is the standard deviation of the rock surface relief (smooth at 0: the
    featureless corridor). Ends are capped with a rough wall unless ``closed`` (a loop).
    """
    c = resample(centreline, step_m, closed)
    tan = _tangents(c, closed)
    lat = np.cross(np.array([0.0, 0.0, 1.0]), tan)
    lat /= np.linalg.norm(lat, axis=1, keepdims=True)
    up = np.cross(tan, lat)
    theta = np.linspace(0, 2 * np.pi, ring, endpoint=False)
    a, b, p = width_m / 2, height_m / 2, 4.0
    r0 = 1.0 / (np.abs(np.cos(theta) / a) ** p + np.abs(np.sin(theta) / b) ** p) ** (1 / p)
    s = np.arange(len(c)) * step_m
    rng = np.random.default_rng(seed)
    relief = np.zeros((len(c), ring))
    if roughness_m > 0:
        arc = theta * (width_m + height_m) / np.pi  # ~metres around the section
        for wavelength in (0.6, 1.1, 2.3, 4.7):
            for _ in range(3):
                k = 2 * np.pi / wavelength
                ang = rng.uniform(0, 2 * np.pi)
                ph = rng.uniform(0, 2 * np.pi)
                kx, ky = k * np.cos(ang), k * np.sin(ang)
                if closed:  # keep the relief periodic along a loop
                    kx = 2 * np.pi * max(round(kx * len(c) * step_m / (2 * np.pi)), 1) / (len(c) * step_m)
                relief += np.sin(kx * s[:, None] + ky * arc[None, :] + ph)
        relief *= roughness_m / max(relief.std(), 1e-9)
        floor = np.clip(-np.sin(theta), 0, 1) ** 4  # floors are flatter than walls and roof
        relief *= (1.0 - 0.8 * floor)[None, :]
    rr = r0[None, :] + relief
    centre = c + up * b
    v = centre[:, None, :] + rr[..., None] * (
        np.cos(theta)[None, :, None] * lat[:, None, :] + np.sin(theta)[None, :, None] * up[:, None, :]
    )
    verts = v.reshape(-1, 3)
    n = len(c)
    i = np.arange(n if closed else n - 1)
    j = np.arange(ring)
    a0 = i[:, None] * ring + j[None, :]
    a1 = i[:, None] * ring + (j[None, :] + 1) % ring
    b0 = ((i[:, None] + 1) % n) * ring + j[None, :]
    b1 = ((i[:, None] + 1) % n) * ring + (j[None, :] + 1) % ring
    faces = np.concatenate(
        [np.stack([a0, b0, b1], -1).reshape(-1, 3), np.stack([a0, b1, a1], -1).reshape(-1, 3)]
    )
    if end_caps and not closed:
        caps = []
        for k, sign in ((0, -1.0), (n - 1, 1.0)):
            ctr = len(verts) + len(caps)
            caps.append(centre[k] + sign * tan[k] * 0.3)
            ring_idx = k * ring + j
            caps_faces = np.stack([np.full(ring, ctr), ring_idx, k * ring + (j + 1) % ring], 1)
            faces = np.concatenate([faces, caps_faces])
        verts = np.vstack([verts, np.array(caps)])
    return verts.astype(np.float32), faces.astype(np.int32)


@dataclass
class Traverse:
    """A body trajectory along a floor centreline at constant speed, heading along the path."""

    centreline: np.ndarray
    speed_mps: float = 1.0
    closed: bool = False
    weave_m: float = 0.3  # lateral wander, so the path is not exactly the centreline
    bob: bool = True  # trot bob and sway

    def __post_init__(self) -> None:
        self._c = resample(self.centreline, 0.05, self.closed)
        if self.closed:
            self._c = np.vstack([self._c, self._c[:1]])
        self._s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self._c, axis=0), axis=1))])

    @property
    def length_m(self) -> float:
        return float(self._s[-1])

    def _at(self, s: np.ndarray) -> np.ndarray:
        if self.closed:
            s = np.mod(s, self.length_m)
        else:
            s = np.clip(s, 0.0, self.length_m)
        return np.stack([np.interp(s, self._s, self._c[:, k]) for k in range(3)], axis=1)

    def body(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body positions (N, 3) and rotations (N, 3, 3) at times ``t``."""
        t = np.atleast_1d(np.asarray(t, float))
        s = self.speed_mps * t
        ahead, behind = self._at(s + 1.0), self._at(s - 1.0)
        d = ahead - behind
        yaw = np.arctan2(d[:, 1], d[:, 0])
        pitch = -np.arctan2(d[:, 2], np.linalg.norm(d[:, :2], axis=1))
        lat = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], 1)
        p = self._at(s)
        p = p + lat * (self.weave_m * np.sin(2 * np.pi * s / 23.0))[:, None]
        p[:, 2] += BODY_HEIGHT_M
        roll = np.zeros_like(t)
        if self.bob:
            p[:, 2] += 0.01 * np.sin(2 * np.pi * 2.5 * t)
            roll = 0.01 * np.sin(2 * np.pi * 1.25 * t)
            pitch = pitch + 0.008 * np.sin(2 * np.pi * 2.5 * t + 1.0)
        rot = Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], 1)).as_matrix()
        return p, rot

    def site(self, t: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p, r = self.body(t)
        return p + r @ offset, r


@dataclass
class Frame:
    """One sweep with the IMU and odometry messages since the previous one, and ground truth."""

    scan: LidarScan
    imu: list[Imu]
    odom: list[OdomPose]
    truth: np.ndarray  # 4x4 world from LiDAR at the sweep start (first column stamp)


def caster_for(vertices: np.ndarray, faces: np.ndarray) -> tuple[RayCaster, np.ndarray]:
    """An Embree caster over rock triangles and its reflectivity table."""
    caster = RayCaster(vertices, faces, np.zeros(len(faces), np.int16), np.full(len(faces), -1), ["rock"])
    return caster, reflectivity_table(default_materials(), caster.materials)


def simulate(
    traverse: Traverse,
    caster: RayCaster,
    reflectivity: np.ndarray,
    duration_s: float,
    lidar: LidarConfig | None = None,
    imu: ImuConfig | None = None,
    odom: T265Config | None = None,
    seed: int = 0,
) -> Iterator[Frame]:
    """Sweeps at the LiDAR rate for ``duration_s``, with IMU and T265 messages at their rates."""
    lidar = lidar or LidarConfig()
    imu_cfg = imu or ImuConfig()
    odom_cfg = odom or T265Config()
    ss = np.random.SeedSequence(seed).spawn(3)
    rng_l, rng_i, rng_o = (np.random.default_rng(s) for s in ss)
    imu_model = ImuModel(imu_cfg, rng_i)
    t265 = T265Model(odom_cfg, rng_o)
    dt_imu = 1.0 / imu_cfg.rate_hz
    dt_odom = 1.0 / odom_cfg.rate_hz
    n_sweeps = int(np.floor(duration_s * lidar.rate_hz + 1e-9))
    k_imu, k_odom = 1, 0
    for k in range(1, n_sweeps + 1):
        t_end = k / lidar.rate_hz
        imu_msgs, odom_msgs = [], []
        while k_imu * dt_imu <= t_end + 1e-12:
            t = k_imu * dt_imu
            ts = np.array([t - dt_imu, t, t + dt_imu])
            p, r = traverse.body(ts)
            w = Rotation.from_matrix(r[0].T @ r[1]).as_rotvec() / dt_imu  # body rate over the last step
            acc = (p[2] - 2 * p[1] + p[0]) / dt_imu**2
            imu_msgs.append(imu_model.measure(t, w, r[1].T @ (acc - GRAVITY)))
            k_imu += 1
        while k_odom * dt_odom <= t_end + 1e-12:
            t = k_odom * dt_odom
            p, r = traverse.site(np.array([t]), T265_OFFSET)
            x, y, z, qw = Rotation.from_matrix(r[0]).as_quat()
            odom_msgs.append(t265.update(t, Pose(p[0], np.array([qw, x, y, z]))))
            k_odom += 1
        stamps = column_stamps(t_end, lidar)
        pos, rot = traverse.site(stamps, LIDAR_OFFSET)
        if not lidar.distortion:
            pos, rot = np.repeat(pos[-1:], len(stamps), 0), np.repeat(rot[-1:], len(stamps), 0)
        scan = lidar_scan(caster, pos, rot, t_end, lidar, reflectivity, rng_l if lidar.noise else None)
        truth = np.eye(4)
        truth[:3, :3], truth[:3, 3] = rot[0], pos[0]
        yield Frame(scan, imu_msgs, odom_msgs, truth)


def mine_graph(meta: dict):
    """networkx multigraph of a mine.json: nodes with positions, edges with their polylines."""
    import networkx as nx

    g = nx.MultiGraph()
    for n in meta["nodes"]:
        g.add_node(int(n["id"]), position=np.asarray(n["position"], float))
    for k, e in enumerate(meta["edges"]):
        g.add_edge(
            int(e["from"]),
            int(e["to"]),
            key=k,
            length=float(e["length_m"]),
            polyline=np.asarray(e["polyline"], float),
            id=k,
        )
    return g


def _edge_points(g, a: int, b: int, key: int) -> np.ndarray:
    data = g.edges[a, b, key]
    poly = data["polyline"]
    # Orient from a to b: the polyline's first point is nearer one end.
    pa = g.nodes[a]["position"]
    if np.linalg.norm(poly[0] - pa) > np.linalg.norm(poly[-1] - pa):
        poly = poly[::-1]
    return poly


def route_polyline(g, nodes: list[int]) -> np.ndarray:
    """Concatenated drift centrelines along consecutive nodes (the shortest parallel drift)."""
    parts = []
    for a, b in zip(nodes[:-1], nodes[1:], strict=True):
        key = min(g[a][b], key=lambda k: g[a][b][k]["length"])
        p = _edge_points(g, a, b, key)
        parts.append(p if not parts else p[1:])
    return np.concatenate(parts)


def loop_route(meta: dict, min_length_m: float, overlap_m: float = 25.0) -> list[int]:
    """Nodes of a route from the mine's start that goes round one cycle of the network, then carries
    on along the cycle by ``overlap_m`` (so the robot sees the loop's start again), and continues
    along simple paths until it is at least ``min_length_m`` long."""
    import networkx as nx

    g = mine_graph(meta)
    simple = nx.Graph()
    for a, b, d in g.edges(data=True):
        if not simple.has_edge(a, b) or simple[a][b]["length"] > d["length"]:
            simple.add_edge(a, b, length=d["length"])
    start = min(
        g.nodes, key=lambda n: np.linalg.norm(g.nodes[n]["position"] - np.asarray(meta["start"]["position"]))
    )
    dist = nx.single_source_dijkstra_path_length(simple, start, weight="length")

    def cyc_len(c: list[int]) -> float:
        return sum(simple[a][b]["length"] for a, b in zip(c, c[1:] + c[:1], strict=True))

    cycles = [c for c in nx.cycle_basis(simple) if 80.0 <= cyc_len(c) <= 400.0]
    if not cycles:
        raise ValueError("mine: no cycle of 80-400 m to drive round")
    # The cycle whose route (approach + round + overlap) is nearest the wanted length.
    cyc = min(
        cycles, key=lambda c: abs(min(dist.get(n, np.inf) for n in c) + cyc_len(c) + overlap_m - min_length_m)
    )
    entry = min(cyc, key=lambda n: dist.get(n, np.inf))
    i = cyc.index(entry)
    cyc = cyc[i:] + cyc[:i]
    route = nx.shortest_path(simple, start, entry, weight="length")
    route += cyc[1:] + [entry]
    acc = 0.0
    for a, b in zip(cyc, cyc[1:], strict=False):  # overlap: the first drifts of the loop again
        route.append(b)
        acc += simple[a][b]["length"]
        if acc >= overlap_m:
            break
    total = sum(simple[a][b]["length"] for a, b in zip(route, route[1:], strict=False))
    visited = set(route)
    while total < min_length_m:  # extend into new drifts, farthest-first
        here = route[-1]
        nxt = [n for n in simple[here] if n not in visited]
        if not nxt:
            back = [n for n in simple[here] if n != route[-2]] or list(simple[here])
            nxt = back
        b = max(nxt, key=lambda n: simple[here][n]["length"])
        total += simple[here][b]["length"]
        route.append(b)
        visited.add(b)
    return route


def follow_floor(
    caster: RayCaster, polyline: np.ndarray, step_m: float = 0.25, smooth_m: float = 2.0
) -> np.ndarray:
    """Resample a route and set its height to the floor under it (ray cast down), smoothed over
    ``smooth_m`` as a walking robot's body is."""
    p = resample(polyline, step_m)
    origins = p + np.array([0.0, 0.0, 1.2])
    hits = caster.cast(origins, np.tile([0.0, 0.0, -1.0], (len(p), 1)), max_range=5.0)
    z = np.where(hits.hit, origins[:, 2] - hits.distance, p[:, 2])
    k = max(int(smooth_m / step_m), 1)
    kernel = np.ones(2 * k + 1) / (2 * k + 1)
    zp = np.pad(z, k, mode="edge")
    p[:, 2] = np.convolve(zp, kernel, mode="valid")
    return p
