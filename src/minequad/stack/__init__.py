"""One robot's stack: the composition root and the on-robot process the launch manager runs (Sec. II-B).

:func:`minequad.stack.robot.build_robot` wires one robot's nodes on any Backend (used by ``explore``,
``team`` and ``stack run``); :func:`minequad.stack.loop.run` is the one run loop;
:class:`minequad.stack.stack.RobotStack` adds the robot's store and the forwarder to its database
server; ``minequad stack run`` is the CLI.
"""
