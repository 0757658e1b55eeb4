"""Multi-robot missions: N robots and a basestation in one process on simulated time.

``mission.build(mine_dir, RunConfig, out)`` -> :class:`mission.Team`; ``mission.run(team, seconds)``;
``mission.report(team)``. ``minequad team`` runs it headless.
"""
