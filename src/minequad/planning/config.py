"""PlannerConfig: every parameter of paper Sec. V under the paper's names."""

from __future__ import annotations

import math

import pydantic

from minequad.config import BaseConfig


class PlannerConfig(BaseConfig):
    """Terrain mapping (eq. 1-2), costmap (eq. 3-4), C-space (eq. 5), planner (eq. 6), control.

    Lengths in metres, angles in radians, the local map is robot-centred (x forward, y left),
    ``window`` cells a side at ``cell`` metres.
    """

    # --- local map geometry ---
    cell: float = pydantic.Field(0.1, gt=0, description="grid cell size [m]")
    window: int = pydantic.Field(160, ge=16, description="cells per side of the robot-centred map")
    headings: int = pydantic.Field(32, ge=4, description="number of C-space headings theta")

    # --- height map, eq. (1)-(2) ---
    T_z: float = pydantic.Field(0.1, gt=0, description="half width of the z indicator |p_z - z| < T_z [m]")
    T_d: float = pydantic.Field(0.2, gt=0, description="xy radius of the points a cell uses [m]")
    T_f: float = pydantic.Field(250.0, gt=0, description="d_z must exceed T_f [1/m^2]: filters sparse points")
    dz: float = pydantic.Field(
        0.1, gt=0, description="spacing of the z grid the argmin of eq. 2 runs over [m]")
    z_lo: float = pydantic.Field(-1.5, description="lowest z of the grid, levelled body frame [m]")
    z_hi: float = pydantic.Field(1.0, description="highest z of the grid, levelled body frame [m]")
    d_eps: float = pydantic.Field(0.005, gt=0, description="floor on d_i in 1/d_i^2 (point at a cell centre)")
    max_range: float = pydantic.Field(
        12.0, gt=0, description="sensor points farther than this are dropped [m]")
    tof_stride: int = pydantic.Field(
        3, ge=1, description="use every n-th ToF pixel each way: 224x171 px at ~1 cm is finer than the grid")

    # --- costmap, eq. (3)-(4) ---
    propagate_linear: bool = pydantic.Field(
        True, description="eq. 3 resampling: bilinear carrying a known weight (True) or nearest (False)")
    blind_radius: float = pydantic.Field(
        1.0, ge=0, description="unknown cells this near count as flat [m], 0 = off (cspace.fill_blind)")

    # --- configuration space, eq. (5) ---
    length: float = pydantic.Field(0.9, gt=0, description="robot rectangle along x [m]")
    width: float = pydantic.Field(0.5, gt=0, description="robot rectangle along y [m]")
    cspace_device: str = pydantic.Field(
        "cpu", pattern=r"^(cpu|cuda(:\d+)?)$", description="cpu: OpenCV; cuda[:N]: torch on that GPU, same C")
    blur_sigma: float = pydantic.Field(
        1.5, ge=0, description="1-D Gaussian blur across the robot's y axis [cells]")

    # --- planner, eq. (6) ---
    L_theta: float = pydantic.Field(0.3, ge=0, description="rotation cost per radian")
    L_xy: float = pydantic.Field(1.0, gt=0, description="distance cost per metre")
    L_G: float = pydantic.Field(0.1, ge=0, description="traversability cost: L_G log C per metre")
    L_s: float = pydantic.Field(1.0, ge=0, description="sidestep cost per step, times angle^2")
    L_b: float = pydantic.Field(5.0, ge=0, description="reversal cost per metre backwards")
    L_D: float = pydantic.Field(2.0, ge=0, description="direction cost weight")
    C_min: float = pydantic.Field(
        0.01, gt=0, description="C is floored here inside log C (flat floor: log 0)")
    cost_threshold: float = pydantic.Field(
        1.0, gt=0, description="admissible: never a C-space cell above this")
    goal_distance: float = pydantic.Field(3.0, gt=0, description="search ends this far along d_des [m]")
    max_cost_per_m: float = pydantic.Field(
        4.0, gt=0, description="a best path dearer than this per metre of goal_distance is 'cost too high'")

    # --- control ---
    v_lin: float = pydantic.Field(0.6, gt=0, description="time parametrisation linear speed [m/s]")
    v_ang: float = pydantic.Field(0.6, gt=0, description="time parametrisation angular speed [rad/s]")
    K_xy: float = pydantic.Field(1.5, gt=0, description="proportional gain on position [1/s]")
    K_theta: float = pydantic.Field(1.5, gt=0, description="proportional gain on heading [1/s]")
    lookahead: float = pydantic.Field(
        0.67, ge=0, description="tau is read this far ahead of now [s]; 1/K makes the P-loop reach v_lin")
    vx_max: float = pydantic.Field(1.5, gt=0)
    vx_min: float = pydantic.Field(-0.5, le=0)
    vy_max: float = pydantic.Field(0.5, gt=0)
    wz_max: float = pydantic.Field(1.0, gt=0)
    rate_hz: float = pydantic.Field(10.0, gt=0, description="replanning rate")
    control_hz: float = pydantic.Field(50.0, gt=0, description="P-controller rate")

    @pydantic.model_validator(mode="after")
    def _check(self) -> PlannerConfig:
        if self.z_hi <= self.z_lo + 2 * self.dz:
            raise ValueError("z_hi must be above z_lo by more than two dz")
        if self.L_xy + self.L_G * math.log(self.C_min) <= 0:
            raise ValueError("L_xy + L_G*log(C_min) must be positive: Dijkstra needs positive step costs")
        if self.cost_threshold < self.C_min:
            raise ValueError("cost_threshold must be >= C_min")
        return self

    @property
    def nz(self) -> int:
        return int(math.floor((self.z_hi - self.z_lo) / self.dz + 1e-9)) + 1
