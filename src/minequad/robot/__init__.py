"""The Vision 60 in MuJoCo, walking on the commands the real mainboard takes.

Robot models (:mod:`.model`): a :class:`RobotModel` per quadruped in ``MODELS``,
picked by ``RobotConfig.model`` (or ``RobotSpec.model`` per robot). ``vision60``:
``sim/vision60/vision60.xml`` (12 joints, leg order FL, RL, FR, RR; sensor sites
``lidar imu tof_left tof_right t265 zed_left zed_right boson``, cameras
``zed_left zed_right boson``, spotlight ``headlight``; geom group 2 visual,
3 collision; ``scene.xml`` beside it for standalone viewing). Test terrains:
:mod:`minequad.robot.arena`.

API (what SimBackend and the CLI use)::

    from minequad.robot import World, RobotSpec
    from minequad.messages import Mode, Twist

    world = World.terrain("gravel", n_robots=2, fidelity="dynamic", seed=3)
    world = World.mine("/tmp/mine", n_robots=3, fidelity="kinematic")   # minequad.worlds mine dir
    world = World(arena, [RobotSpec("robot1", "dynamic"), RobotSpec("scout", "kinematic")])

    robot = world.robot("robot1")          # also world.robots: dict name -> robot
    robot.set_mode(Mode.WALK)              # SIT, STAND, WALK, ESTOP (latched until another mode)
    robot.command(Twist(0.5, 0.0, 0.2))    # body frame; clamped to vx 1.5, vy 0.5, wz 1.0; smoothed
    world.step(0.05)                       # advance everything by dt seconds
    robot.state()                          # RobotState(stamp, pose, mode, fallen, twist)
    robot.site_pose("lidar")               # world Pose of a sensor site (x = look direction)
    robot.site_velocity("imu")             # (linear, angular) world-frame velocity of a trunk site
    robot.camera_name("zed_left")          # "robot1/zed_left" for mujoco.Renderer
    robot.robot_model                      # its RobotModel: sites, cameras, leg geometry, limits
    world.model, world.data                # the MjModel/MjData with every robot (names prefixed)
    world.ground.height(x, y, z_from)      # ground z under a point (static scene only), NaN = hole
    world.time                             # seconds of simulated time

Fidelities:

- ``dynamic`` (:mod:`.dynamic`): MuJoCo physics at 2 ms; joint impedance
  (kp, kd, feed-forward torque, clamped to 87.5 N m) inside the actuators every
  physics step (500 Hz); trot (0.4 s) with Raibert footholds moved off edges
  (:func:`.gait.choose_foothold`, rays on the static scene), swing arcs clearing
  15 cm, stance forces from a torque- and friction-limited balance QP (OSQP) at
  125 Hz mapped to torques by -J^T f; outer integral loop on the measured twist.
  Falls (tilt > 50 deg or trunk height out of range for 0.1 s) set ``fallen``;
  ``set_mode`` on a fallen robot that lies roughly upright folds its legs and
  stands up; on its side it stays down.
- ``kinematic`` (:mod:`.kinematic`): no physics. The trunk follows the twist
  through a first-order lag, acceleration limits and slip noise; height, roll and
  pitch come from a plane through the ground under the four hips; legs animate
  with the same trot schedule and IK (the trunk bobs and sways); MuJoCo collision
  detection on the trunk and payload boxes rejects motion into rock (sliding along
  it); a foot over a hole, a drop of more than 0.25 m or ground steeper than 30 deg
  topples it (reported in ``fallen``). Internal step <= 0.02 s.

Worlds may mix both. Robots collide with the scene; kinematic robots also block each other (trunk and
payload), dynamic robots collide with kinematic ones but not with other dynamic ones.
Settings: :class:`RobotConfig` (``configs/robot.yaml``). Command line:
``minequad walk`` (:mod:`.cli`); benchmark: ``benchmarks/locomotion.py``.
"""

import importlib
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless by default: dm_control must not reach for a display

# Loaded on first use, so that reading a robot's config (minequad.robot.config) does not import
# dm_control and MuJoCo.
_EXPORTS = {
    **dict.fromkeys(("CommandError", "SimRobot"), "minequad.robot.base"),
    "RobotConfig": "minequad.robot.config",
    **dict.fromkeys(("MODELS", "VISION60", "RobotModel", "robot_model"), "minequad.robot.model"),
    **dict.fromkeys(("FIDELITIES", "RobotSpec", "World"), "minequad.robot.world"),
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
