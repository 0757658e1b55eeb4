# The real robot (minequad.backends.hardware.HardwareConfig): `minequad hardware check --config
# configs/hardware.yaml` probes every device below. Every key is optional; these are the defaults.
# Relative paths are relative to this file. Bring-up, addresses and udev names: hardware/README.md.
robot: robot1
# A node subscribing to a stream with no driver (pico flexx ToF, T265 odom, Boson thermal, Rajant link)
# or from a switched-off device: error (the default) stops it with the missing driver's name; warn logs
# that and delivers nothing, for nodes that cope without the stream (the mapper runs without odom).
missing_streams: error
ouster:                       # Ouster OS-1 64, legacy UDP packet format (udp_profile_lidar LEGACY)
  enabled: true
  host: 192.168.50.2          # the sensor's static address (hardware/network/ouster.md)
  metadata: null              # a saved metadata JSON file; null: ask the sensor (api below)
  api: http                   # http: GET /api/v1/sensor/metadata (FW 2.x); tcp: text commands (FW 1.x)
  http_port: 80
  tcp_port: 7501
  bind: 0.0.0.0               # the sensor's udp_dest must be this computer
  lidar_port: 7502
  imu_port: 7503
  min_valid_fraction: 0.5     # sweeps with fewer valid columns are dropped (e.g. the first, partial one)
  timeout_s: 5.0              # first packet at start-up; longest silence while running
hc05:                         # HC-05 in command mode on an FT232RL USB-serial adapter
  enabled: true
  device: /dev/minequad-hc05  # udev symlink (hardware/udev/99-minequad.rules)
  baudrate: 38400             # the HC-05 command-mode rate
  max_devices: 9              # AT+INQM=1,<max_devices>,<inquiry_units>
  inquiry_units: 2            # inquiry length in 1.28 s units: one BluetoothScan every ~2.6 s
  timeout_s: 2.0
zed:                          # ZED Mini as a UVC camera (no ZED SDK), left|right side by side
  enabled: true
  device: /dev/minequad-zed   # V4L2 device (udev symlink), a camera index, or a side-by-side video file
  calibration: /etc/minequad/zed/SN.conf   # the camera's factory SN<serial>.conf from Stereolabs
  stereo:                     # the simulator's StereoConfig: rate, resolution and SGBM parameters
    enabled: true             # false also switches the camera off
    rate_hz: 5.0
    resolution: 672x376
    depth: true
    pixel_noise_std: 1.0      # the camera's own noise, used by the texture gate (nothing is added)
    min_depth_m: 0.1
    min_match_depth_m: 0.3
    max_depth_m: 15.0
    block_size: 7
    uniqueness_ratio: 10
    min_texture: 1.5
    depth_size: null          # [W, H] to match depth at; [336, 192], the artifact network's, is 4x cheaper
  timeout_s: 5.0
# The Vision 60 mainboard over MBLink (MAVLink 2 on UDP): body twist, sit/stand/walk, ESTOP,
# telemetry (attitude, body velocity, mode, estop, battery). Before commanding: stop Ghost's own
# `ghost` service on the Xavier and set the RC remote to "MAVLink commands". Off: perception only.
mainboard:
  enabled: true
  host: 192.168.168.5         # the mainboard
  command_port: 14999
  bind: 0.0.0.0               # telemetry arrives here, sent to 192.168.168.<upstream_address>
  telemetry_port: 15000
  upstream_address: 105       # this computer's last octet (the Xavier is 192.168.168.105)
  loop_delay: 10              # UPST_LOOP_DELAY: telemetry at about 1000/n Hz
  twist_rate_hz: 20.0         # the mainboard stops after ~1 s without a twist; >= 10 Hz
  twist_timeout_s: 0.3        # a twist the stack has not renewed for this long is sent as zero
  stand_period_s: 0.3         # STAND repeated this often until the robot is up, then WALK
  param_tries: 10             # PARAM_SET, read back with PARAM_REQUEST_READ, this many times at most
  param_timeout_s: 0.3
  max_tilt_deg: 60.0          # roll or pitch beyond this: fallen
  timeout_s: 3.0              # first telemetry at start-up; longest silence while running
  messages:                   # Ghost's 2021 MBLink; a robot whose firmware differs overrides these
    system: 1                 # our system / component ids (Ghost's client sends as 1 / 0)
    component: 0
    target_system: 1
    target_component: 0
    telemetry_system: 1       # telemetry is accepted only from 1 / 1
    telemetry_component: 1
    action_field: 12          # SET_MODE base_mode of the behaviour; its values:
    sit: 0
    stand: 1
    walk: 2
    estop_field: null         # SET_MODE field of the mainboard's estop, if your firmware's reference
                              # gives it; null: ESTOP is held by the driver (SIT, twists refused)
    heartbeat_action_bits: 3  # HEARTBEAT custom_mode: the action in bits 0-1,
    heartbeat_estop_bit: 18   # the estop in bit 18
    upstream_param: _UPST_ADDRESS
    loop_delay_param: UPST_LOOP_DELAY
    twist_q: [0.0, 0.0, 0.0, 0.0]   # LANDING_TARGET q (body height / roll / pitch offsets)
