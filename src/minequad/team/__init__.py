"""Multi-robot missions: N robot stacks and a basestation in one process on simulated time.

``mission.build(mine_dir, TeamConfig, out)`` -> :class:`mission.Team`; ``mission.run(team, seconds)``;
``mission.report(team)``. ``minequad team`` runs it headless.
"""
