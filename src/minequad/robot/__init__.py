"""The Vision 60 in MuJoCo, walking on the commands the real mainboard takes.

Model: ``sim/vision60/vision60.xml`` (12 joints, leg order FL, RL, FR, RR; sensor
sites ``lidar imu tof_left tof_right t265 zed_left zed_right boson``, cameras
``zed_left zed_right boson``, spotlight ``headlight``; geom group 2 visual,
3 collision). Test terrains: :mod:`minequad.robot.arena`.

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
    world.model, world.data                # the MjModel/MjData with every robot (names prefixed)
    world.ground.height(x, y, z_from)      # ground z under a point (static scene only), NaN = hole
    world.time                             # seconds of simulated time

Fidelities: ``dynamic`` (physics at 2 ms, joint impedance in the actuators every
step, trot controller with Raibert footholds and a balance QP) and
``kinematic`` (no physics; trunk follows the twist with lag, slip noise and
acceleration limits, height and attitude from the ground under the feet, legs
animated, rock stops it, falls into holes or off steep ground). Worlds may mix
both. Robots collide with the scene, not with each other.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless by default: dm_control must not reach for a display

from minequad.robot.base import CAMERAS, SITES, CommandError, SimRobot
from minequad.robot.config import RobotConfig
from minequad.robot.world import FIDELITIES, RobotSpec, World

__all__ = ["CAMERAS", "FIDELITIES", "SITES", "CommandError", "RobotConfig", "RobotSpec", "SimRobot", "World"]