# Body-from-sensor poses (x along the sensor's look direction, y left, z up; quaternions w, x, y, z).
# Defaults are the sites of sim/vision60/vision60.xml; measure your robot and override here.
extrinsics:
  lidar: {position: [0.05, 0.0, 0.2115], quaternion: [1.0, 0.0, 0.0, 0.0]}
  imu: {position: [0.0, 0.0, 0.0], quaternion: [1.0, 0.0, 0.0, 0.0]}
  tof_left: {position: [0.425, 0.1, -0.04], quaternion: [0.9212, -0.0778, 0.2468, 0.2905]}
  tof_right: {position: [0.425, -0.1, -0.04], quaternion: [0.9212, 0.0778, 0.2468, -0.2905]}
  t265: {position: [0.443, 0.0, -0.05], quaternion: [1.0, 0.0, 0.0, 0.0]}
  zed_left: {position: [0.455, 0.0315, 0.05], quaternion: [1.0, 0.0, 0.0, 0.0]}
  zed_right: {position: [0.455, -0.0315, 0.05], quaternion: [1.0, 0.0, 0.0, 0.0]}
  boson: {position: [0.455, 0.0, 0.0], quaternion: [1.0, 0.0, 0.0, 0.0]}
# World-from-body pose at the start where one is known (e.g. from DARPA's gate calibration); the
# mapper then starts there. Unset: unknown, the world is the body frame at the start.
initial_pose: null
# FLIR Boson (thermal), off by default: a config written before this driver switched off only the
# devices it knew. On: Y16 frames over V4L2 (raw counts) and, with `serial`, the control channel (FPA
# temperature read at start, which also shows the camera answered; one flat-field correction).
boson:
  enabled: false
  # V4L2 device (udev symlink) or a camera index. An existing FIFO or regular file is read as raw Y16
  # instead: frames of W x H little-endian uint16 (W x H from `resolution`) back to back. A FIFO (the
  # device emulator's) gives each frame as it is written and its writer closing stops the camera; a
  # file is a recording, played at rate_hz and from the start again at its end.
  device: /dev/minequad-boson
  serial: /dev/minequad-boson-serial   # the control port (CDC-ACM, 921600 baud); null: video only
  resolution: 320x256                  # or 640x512
  rate_hz: 5.0                         # ThermalImages published (the camera runs at 60 Hz)
  vfov_deg: 40.0                       # lens vertical field of view; 40: the simulated Boson's
  ffc_at_start: true
  # Counts -> the detector's degrees C: offset_c + gain_c_per_count * counts. The defaults are
  # FLIR's radiometric Y16 convention (centikelvin) and how the simulator encodes its temperatures;
  # the plain Boson is not radiometric: fit both on the camera against two targets of known
  # temperature (`minequad hardware check` prints the median count and what it reads as).
  calibration: {gain_c_per_count: 0.01, offset_c: -273.15}
  timeout_s: 5.0
# RealSense T265 odometry through pyrealsense2<=2.53.1 (pip install 'minequad[t265]'; the last
# librealsense with the T265). Without it, switched on, the backend refuses to start, naming it.
t265:
  enabled: false
  serial: null                 # the device's serial number; null: the first T265 found
  bag: null                    # a .bag recording to replay instead of the device
  rate_hz: 200.0               # OdomPoses published (the pose stream runs at 200 Hz)
  timeout_s: 5.0
# Rajant link quality from the radio tool's output (`Ts:<ms>,Iface:wlan0,Peer:<ip>,RSSI:<int>;`
# records, each group closed by `END,<ts>;`), read from a command's stdout or a TCP stream. Off (the
# default): the database's HeartbeatMonitor measures each link. On: set one of command or tcp, and
# peers (IP -> node name, the LinkQuality peer); radio: the RadioConfig whose sensitivity and
# RSSI -> bandwidth model turn RSSI into connected / bandwidth_bps.
rajant:
  enabled: false
  command: null                # e.g. [/opt/rajant/bin/link-monitor, wlan0]
  tcp: null                    # e.g. 127.0.0.1:2301
  peers: {}                    # e.g. {10.0.0.1: basestation, 10.0.0.12: robot2}
  radio: {sensitivity_dbm: -90.0, noise_floor_dbm: -100.0}
  timeout_s: 5.0
