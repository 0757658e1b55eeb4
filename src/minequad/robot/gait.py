"""Trot timing, Raibert foot placement and swing trajectories, shared by both fidelities."""

from __future__ import annotations

import numpy as np

GRAVITY = 9.81
# FL and RR step together, then RL and FR (leg order FL, RL, FR, RR).
TROT_OFFSETS = np.array([0.0, 0.5, 0.5, 0.0])


def leg_phases(t: float, period: float) -> np.ndarray:
    """Phase in [0, 1) of each leg at gait time ``t``; stance while phase < duty."""
    return (t / period + TROT_OFFSETS) % 1.0


def swing_progress(phase: np.ndarray, duty: float) -> np.ndarray:
    """0 at lift-off, 1 at touch-down (meaningful for swing legs only)."""
    return np.minimum(np.maximum((phase - duty) / (1.0 - duty), 0.0), 1.0)


def smoothstep(s: np.ndarray) -> np.ndarray:
    return s * s * (3.0 - 2.0 * s)


def swing_point(p0: np.ndarray, p1: np.ndarray, s: np.ndarray, clearance: float) -> np.ndarray:
    """Toe position along a swing from ``p0`` to ``p1`` (n, 3) at progress ``s`` (n,).

    Horizontal motion eases in and out; the toe rises to ``clearance`` above the
    higher of the two ends by mid-swing, then descends onto the foothold.
    """
    s = np.asarray(s)[:, None]
    xy = p0[:, :2] + (p1[:, :2] - p0[:, :2]) * smoothstep(np.clip(1.4 * s - 0.2, 0.0, 1.0))
    top = np.maximum(p0[:, 2], p1[:, 2])[:, None] + clearance
    up = p0[:, 2:3] + (top - p0[:, 2:3]) * smoothstep(np.clip(2 * s, 0.0, 1.0))
    down = top + (p1[:, 2:3] - top) * smoothstep(np.clip(2 * s - 1, 0.0, 1.0))
    z = np.where(s < 0.5, up, down)
    return np.concatenate([xy, z], axis=1)


def raibert_foothold(hip_xy: np.ndarray, v_des: np.ndarray, v_meas: np.ndarray, wz_des: float,
                     t_stance: float, height: float, gain: float) -> np.ndarray:
    """Horizontal foothold (n, 2) for hips that will be at ``hip_xy`` at touch-down.

    Symmetric stance about the hip (half a stance at the commanded velocity),
    plus Raibert's velocity-error feedback and the centripetal correction.
    """
    centripetal = 0.5 * np.sqrt(height / GRAVITY) * wz_des * np.array([v_des[1], -v_des[0]])  # v x w
    return hip_xy + 0.5 * t_stance * v_des + gain * (v_meas - v_des) + centripetal


_PROBES = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
_SHIFTS = (0.0, 0.05, -0.05, 0.1, -0.1, 0.15, -0.15)
# under the shank, behind the toe (the knee points backwards): (distance, rise the shank clears)
_SHIN_PROBES = ((0.04, 0.033), (0.08, 0.051), (0.12, 0.069))


def choose_foothold(height, xy: np.ndarray, heading: np.ndarray, z_from: float, probe: float = 0.035,
                    tolerance: float = 0.02) -> tuple[np.ndarray, float]:
    """Move a nominal foothold off edges (rail ties, rut rims, rocks) onto locally flat ground.

    ``height(x, y, z_from)`` is the terrain height (NaN where there is none). The toe needs
    the ground within ``probe`` of its centre to be level to ``tolerance``; the nearest such
    spot along the walking direction (``heading``, unit xy) is taken, else the nominal one.
    The ground behind the toe must stay under the shank's line (it leans back at up to
    ~60 deg from vertical) or the shank would rest on it. Returns the foothold xy and the ground height there.
    """
    lateral = np.array([-heading[1], heading[0]])
    frame = np.stack([heading, lateral])
    offsets = probe * (_PROBES @ frame)
    nominal = None
    for shift in _SHIFTS:
        c = xy + shift * heading
        zc = height(c[0], c[1], z_from)
        if nominal is None:
            nominal = (c, zc)
        if not np.isfinite(zc):
            continue
        zs = [height(c[0] + o[0], c[1] + o[1], z_from) for o in offsets]
        if not all(np.isfinite(z) and abs(z - zc) <= tolerance for z in zs):
            continue
        shin = [(height(c[0] - b * heading[0], c[1] - b * heading[1], z_from), rise)
                for b, rise in _SHIN_PROBES]
        if all(not np.isfinite(z) or z - zc <= rise for z, rise in shin):
            return c, zc
    return nominal
