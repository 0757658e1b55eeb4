# Distributed database node (paper Sec. VIII). Every field has a working default
# (minequad.db.config.DatabaseConfig); this file shows them. One file per node:
# override node_id / peers per robot, e.g. `--set node_id=robot1`.
node_id: basestation               # the simulator names the basestation radio "basestation"
basestation: basestation           # the only node allowed to set Ack
path: out/db/{node_id}.sqlite      # SQLite, WAL; rows are never erased
synchronous: FULL                  # fsync on every commit: survives power loss, not only a crash
keys_dir: out/keys/{node_id}       # written by `minequad db keys --nodes basestation,robot1,robot2`
sync_rate_hz: 1.0                  # how often each channel samples its link and syncs
server:
  bind: tcp://127.0.0.1:0          # port 0 = ephemeral; on the robots e.g. tcp://0.0.0.0:5600
  max_frame_bytes: 16777216        # larger frames get an error; over twice this, libzmq disconnects
  max_frames: 4096
  max_reply_bytes: 4194304
channel:
  timeout_s: 1.0                   # Lazy Pirate reply timeout
  retries: 3
  list_page: 8192                  # hashes per LIST page
  batch_rows: 1                    # rows per GET: a cut re-sends at most this many rows
  reconnect_ivl_ms: 20
  flush_rows: 512                  # pulled rows commit in transactions of this many rows ...
  flush_bytes: 8388608             # ... or data bytes (a crash loses none: they are pulled again)
  preempt: true                    # a round cut short by the byte budget pulls newer, higher-priority rows first
link:
  kind: heartbeat                  # heartbeat | link_quality (simulator / radio) | always
  up_after: 3                      # hysteresis: good samples in a row before syncing starts
  down_after: 2
  max_rtt_s: 0.25
  up_bandwidth_bps: 1.0e+6         # link_quality: up above this ...
  down_bandwidth_bps: 2.0e+5       # ... down below this
  bandwidth_limit: true            # link_quality: a round moves at most bandwidth x time since the last one
  max_bandwidth_bps: null          # a fixed cap in bit/s for any kind (null: none)
peers: []                          # e.g. [{id: robot1, endpoint: "tcp://10.0.0.11:5600"}]
features:                          # feature name -> translator, priority (higher syncs first)
  artifact: {translator: artifact, priority: 200}
  bluetooth: {translator: bluetooth, priority: 180}
  status: {translator: status, priority: 150}
  mission: {translator: mission, priority: 150}     # state machine state, time limit, turns
  frontier: {translator: frontier, priority: 140}   # frontiers seen, not taken, and the claim
  trail: {translator: trail, priority: 120}         # the drifts walked, for teammates to avoid
  pose_graph: {translator: pose_graph, priority: 100}
  keyframe: {translator: keyframe, priority: 50}
