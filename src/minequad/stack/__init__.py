"""One robot's stack as one process: the on-robot entry point the launch manager runs (Sec. II-B).

:class:`RobotStack` assembles a robot's nodes on any Backend: on the simulator the whole single-robot
mission (mapping, planning, exploration), on the real robot perception only (no mainboard driver);
artifact detection when available; the database writers into the stack's store, forwarded to the
robot's database server; the operator link. :func:`minequad.stack.runner.run` runs it on the backend's
clock until a duration or a stop; ``minequad stack run`` is the CLI.
"""

from minequad.stack.config import StackConfig, StoreConfig
from minequad.stack.stack import RobotStack, sim_backend

__all__ = ["RobotStack", "StackConfig", "StoreConfig", "sim_backend"]
