# One robot's mission (the `mission` section of minequad.runconfig.RunConfig). Every key is optional; these are the
# defaults. Planner and mapper sections take the keys of configs for minequad.planning / minequad.mapping.
exploration:
  rate_hz: 10.0                # one update per LiDAR sweep
  detection:
    threshold_m: 10.0          # depth panorama threshold: farther is tunnel (beyond the staging chamber)
    min_area_px: 150           # smallest connected component of far returns (64x1024 image)
    min_width_deg: 4.0
    elevation_deg: [-10.0, 17.0] # beams used (elevation, deg): lower ones see the floor within ~3.5 m
  tracking:
    init_sigma_deg: 20.0
    meas_sigma_deg: 6.0
    process_sigma_deg_per_sqrt_s: 6.0
    gate_sigmas: 3.0           # associate when the centroid is within the bearing uncertainty
    frontier_sigma_deg: 5.0    # "new frontier" when the track's sigma drops below this
    max_age_s: 1.0
  backtrack:
    horizon_s: 60.0
    min_dist_m: 2.0
    max_dist_m: 20.0
    gate_deg: 25.0
  behaviour:
    turn_min_deg: 40.0         # a tunnel is on the left/right between these relative bearings
    turn_max_deg: 140.0
    blocked_cycles: 5          # planner "cost too high" in a row marks the frontier untraversable
    settle_s: 1.5              # ... counted from this long after a new direction (the costmap fills in)
    untraversable_gate_deg: 30.0
    untraversable_radius_m: 6.0
    junction_merge_m: 8.0
    start_radius_m: 6.0        # no junction decisions this near the start (the staging area is open)
    junction_persist_s: 0.5    # both tunnels of a junction tracked this long before a turn pops
    junction_sep_deg: 45.0     # ... and at least this far apart
    fork_min_deg: 30.0         # at a fork, the outer branch this far to a side counts as that side
  return_to_base:
    reach_m: 2.5
    base_radius_m: 2.0
    follow_tunnel_deg: 35.0
    breadcrumb_m: 2.0
    mapper_timeout_s: 2.0
  # Beyond the paper: out of local choices the robot walks the keyframe graph to the nearest frontier
  # it saw and did not take (false: it returns, as in the paper); it returns when the way home would
  # outlast its time limit; teammates share frontiers, claims and trails through the database.
  global_frontiers: true
  time_aware_return: true
  team_frontiers: true
  frontiers:
    persist_s: 1.0             # a track kept this long, not followed, becomes a frontier
    lookahead_m: 8.0           # its point: this far into the tunnel from where it was last seen
    merge_m: 5.0               # a new one this near an open one (and within merge_deg) is that one
    merge_deg: 45.0
    cover_m: 4.0               # a trail point (own or a teammate's) this near covers it
    trail_m: 1.0               # trail point spacing
    trail_chunk: 25            # trail points per database row
    min_speed_mps: 0.3         # the way home: measured mean speed, at least this,
    return_factor: 1.15        # ... times this,
    return_margin_s: 10.0      # ... plus this
    explore_min_s: 20.0        # a frontier is chosen only with this much exploring left there
    goal_reach_m: 1.5          # at a frontier: this near the walked place (keyframe) nearest it,
    arrive_wait_s: 8.0         # ... then toward it: a tunnel that way in the LiDAR within this, or it is given up
    refused_cycles: 15         # planner refusals in a row on the way: untraversable
    progress_s: 40.0           # no 2 m of progress this long on the way: unreachable
    team_rate_hz: 1.0
  recovery:                    # after a fall (the mainboard's fall flag): the mission state does not change
    settle_s: 1.0              # lie still this long, then stand up (Mode.STAND)
    retry_s: 4.0               # still down: stand up again after this (on its side it may never get up)
    stand_s: 2.0               # up: stand this long, then the mission's mode again
mapping: true
go_at_s: 1.0
linger_s: 1.0
sample_s: 0.5
record_scan_s: 1.0
explored_range_m: 30.0
success_radius_m: 3.0
