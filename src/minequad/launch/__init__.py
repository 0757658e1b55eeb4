"""The launch manager (paper Sec. II-B): the robot's subsystems as supervised processes.

:class:`LaunchManager` starts each subsystem of ``configs/launch.yaml`` in its own process group,
restarts it per its policy with backoff, checks readiness (TCP port, heartbeat file), keeps its log,
and stops it with SIGTERM then SIGKILL. ``minequad launch run`` runs it in the foreground (under the
systemd unit ``hardware/systemd/minequad-launch.service`` on the robot) and serves the operator link
for it, so the operator can stop, start and watch each subsystem without being on the robot.
"""

from minequad.launch.config import Backoff, Check, LaunchConfig, Subsystem
from minequad.launch.manager import LaunchManager

__all__ = ["Backoff", "Check", "LaunchConfig", "LaunchManager", "Subsystem"]
