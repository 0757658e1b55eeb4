"""Rigid-body geometry over plain numpy arrays: the one home of these helpers.

Conventions (as in :mod:`minequad.messages`): quaternions are (w, x, y, z) as in
MuJoCo; transforms are 4x4 homogeneous matrices; twists are ordered (rotation,
translation) as GTSAM's Pose3 tangent space and applied on the left,
``T <- exp(xi) @ T``, so a point moves as ``q + w x q + t`` to first order;
angles wrap into [-pi, pi).

Numba kernels keep their own inlined copies: they cannot call these. scipy is imported where
it is used: every message imports this module, and scipy takes a second or more to load.
"""

from __future__ import annotations

import numpy as np


# ---------------------------------------------------------------- angles
def wrap_angle(a):
    """Angle(s) into [-pi, pi) (a float for a float, an array for an array)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def polyline_length(points: np.ndarray) -> float:
    """Sum of the segment lengths of a polyline (N, D); 0 for fewer than two points."""
    p = np.asarray(points, float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


# ---------------------------------------------------------------- quaternions (w, x, y, z)
def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(r, dtype=float)
    trace = r00 + r11 + r22
    if trace > 0:  # pick the largest of w, x, y, z to divide by: numerically safe everywhere
        s = 2.0 * np.sqrt(trace + 1.0)
        q = np.array([0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s])
    elif r00 > r11 and r00 > r22:
        s = 2.0 * np.sqrt(1.0 + r00 - r11 - r22)
        q = np.array([(r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s])
    elif r11 > r22:
        s = 2.0 * np.sqrt(1.0 + r11 - r00 - r22)
        q = np.array([(r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + r22 - r00 - r11)
        q = np.array([(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of quaternions (w, x, y, z): the rotation b, then a."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """The inverse rotation of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([w, -x, -y, -z])


def quat_yaw(q: np.ndarray) -> float:
    """Heading (rotation about z, ZYX Euler) of a quaternion (w, x, y, z)."""
    w, x, y, z = q
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` about z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


# ---------------------------------------------------------------- SE(3) as 4x4 matrices
def pose_to_matrix(position: np.ndarray, quaternion_wxyz: np.ndarray) -> np.ndarray:
    """4x4 transform of a position (3,) and unit quaternion (w, x, y, z)."""
    t = np.eye(4)
    t[:3, :3] = quat_to_matrix(np.asarray(quaternion_wxyz, dtype=float))
    t[:3, 3] = position
    return t


def matrix_to_pose(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position, quaternion wxyz) of a 4x4 transform."""
    return t[:3, 3].copy(), matrix_to_quat(t[:3, :3])


def se3_inverse(t: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform (exact: transpose of the rotation, not a general inverse)."""
    out = np.eye(4)
    r = t[:3, :3]
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t[:3, 3]
    return out


def transform_points(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points (..., 3), in the points' precision."""
    p = np.asarray(p)
    return p @ t[:3, :3].T.astype(p.dtype) + t[:3, 3].astype(p.dtype)


def interpolate_pose(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    """The 4x4 pose a fraction ``s`` of the way from ``a`` to ``b``: the position on the line, the
    rotation on the shortest arc (as a slerp)."""
    from scipy.spatial.transform import Rotation

    out = np.eye(4)
    out[:3, 3] = (1 - s) * a[:3, 3] + s * b[:3, 3]
    rel = Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).as_rotvec()
    out[:3, :3] = a[:3, :3] @ Rotation.from_rotvec(s * rel).as_matrix()
    return out


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """4x4 transform of the twist ``xi = (w, t)`` (rotation vector, then translation)."""
    from scipy.spatial.transform import Rotation

    t = np.eye(4)
    t[:3, :3] = Rotation.from_rotvec(xi[:3]).as_matrix()
    t[:3, 3] = xi[3:]
    return t


def log_se3(t: np.ndarray) -> np.ndarray:
    """Inverse of :func:`exp_se3`: (rotation vector, translation)."""
    from scipy.spatial.transform import Rotation

    return np.concatenate([Rotation.from_matrix(t[:3, :3]).as_rotvec(), t[:3, 3]])


def adjoint(t: np.ndarray) -> np.ndarray:
    """6x6 adjoint for (rotation, translation) twists: exp(Ad_T xi) T = T exp(xi)."""
    r, p = t[:3, :3], t[:3, 3]
    px = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
    a = np.zeros((6, 6))
    a[:3, :3] = r
    a[3:, 3:] = r
    a[3:, :3] = px @ r
    return a


def rotation_angle(t: np.ndarray) -> float:
    """The angle (rad) of a 4x4 transform's rotation."""
    from scipy.spatial.transform import Rotation

    return float(np.linalg.norm(Rotation.from_matrix(t[:3, :3]).as_rotvec()))
