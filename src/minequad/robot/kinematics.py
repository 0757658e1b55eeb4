"""Leg kinematics of a three-joint quadruped, vectorised over the four legs.

Leg order front-left, rear-left, front-right, rear-right (rows). Joint order per
leg: abduction (about x), hip (about y, positive swings the thigh back), knee
(about y, negative bends the knee backwards). Positions are toe-sphere centres in
the trunk frame. The geometry (:class:`LegGeometry`) comes from the robot model
(:mod:`minequad.robot.model`); every function takes it as its first argument.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from minequad.geometry import wrap_angle

# (sign of x, sign of y) of each leg's abduction joint: the order the gait and controllers assume
_QUADRANTS = ((1, 1), (-1, 1), (1, -1), (-1, -1))


@dataclass(frozen=True)
class LegGeometry:
    """Where the legs attach and how long they are (m); the arrays below are derived once."""

    abduction: tuple[tuple[float, float, float], ...]  # abduction joints in the trunk frame, leg order
    hip_offset: float  # abduction joint to hip joint, sideways
    thigh: float
    shank: float
    toe_radius: float
    min_reach: float  # hip to toe: the IK never folds the knee tighter than this
    abduction_pos: np.ndarray = field(init=False, repr=False, compare=False)  # (4, 3)
    side: np.ndarray = field(init=False, repr=False, compare=False)  # +1 left, -1 right
    hip_pos: np.ndarray = field(init=False, repr=False, compare=False)  # hip joints, trunk frame (4, 3)
    side_offset: np.ndarray = field(init=False, repr=False, compare=False)  # side * hip_offset

    def __post_init__(self) -> None:
        pos = np.array(self.abduction, dtype=float)
        if pos.shape != (4, 3):
            raise ValueError(f"leg geometry: four abduction positions (x, y, z) expected, got {pos.shape}")
        if not np.array_equal(np.sign(pos[:, :2]), np.array(_QUADRANTS, dtype=float)):
            raise ValueError("leg geometry: abduction joints must be ordered front-left, rear-left, "
                             f"front-right, rear-right, got {self.abduction}")
        if not 0 < self.min_reach < self.thigh + self.shank:
            raise ValueError(f"leg geometry: min_reach {self.min_reach} not within (0, thigh + shank)")
        side = np.array([float(sy) for _, sy in _QUADRANTS])
        object.__setattr__(self, "abduction_pos", pos)
        object.__setattr__(self, "side", side)
        object.__setattr__(self, "hip_pos", pos + np.stack([np.zeros(4), side * self.hip_offset, np.zeros(4)],
                                                            axis=1))
        object.__setattr__(self, "side_offset", side * self.hip_offset)
        for a in (self.abduction_pos, self.side, self.hip_pos, self.side_offset):
            a.flags.writeable = False  # shared by every robot of the model

    @property
    def reach(self) -> float:
        """Longest hip-to-toe distance the IK uses (knee never quite straight)."""
        return self.thigh + self.shank - 1e-3


def nominal_feet(legs: LegGeometry, height: float) -> np.ndarray:
    """Toe centres under the hips for a trunk ``height`` above the ground (trunk frame)."""
    p = legs.hip_pos.copy()
    p[:, 2] = -(height - legs.toe_radius)
    return p


def forward(legs: LegGeometry, q: np.ndarray) -> np.ndarray:
    """Toe centres (4, 3) in the trunk frame for joint angles ``q`` (4, 3)."""
    a, h, k = q[:, 0], q[:, 1], q[:, 2]
    xf = -legs.thigh * np.sin(h) - legs.shank * np.sin(h + k)
    zf = -legs.thigh * np.cos(h) - legs.shank * np.cos(h + k)
    yf = legs.side_offset
    ca, sa = np.cos(a), np.sin(a)
    return legs.abduction_pos + np.stack([xf, ca * yf - sa * zf, sa * yf + ca * zf], axis=1)


def inverse(legs: LegGeometry, p: np.ndarray) -> np.ndarray:
    """Joint angles (4, 3) putting the toe centres at ``p`` (4, 3, trunk frame).

    Out-of-reach targets are pulled in to the workspace boundary (knee never
    straight, never folded past the limit) instead of producing NaN.
    """
    l1, l2, off = legs.thigh, legs.shank, legs.hip_offset
    r = (p - legs.abduction_pos).T
    x, y, z = r[0], r[1], r[2]
    zf = -np.sqrt(np.maximum(y * y + z * z, off**2 + 0.01) - off**2)
    a = np.arctan2(z, y) - np.arctan2(zf, legs.side_offset)
    a = wrap_angle(a)
    reach2 = np.minimum(np.maximum(x * x + zf * zf, legs.min_reach**2), legs.reach**2)
    cos_k = (reach2 - l1**2 - l2**2) / (2 * l1 * l2)  # within [-1, 1] by the clamp
    k = -np.arccos(cos_k)
    h = np.arctan2(-x, -zf) - np.arctan2(l2 * np.sin(k), l1 + l2 * cos_k)
    out = np.empty((4, 3))
    out[:, 0], out[:, 1], out[:, 2] = a, h, k
    return out


def jacobian(legs: LegGeometry, q: np.ndarray) -> np.ndarray:
    """d toe / d q per leg, (4, 3, 3) in the trunk frame (columns: abduction, hip, knee)."""
    l1, l2 = legs.thigh, legs.shank
    a, h, k = q[:, 0], q[:, 1], q[:, 2]
    s1, c1 = np.sin(h), np.cos(h)
    s12, c12 = np.sin(h + k), np.cos(h + k)
    zf = -l1 * c1 - l2 * c12
    yf = legs.side_offset
    ca, sa = np.cos(a), np.sin(a)
    dxf = np.stack([-l1 * c1 - l2 * c12, -l2 * c12], axis=1)  # d xf / d(h, k)
    dzf = np.stack([l1 * s1 + l2 * s12, l2 * s12], axis=1)
    J = np.zeros((4, 3, 3))
    J[:, 1, 0] = -sa * yf - ca * zf
    J[:, 2, 0] = ca * yf - sa * zf
    J[:, 0, 1:] = dxf
    J[:, 1, 1:] = -sa[:, None] * dzf
    J[:, 2, 1:] = ca[:, None] * dzf
    return J
