"""One robot's stack: the composition root and the on-robot process the launch manager runs (Sec. II-B).

:func:`minequad.stack.robot.build_robot` wires one robot's nodes on any Backend (used by ``explore``,
``team`` and ``stack run``); :func:`minequad.stack.loop.run` is the one run loop; :class:`RobotStack`
adds the robot's store and the forwarder to its database server; ``minequad stack run`` is the CLI.
"""

from minequad.stack.config import StoreConfig
from minequad.stack.stack import RobotStack, sim_backend

__all__ = ["RobotStack", "StoreConfig", "sim_backend"]
