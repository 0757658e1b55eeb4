# Profile of `minequad team` (a multi-robot mission): a run tree (minequad.runconfig.RunConfig) laid
# over the per-subsystem files (sensors.yaml, robot.yaml, planner.yaml, mapper.yaml, exploration.yaml,
# artifacts.yaml); `--config` and `--set` go over it. Every key is optional; these are the defaults.
team:
  robots:                    # deployed one by one from the staging area (paper Sec. III)
    - {start_delay_s: 0.0, time_limit_s: 240.0, turns: [L, R]}
    - {start_delay_s: 30.0, time_limit_s: 200.0, turns: [R, L]}
    - {start_delay_s: 60.0, time_limit_s: 160.0, turns: []}
  # more robots than listed continue the pattern (same start gap, same time-limit decrease, no turns)
  step_s: 0.02               # lockstep: the world and the robot workers exchange frames and commands this often
sim:
  fidelity: kinematic        # kinematic robots block each other; the start delays keep them apart
  seed: 0
database:
  writers:
    status_rate_hz: 1.0        # status + mission-state rows per robot
    pose_graph_period_s: 5.0   # a changed pose graph at most this often (keyframes go as they finish)
  network:
    sync_rate_hz: 1.0          # every channel samples its link and pulls this often
    synchronous: NORMAL        # SQLite WAL + NORMAL: survives a crash of the process
    robot_to_robot: true       # robots pull from each other too: they relay their teammates' rows
    channel:
      timeout_s: 5.0           # loopback in one process: late (busy machine), never lost
    link:
      kind: link_quality       # the simulator's radio model gates every channel
      up_after: 3
      down_after: 2
      up_bandwidth_bps: 1.0e+6
      down_bandwidth_bps: 2.0e+5
      bandwidth_limit: true    # a sync round moves at most the radio's bandwidth x the simulated time since the last
basestation:
  refresh_s: 5.0             # operator view (and its acks) rebuilt this often
  score_radius_m: 5.0        # SubT: a report scores with a same-type artifact this near
  cloud_voxel_m: 0.25
  reports:                   # the report manager (minequad.basestation.reports)
    policy: ranked           # ranked: merged, by calibrated confidence; every_cluster: the flood (baseline)
    merge_m: 4.0             # clusters of one type this near, from any robot: one artifact
    submit_confidence: 0.5   # submitted at once from this confidence
    floor_confidence: 0.15   # below submit_confidence, the best down to this, at the budget's pace:
    pace_slack: 0.1          #   at most budget x (elapsed fraction + pace_slack) reports by then
    endgame_fraction: 0.15   # the run's last part (9 of 60 min): spend the reports held back
    radius_m: 5.0
    min_detections: 2        # a single detection is no candidate
    # calibration: assets/models/report_confidence.json by default; its Bluetooth model makes each phone
    # heard a candidate cell phone (null: camera detections only)
  command_post:              # url null: DARPA's surrogate on loopback, scored against the mine (--darpa URL)
    url: null
    token_file: null
    budget: null             # the surrogate's reports; null: two per artifact (the virtual circuit's rule)
artifacts:
  enabled: true              # ArtifactNode per robot (stereo + thermal); `--set artifacts=false`: off
operator:
  enabled: false             # true: the operator link per robot (TCP on loopback, radio-gated)
