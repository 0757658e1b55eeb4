"""What the mapper sends and shares (paper Sec. VI).

- Finished keyframe depth, downsampled and losslessly compressed as a 16-bit
  PNG (OpenCV): ranges are quantised to ``DEPTH_UNIT_M`` (2 mm, below the
  OS-1's 1.2 cm resolution, reach 131 m); the PNG itself round-trips exactly.
- The optimised pose graph as the Bus message :class:`minequad.messages.PoseGraph`
  (:func:`pose_graph_message`), shared often because it is small; and, for files,
  compactly: the robot's name (keyframe indices are per robot), keyframe ids,
  stamps and poses, and the edges, as little-endian binary (~60 bytes per
  keyframe). In the database the robot's own table names the robot (rows are
  identified by table, feature and key), so keyframe ids need no prefix there;
  :func:`keyframe_uid` names a keyframe anywhere else.
- The topological keyframe graph (networkx) for return-to-base searches.
- A global point cloud assembled from keyframe depths and their latest poses,
  so a pose update needs no retransmission of the depth.
"""

from __future__ import annotations

import struct

import cv2
import networkx as nx
import numpy as np

from minequad import messages
from minequad.geometry import matrix_to_pose, pose_to_matrix, transform_points
from minequad.mapping.geometry import Projection
from minequad.mapping.posegraph import PoseGraph
from minequad.messages import EDGE_KINDS as _EDGE_KINDS  # append only: the wire format stores indices

DEPTH_UNIT_M = 0.002


