# Operator link (paper Sec. II-B): commands and telemetry over TCP between the basestation and each
# robot, beside the distributed database. Every field has a working default
# (minequad.operator.config.OperatorFile); this file shows them.
robot:                               # the robot's end (OperatorNode); also `operator:` in launch.yaml
  bind: 127.0.0.1:0                  # port 0 = ephemeral; on the robots e.g. 0.0.0.0:7300
  token: null                        # serving beyond loopback needs a shared token:
  token_file: null                   #   `minequad operator token --out out/keys/operator.token`
  rate_hz: 20.0                      # node tick: queued commands are applied (and replied to) at this rate
  telemetry_max_hz: 20.0             # fastest telemetry a client may subscribe to
  max_frame_bytes: 65536             # a longer frame gets a frame_too_large error reply
  max_clients: 16
  max_outbuf_bytes: 1048576          # a client this far behind gets no telemetry until it catches up
  auth_timeout_s: 3.0                # connections that do not authenticate in time are closed
  max_preauth_per_host: 4            # unauthenticated connections per address (a new one replaces the oldest)
  link_peer: basestation             # LinkGate: the radio peer whose link gates commands in simulation
basestation:                         # the basestation's end (`minequad operator ...`)
  robots: {}                         # e.g. {robot1: "10.0.0.11:7300", robot2: "10.0.0.12:7300"}
  token_file: null                   # the same token file as the robots
  timeout_s: 3.0                     # connect and reply timeout
  watch_hz: 2.0                      # telemetry rate of `minequad operator watch`
