"""What the mapper sends and shares (paper Sec. VI).

- Finished keyframe depth, downsampled and losslessly compressed as a 16-bit
  PNG (OpenCV): ranges are quantised to ``DEPTH_UNIT_M`` (2 mm, below the
  OS-1's 1.2 cm resolution, reach 131 m); the PNG itself round-trips exactly.
- The optimised pose graph, compactly: keyframe ids, stamps and poses, and the
  edges, as little-endian binary (a few hundred bytes per keyframe), shared
  often because it is small.
- The topological keyframe graph (networkx) for return-to-base searches.
- A global point cloud assembled from keyframe depths and their latest poses,
  so a pose update needs no retransmission of the depth.
"""

from __future__ import annotations

import struct

import cv2
import networkx as nx
import numpy as np

from minequad.mapping.geometry import Projection, matrix_to_pose, pose_to_matrix, transform
from minequad.mapping.posegraph import PoseGraph

DEPTH_UNIT_M = 0.002
_EDGE_KINDS = ("icp", "odom", "loop")


def depth_to_png(depth: np.ndarray, row_step: int = 1, col_step: int = 2) -> bytes:
    """Downsample (every ``row_step``-th row, ``col_step``-th column) and encode as a 16-bit PNG."""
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
_NODE = np.dtype([("id", "<u4"), ("stamp", "<f8"), ("position", "<f8", 3), ("quaternion", "<f4", 4)])
_EDGE = np.dtype([("i", "<u4"), ("j", "<u4"), ("kind", "u1")])


def pose_graph_to_bytes(graph: PoseGraph) -> bytes:
    """Compact serialisation of the current optimised graph: nodes (id, stamp, pose) and edges."""
    poses = graph.poses()
    nodes = np.zeros(len(poses), _NODE)
    for k, i in enumerate(sorted(poses)):
        p, q = matrix_to_pose(poses[i])
        nodes[k] = (i, graph.stamps[i], p, q)
    edges = np.array([(e.i, e.j, _EDGE_KINDS.index(e.kind)) for e in graph.edges], _EDGE)
    return _HEADER.pack(b"MQPG", 1, len(nodes), len(edges)) + nodes.tobytes() + edges.tobytes()


def pose_graph_from_bytes(
    data: bytes,
) -> tuple[dict[int, tuple[float, np.ndarray]], list[tuple[int, int, str]]]:
    """``{id: (stamp, 4x4 pose)}`` and ``[(i, j, kind)]`` from :func:`pose_graph_to_bytes`."""
    if len(data) < _HEADER.size:
        raise ValueError("pose graph: truncated header")
    magic, version, n, m = _HEADER.unpack_from(data)
    if magic != b"MQPG" or version != 1:
        raise ValueError(f"pose graph: not a minequad pose graph (magic {magic!r}, version {version})")
    need = _HEADER.size + n * _NODE.itemsize + m * _EDGE.itemsize
    if len(data) != need:
        raise ValueError(f"pose graph: expected {need} bytes, got {len(data)}")
    nodes = np.frombuffer(data, _NODE, n, _HEADER.size)
    edges = np.frombuffer(data, _EDGE, m, _HEADER.size + n * _NODE.itemsize)
    out = {
        int(r["id"]): (float(r["stamp"]), pose_to_matrix(r["position"], r["quaternion"].astype(float)))
        for r in nodes
    }
    return out, [(int(e["i"]), int(e["j"]), _EDGE_KINDS[int(e["kind"])]) for e in edges]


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
    return transform(pose, dirs[m] * depth[m][:, None].astype(float))


def global_cloud(
    depths: dict[int, np.ndarray],
    poses: dict[int, np.ndarray],
    projection: Projection,
    row_step: int = 1,
    col_step: int = 2,
) -> np.ndarray:
    """The map: every keyframe's depth placed at its latest pose."""
    parts = [
        keyframe_cloud(depths[i], projection, poses[i], row_step, col_step)
        for i in sorted(depths)
        if i in poses
    ]
    return np.concatenate(parts) if parts else np.zeros((0, 3))
