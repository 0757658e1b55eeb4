"""Robot settings: command limits, gait, controller gains, kinematic-fidelity model, fall rules."""

from __future__ import annotations

import pydantic

from minequad.config import BaseConfig
from minequad.resources import config_path

CONFIG_YAML = config_path("robot.yaml")


class LimitsConfig(BaseConfig):
    """What the mainboard accepts (Vision 60): larger commands are clamped."""

    vx: float = pydantic.Field(1.5, gt=0, description="m/s, forward and backward")
    vy: float = pydantic.Field(0.5, gt=0, description="m/s, sideways")
    wz: float = pydantic.Field(1.0, gt=0, description="rad/s, yaw rate")
    accel_xy: float = pydantic.Field(1.0, gt=0, description="m/s^2, command smoothing")
    accel_wz: float = pydantic.Field(2.0, gt=0, description="rad/s^2, command smoothing")
    joint_speed: float = pydantic.Field(30.0, gt=0, description="rad/s, commanded joint speed cap")


class GaitConfig(BaseConfig):
    period: float = pydantic.Field(0.4, ge=0.3, le=0.6, description="s, one trot cycle")
    duty: float = pydantic.Field(0.5, gt=0.3, lt=0.8, description="stance fraction of a cycle")
    swing_height: float = pydantic.Field(0.15, ge=0.05, le=0.2, description="m, toe clearance")
    stand_height: float = pydantic.Field(0.47, ge=0.35, le=0.6, description="m, trunk (hip) height")
    sit_height: float = pydantic.Field(0.2, description="m, trunk height when sitting")
    raibert_gain: float = pydantic.Field(0.15, ge=0, description="s, foot placement feedback on velocity")
    mode_ramp: float = pydantic.Field(1.2, gt=0, description="s, sit <-> stand transition")
    # an emergency stop folds the legs at once: the robot is down within half a second of the command
    estop_ramp: float = pydantic.Field(0.3, gt=0, description="s, stand -> sit on ESTOP")


class DynamicConfig(BaseConfig):
    """Dynamic fidelity: MuJoCo physics + trot controller with a balance QP."""

    physics_dt: float = pydantic.Field(0.002, gt=0, le=0.005, description="s; joint PD runs every step")
    control_every: int = pydantic.Field(4, ge=1, description="physics steps per leg-control update (125 Hz)")
    qp_every: int = pydantic.Field(4, ge=1, description="physics steps per balance QP solve")
    kp_stance: float = 40.0
    kd_stance: float = 1.5
    kp_swing: float = 60.0
    kd_swing: float = 1.5
    kp_sit: float = 80.0
    kd_sit: float = 3.0
    kp_pos: list[float] = [0.0, 0.0, 400.0]  # body position PD (world), N/m per kg... scaled by mass
    kd_vel: list[float] = [6.0, 6.0, 40.0]
    kp_rot: list[float] = [300.0, 300.0, 150.0]
    kd_rot: list[float] = [30.0, 30.0, 30.0]
    mu: float = pydantic.Field(0.4, gt=0, description="friction the QP assumes (wet rock, mud: keep it low)")
    fz_max: float = pydantic.Field(800.0, gt=0, description="N per foot")
    tau_ff_max: float = pydantic.Field(87.5, gt=0, description="N m of feed-forward per joint, at most the "
                                       "model's torque limit (the rest is left to the joint PD)")
    twist_ki: float = pydantic.Field(1.0, ge=0, description="outer loop: integral gain on twist error")
    open_loop: bool = pydantic.Field(False, description="baseline: no outer twist loop, no Raibert feedback")


class KinematicConfig(BaseConfig):
    """Kinematic fidelity: the base follows the command, legs animate, the ground carries it."""

    dt: float = pydantic.Field(0.02, gt=0, le=0.1, description="s, largest internal step")
    lag: float = pydantic.Field(0.15, gt=0, description="s, first-order lag of the base twist")
    slip_std: float = pydantic.Field(0.03, ge=0, description="relative velocity noise (foot slip)")
    yaw_slip_std: float = pydantic.Field(0.02, ge=0, description="rad/s yaw-rate noise")
    slip_tau: float = pydantic.Field(0.3, gt=0, description="s, correlation time of the slip noise")
    slip_smooth: float = pydantic.Field(0.1, gt=0, description="s, low-pass on the slip (bounds its rate)")
    max_slope_deg: float = pydantic.Field(30.0, gt=0, description="ground steeper than this topples it")
    max_step: float = pydantic.Field(0.25, gt=0, description="m, foot height differences beyond this fall")


class FallConfig(BaseConfig):
    tilt_deg: float = pydantic.Field(50.0, gt=0, lt=180, description="roll or pitch beyond this is a fall")
    min_height: float = pydantic.Field(0.12, description="m, trunk centre above the ground")
    max_height: float = pydantic.Field(1.2, description="m, above the ground (dropped into a hole)")
    hold: float = pydantic.Field(0.1, ge=0, description="s the condition must persist")


class RobotConfig(BaseConfig):
    model: str = pydantic.Field("vision60", description="robot model (minequad.robot.model.MODELS)")
    limits: LimitsConfig = LimitsConfig()
    gait: GaitConfig = GaitConfig()
    dynamic: DynamicConfig = DynamicConfig()
    kinematic: KinematicConfig = KinematicConfig()
    fall: FallConfig = FallConfig()

    @pydantic.field_validator("model")
    @classmethod
    def _known_model(cls, name: str) -> str:
        from minequad.robot.model import MODELS  # the registry imports this module

        if name not in MODELS:
            raise ValueError(f"unknown robot model {name!r} (known: {', '.join(MODELS)})")
        return name