def depth_to_png(depth: np.ndarray, row_step: int, col_step: int) -> bytes:
    """Downsample (every ``row_step``-th row, ``col_step``-th column: the mapper config's
    ``png_row_step``/``png_col_step``) and encode as a 16-bit PNG."""
    d = np.asarray(depth, float)
    if d.ndim != 2 or d.size == 0:
        raise ValueError(f"depth: expected a non-empty 2-D image, got shape {d.shape}")
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError("depth: ranges must be finite and non-negative (0 = unknown)")
    d = d[::row_step, ::col_step]
    q = np.rint(d / DEPTH_UNIT_M)
    q[q > 65535] = 0  # beyond the PNG's reach: unknown
    ok, buf = cv2.imencode(".png", q.astype(np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise RuntimeError("cv2.imencode failed on the keyframe depth")
    return buf.tobytes()


def png_to_depth(data: bytes) -> np.ndarray:
    """Ranges in metres (float32) from :func:`depth_to_png`'s bytes."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise ValueError("keyframe PNG: not a single-channel 16-bit PNG")
    return img.astype(np.float32) * np.float32(DEPTH_UNIT_M)


def png_to_raw(data: bytes) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16:
        raise ValueError("keyframe PNG: not a 16-bit PNG")
    return img


_HEADER = struct.Struct("<4sHII")  # magic, version, nodes, edges
_ROBOT = struct.Struct("<H")  # version 2: robot name length, then the UTF-8 name
_NODE = np.dtype([("id", "<u4"), ("stamp", "<f8"), ("position", "<f8", 3), ("quaternion", "<f4", 4)])
_EDGE = np.dtype([("i", "<u4"), ("j", "<u4"), ("kind", "u1")])


def keyframe_uid(robot: str, index: int) -> str:
    """A keyframe's identity once it leaves its robot: keyframe indices restart at 0 on every
    robot, so ``robot1/k3`` and ``robot2/k3`` are different places (like ``robot1/a17`` for an
    artifact report)."""
    if not robot or "/" in robot:
        raise ValueError(f"robot: expected a non-empty name without '/', got {robot!r}")
    return f"{robot}/k{int(index)}"


def pose_graph_message(graph: PoseGraph, robot: str, stamp: float) -> messages.PoseGraph:
    """The current optimised graph of ``robot``'s keyframes as the Bus message: ids in order, poses
    (xyz, wxyz), edges with their kinds."""
    poses = graph.poses()
    ids = np.array(sorted(poses), np.int64)
    arr = np.zeros((len(ids), 7))
    for k, i in enumerate(ids):
        arr[k, :3], arr[k, 3:] = matrix_to_pose(poses[int(i)])
    edges = np.array([(e.i, e.j) for e in graph.edges], np.int64).reshape(-1, 2)
    return messages.PoseGraph(float(stamp), ids, arr, edges, tuple(e.kind for e in graph.edges), robot)


def pose_graph_to_bytes(graph: PoseGraph, robot: str = "") -> bytes:
    """Compact serialisation of the current optimised graph of ``robot``'s keyframes: the robot's
    name (node ids are only unique per robot; the mapping node always gives it), nodes (id,
    stamp, pose) and edges."""
    name = robot.encode()
    if len(name) > 255 or b"/" in name:
        raise ValueError(f"robot: expected a name without '/' (<= 255 bytes), got {robot!r}")
    poses = graph.poses()
    nodes = np.zeros(len(poses), _NODE)
    for k, i in enumerate(sorted(poses)):
        p, q = matrix_to_pose(poses[i])
        nodes[k] = (i, graph.stamps[i], p, q)
    edges = np.array([(e.i, e.j, _EDGE_KINDS.index(e.kind)) for e in graph.edges], _EDGE)
    head = _HEADER.pack(b"MQPG", 2, len(nodes), len(edges)) + _ROBOT.pack(len(name)) + name
    return head + nodes.tobytes() + edges.tobytes()


def read_pose_graph(
    data: bytes,
) -> tuple[str, dict[int, tuple[float, np.ndarray]], list[tuple[int, int, str]]]:
    """``robot``, ``{id: (stamp, 4x4 pose)}`` and ``[(i, j, kind)]`` from :func:`pose_graph_to_bytes`
    (version 1, without a robot name, reads with robot ``""``)."""
    if len(data) < _HEADER.size:
        raise ValueError("pose graph: truncated header")
    magic, version, n, m = _HEADER.unpack_from(data)
    if magic != b"MQPG" or version not in (1, 2):
        raise ValueError(f"pose graph: not a minequad pose graph (magic {magic!r}, version {version})")
    off, robot = _HEADER.size, ""
    if version == 2:
        if len(data) < off + _ROBOT.size:
            raise ValueError("pose graph: truncated header")
        (k,) = _ROBOT.unpack_from(data, off)
        off += _ROBOT.size
        try:
            robot = bytes(data[off:off + k]).decode()
        except UnicodeDecodeError:
            raise ValueError("pose graph: robot name is not UTF-8") from None
        off += k
    need = off + n * _NODE.itemsize + m * _EDGE.itemsize
    if len(data) != need:
        raise ValueError(f"pose graph: expected {need} bytes, got {len(data)}")
    nodes = np.frombuffer(data, _NODE, n, off)
    edges = np.frombuffer(data, _EDGE, m, off + n * _NODE.itemsize)
    if np.any(edges["kind"] >= len(_EDGE_KINDS)):
        raise ValueError("pose graph: unknown edge kind")
    out = {
        int(r["id"]): (float(r["stamp"]), pose_to_matrix(r["position"], r["quaternion"].astype(float)))
        for r in nodes
    }
    return robot, out, [(int(e["i"]), int(e["j"]), _EDGE_KINDS[int(e["kind"])]) for e in edges]


def topological_graph(graph: PoseGraph) -> nx.Graph:
    """Keyframes as vertices (``position``), consecutive and loop-closure links as edges (``length_m``)."""
    g = nx.Graph()
    poses = graph.poses()
    for i, p in poses.items():
        g.add_node(i, position=p[:3, 3].copy(), stamp=graph.stamps[i])
    for e in graph.edges:
        if e.kind == "odom" and g.has_edge(e.i, e.j):
            continue
        length = float(np.linalg.norm(poses[e.i][:3, 3] - poses[e.j][:3, 3]))
        g.add_edge(e.i, e.j, length_m=length, kind=e.kind)
    return g


def keyframe_cloud(
    depth: np.ndarray, projection: Projection, pose: np.ndarray, row_step: int = 1, col_step: int = 1
) -> np.ndarray:
    """World points (N, 3) of a (possibly downsampled) keyframe depth image at ``pose``."""
    dirs = projection.directions[::row_step, ::col_step]
    if dirs.shape[:2] != depth.shape:
        raise ValueError(
            f"depth: shape {depth.shape} does not match the projection downsampled ({dirs.shape[:2]})"
        )
    m = depth > 0
    return transform_points(pose, dirs[m] * depth[m][:, None].astype(float))


def global_cloud(
    depths: dict[int, np.ndarray],
    poses: dict[int, np.ndarray],
    projection: Projection,
    row_step: int,
    col_step: int,
) -> np.ndarray:
    """The map: every keyframe's depth (downsampled by ``row_step``/``col_step``) at its latest pose."""
    parts = [
        keyframe_cloud(depths[i], projection, poses[i], row_step, col_step)
        for i in sorted(depths)
        if i in poses
    ]
    return np.concatenate(parts) if parts else np.zeros((0, 3))
