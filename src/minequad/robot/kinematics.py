"""Leg kinematics of the Vision 60, vectorised over the four legs.

Leg order FL, RL, FR, RR (rows). Joint order per leg: abduction (about x),
hip (about y, positive swings the thigh back), knee (about y, negative bends
the knee backwards). Positions are toe-sphere centres in the trunk frame.
"""

from __future__ import annotations

import numpy as np

from minequad.geometry import wrap_angle

LEGS = ("FL", "RL", "FR", "RR")
JOINTS = ("abduction", "hip", "knee")
ABDUCTION_POS = np.array([[0.3075, 0.1, 0.0], [-0.3075, 0.1, 0.0], [0.3075, -0.1, 0.0], [-0.3075, -0.1, 0.0]])
SIDE = np.array([1.0, 1.0, -1.0, -1.0])  # +1 left, -1 right
HIP_OFFSET = 0.12  # abduction joint to hip joint, sideways
L_THIGH = 0.34
L_SHANK = 0.34
TOE_RADIUS = 0.035
# Nominal toe positions under the hips, trunk frame, at a given hip height.
HIP_POS = ABDUCTION_POS + np.stack([np.zeros(4), SIDE * HIP_OFFSET, np.zeros(4)], axis=1)
_SIDE_OFFSET = SIDE * HIP_OFFSET


def nominal_feet(height: float) -> np.ndarray:
    """Toe centres under the hips for a trunk ``height`` above the ground (trunk frame)."""
    p = HIP_POS.copy()
    p[:, 2] = -(height - TOE_RADIUS)
    return p


def forward(q: np.ndarray) -> np.ndarray:
    """Toe centres (4, 3) in the trunk frame for joint angles ``q`` (4, 3)."""
    a, h, k = q[:, 0], q[:, 1], q[:, 2]
    xf = -L_THIGH * np.sin(h) - L_SHANK * np.sin(h + k)
    zf = -L_THIGH * np.cos(h) - L_SHANK * np.cos(h + k)
    yf = SIDE * HIP_OFFSET
    ca, sa = np.cos(a), np.sin(a)
    return ABDUCTION_POS + np.stack([xf, ca * yf - sa * zf, sa * yf + ca * zf], axis=1)


def inverse(p: np.ndarray) -> np.ndarray:
    """Joint angles (4, 3) putting the toe centres at ``p`` (4, 3, trunk frame).

    Out-of-reach targets are pulled in to the workspace boundary (knee never
    straight, never folded past the limit) instead of producing NaN.
    """
    r = (p - ABDUCTION_POS).T
    x, y, z = r[0], r[1], r[2]
    zf = -np.sqrt(np.maximum(y * y + z * z, HIP_OFFSET**2 + 0.01) - HIP_OFFSET**2)
    a = np.arctan2(z, y) - np.arctan2(zf, _SIDE_OFFSET)
    a = wrap_angle(a)
    reach2 = np.minimum(np.maximum(x * x + zf * zf, 0.12**2), (L_THIGH + L_SHANK - 1e-3) ** 2)
    cos_k = (reach2 - L_THIGH**2 - L_SHANK**2) / (2 * L_THIGH * L_SHANK)  # within [-1, 1] by the clamp
    k = -np.arccos(cos_k)
    h = np.arctan2(-x, -zf) - np.arctan2(L_SHANK * np.sin(k), L_THIGH + L_SHANK * cos_k)
    out = np.empty((4, 3))
    out[:, 0], out[:, 1], out[:, 2] = a, h, k
    return out


def jacobian(q: np.ndarray) -> np.ndarray:
    """d toe / d q per leg, (4, 3, 3) in the trunk frame (columns: abduction, hip, knee)."""
    a, h, k = q[:, 0], q[:, 1], q[:, 2]
    s1, c1 = np.sin(h), np.cos(h)
    s12, c12 = np.sin(h + k), np.cos(h + k)
    zf = -L_THIGH * c1 - L_SHANK * c12
    yf = SIDE * HIP_OFFSET
    ca, sa = np.cos(a), np.sin(a)
    dxf = np.stack([-L_THIGH * c1 - L_SHANK * c12, -L_SHANK * c12], axis=1)  # d xf / d(h, k)
    dzf = np.stack([L_THIGH * s1 + L_SHANK * s12, L_SHANK * s12], axis=1)
    J = np.zeros((4, 3, 3))
    J[:, 1, 0] = -sa * yf - ca * zf
    J[:, 2, 0] = ca * yf - sa * zf
    J[:, 0, 1:] = dxf
    J[:, 1, 1:] = -sa[:, None] * dzf
    J[:, 2, 1:] = ca[:, None] * dzf
    return J
