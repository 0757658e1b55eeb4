# Profile of `minequad stack run` (one robot's stack as one process): a run tree
# (minequad.runconfig.RunConfig) laid over the per-subsystem files (sensors.yaml, robot.yaml,
# planner.yaml, mapper.yaml, exploration.yaml, artifacts.yaml); `--config` and `--set` go over it.
# `--backend sim --mine DIR` or `--backend hardware --hardware-config configs/hardware.yaml`; the
# launch manager runs it as the `stack` subsystem (configs/launch.yaml). On a robot the stack cannot
# move, only mission.mapping and mission.mapper apply of the mission section.
stack:
  robot: robot1               # its database table and Bus topics (--robot)
  time_limit_s: 600.0         # exploration time before returning to base (the operator's go may set it)
  turns: []                   # turn specification, e.g. [L, R] (the operator may set it before go)
  auto_go_s: null             # go by itself this long after start; null: wait for the operator's go
  step_s: 0.1                 # the run loop checks for SIGTERM this often
artifacts:
  enabled: true               # ArtifactNode, if minequad.artifacts and its checkpoint are there
database:
  writers:
    status_rate_hz: 1.0       # status + mission rows
    pose_graph_period_s: 5.0  # a pose_graph row at most this often, when it changed
  store:
    path: out/stack/{robot}.sqlite   # the stack's own store (--db); rows are never erased
    basestation: basestation
    synchronous: FULL         # fsync per row (power-cut safe); NORMAL: crash-safe only, no fsync wait
    server: null              # the robot's `minequad db serve` endpoint to forward rows to (--db-server)
    keys_dir: out/keys/{robot}  # the robot's CurveZMQ keys (--keys), needed with server
    forward_rate_hz: 1.0
    forward_batch_bytes: 4194304
    retry_after_s: 2.0        # server unreachable: rows wait in the store, sent after this
    channel: {timeout_s: 0.5, retries: 1}
    pull_min_priority: 120    # teammates' rows this important come back from the server (null: push only)
    pull_budget_s: 0.1        # the most one pull may take on the stack's executor
operator:                     # always on for the stack: the basestation's commands
  bind: 127.0.0.1:0           # --operator-bind; beyond loopback it needs token_file
  token_file: null
  rate_hz: 20.0
sim:
  seed: 0
  fidelity: kinematic
