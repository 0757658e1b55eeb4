"""Multi-robot missions: N robots and a basestation on simulated time, in lockstep.

``mission.build(mine_dir, RunConfig, out, workers=...)`` -> :class:`mission.Team`;
``mission.run(team, seconds)``; ``mission.report(team)``. The world steps in this process
(:mod:`.lockstep`), each robot runs in a :class:`.worker.RobotWorker` (this process, its own, or a
Ray actor). ``minequad team`` runs it headless.
"""
