"""The operator link (paper Sec. II-B): commands and telemetry between the basestation and each robot
over TCP, in real time, beside the distributed database.

- :class:`OperatorNode` (robot end, a runtime Node): a TCP server whose queued commands are applied to
  the mission StateMachine at the node's tick, telemetry pushed to subscribed clients, launch-manager
  commands forwarded to a :class:`~minequad.launch.LaunchManager`, an optional radio :class:`LinkGate`;
- :class:`OperatorClient` (basestation end): blocking calls and a telemetry iterator;
- :mod:`~minequad.operator.protocol`: the framed, versioned, authenticated wire format.
"""

from minequad.operator.client import LinkError, OperatorClient, OperatorError
from minequad.operator.config import ConsoleConfig, OperatorConfig, OperatorFile
from minequad.operator.node import LinkGate, OperatorNode

__all__ = [
    "ConsoleConfig",
    "LinkError",
    "LinkGate",
    "OperatorClient",
    "OperatorConfig",
    "OperatorError",
    "OperatorFile",
    "OperatorNode",
]
