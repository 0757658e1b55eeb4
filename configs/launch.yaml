# Launch manager (paper Sec. II-B): the robot's subsystems, each a supervised process that the
# operator can stop, start and watch over the operator link. `minequad launch run --config
# configs/launch.yaml --set robot=robot1` (under hardware/systemd/minequad-launch.service on the robot).
# Every field has a working default (minequad.launch.config.LaunchConfig). Relative paths (log_dir,
# cwd, configs/... in commands) are from the manager's working directory, the deployment with the
# robot's own config copies (WorkingDirectory=/opt/minequad in the unit). Per subsystem:
#   command: argv; a bare program is looked up in the venv's bin, then PATH; '{python}' is the
#            launch manager's interpreter; '{robot}' is replaced by the robot's name (also in env, cwd)
#   restart: always | on-failure | never       backoff: initial_s * factor^n, at most max_s
#   check:   tcp_port (ready once it accepts) and/or heartbeat_file (healthy while touched within
#            heartbeat_max_age_s); restart_after_s restarts a subsystem unhealthy that long
#   stop_timeout_s: SIGTERM to the process group, SIGKILL after this
robot: robot1
log_dir: out/launch/{robot}          # <name>.log per subsystem (rotated to .1 past log_max_bytes)
log_lines: 200                       # last lines kept in memory (shown by `minequad operator subsystems`)
log_max_bytes: 8388608
poll_hz: 10.0
operator:                            # the operator link served for the launch manager
  bind: 127.0.0.1:0                  # on the robot: 0.0.0.0:7300 with token_file set (the systemd unit)
  token_file: null
subsystems:
  # The robot's distributed-database node (paper Sec. VIII): server + sync channels to its peers.
  # Needs its CurveZMQ keys in keys_dir (`minequad db keys --nodes basestation,robot1,...`); until
  # they are there it fails at start and is retried with backoff (see its log).
  - name: database
    command: [minequad, db, serve, --config, configs/database.yaml,
              --set, "node_id={robot}", --set, "server.bind=tcp://0.0.0.0:5600"]
    restart: always
    backoff: {initial_s: 1.0, factor: 2.0, max_s: 30.0, reset_after_s: 30.0}
    check: {tcp_port: 5600}
    stop_timeout_s: 5.0
  # The robot's stack (minequad.stack): sensors (HardwareBackend), atlas mapper, artifact detection,
  # database writers and the robot's operator link, on the wall clock. The Vision 60 mainboard
  # protocol is not public, so on the real robot it runs perception-only and says so in its status
  # rows and telemetry. Its rows go into out/stack/{robot}.sqlite first, then to the database
  # subsystem above over CurveZMQ (its own key; retried while that is down or restarting). Ready once
  # its operator link accepts; the basestation commands the robot there (same token as the manager).
  - name: stack
    command: [minequad, stack, run, --backend, hardware, --hardware-config, configs/hardware.yaml,
              --config, configs/stack.yaml, --robot, "{robot}",
              --db, "out/stack/{robot}.sqlite", --keys, "out/keys/{robot}",
              --db-server, "tcp://127.0.0.1:5600",
              --operator-bind, "0.0.0.0:7301", --operator-token-file, /etc/minequad/operator.token]
    restart: always
    backoff: {initial_s: 2.0, factor: 2.0, max_s: 30.0, reset_after_s: 60.0}
    check: {tcp_port: 7301, ready_timeout_s: 60.0}   # device start-up (sensor metadata) comes first
    stop_timeout_s: 10.0             # SIGTERM: the writers flush, the store closes, then it exits 0
