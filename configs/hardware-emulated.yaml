# The real robot's hardware config (minequad.backends.hardware.HardwareConfig) pointed at the device
# emulator on this computer: run `minequad hardware emulate --mine DIR` first, then
#   minequad stack run --backend hardware --hardware-config configs/hardware-emulated.yaml
# The code path is the robot's: the OS-1 driver over TCP 7501 + UDP, the HC-05 driver on a serial
# device, the MBLink driver over UDP. Only the addresses differ from configs/hardware.yaml.
robot: robot1
missing_streams: warn         # no T265 or pico flexx is emulated: those nodes run without
ouster:
  host: 127.0.0.1
  api: tcp                    # the emulated sensor runs firmware 1.x: metadata over TCP 7501
  tcp_port: 7501
  bind: 127.0.0.1
  lidar_port: 7502
  imu_port: 7503
hc05:
  device: /tmp/minequad-emulator/hc05   # the emulator's --links folder: a link to its pseudo-terminal
zed:
  device: /tmp/minequad-emulator/zed.mjpeg      # a named pipe of side-by-side JPEG frames (no loopback
  calibration: /tmp/minequad-emulator/zed.conf  # V4L2 device here) and the emulated camera's calibration
boson:
  enabled: true
  device: /tmp/minequad-emulator/boson.y16      # raw Y16 frames through a named pipe (no V4L2 here)
  serial: /tmp/minequad-emulator/boson-serial   # the control channel: a link to its pseudo-terminal
mainboard:
  host: 127.0.0.1
  bind: 127.0.0.1
  telemetry_port: 15000
  upstream_address: 1         # the emulator sends telemetry to 127.0.0.<upstream_address>
