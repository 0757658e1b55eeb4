# Simulated sensor suite (minequad.backends.sim.SimBackendConfig). Every key is optional: the
# defaults are the paper's robot at its usual rates. Switch a stream off with `<stream>.enabled: false`
# (tof covers both pico flexx). Override from the CLI with --set lidar.columns=2048.
# materials: per-surface reflectivity / temperature, added to or replacing the built-in table
# (minequad.sensors.materials), e.g.  materials: {rock: {reflectivity: 0.25, temperature_c: 11.0}}
seed: 0
lidar:
  enabled: true
  columns: 1024
  rate_hz: 10
  beams: 64
  vertical_fov_deg: 33.2
  min_range_m: 0.8
  max_range_m: 120.0
  noise: true
  distortion: true
  range_sigma_min_m: 0.015
  range_sigma_max_m: 0.03
  beam_divergence_rad: 0.003
  min_signal: 5.6e-05
  strong_signal_ratio: 100.0
  dropout_prob: 0.001
imu:
  enabled: true
  rate_hz: 200.0
  noise: true
  gyro_noise_density: 0.00017
  gyro_bias_std: 0.003
  gyro_bias_walk: 2.0e-05
  accel_noise_density: 0.002
  accel_bias_std: 0.05
  accel_bias_walk: 0.0003
tof:
  enabled: true
  rate_hz: 5.0
  width: 224
  height: 171
  hfov_deg: 62.0
  vfov_deg: 45.0
  min_range_m: 0.1
  max_range_m: 4.0
  noise: true
  range_noise_frac: 0.01
  min_signal: 0.005
odom:
  enabled: true
  rate_hz: 200.0
  noise: true
  scale_error_std: 0.007
  yaw_walk_per_sqrt_m: 0.0009
  yaw_walk_per_sqrt_s: 0.0002
  translation_noise_per_sqrt_m: 0.003
  jump_rate_hz: 0.0033333333333333335
  jump_std_m: 0.1
stereo:
  enabled: true
  rate_hz: 5.0
  resolution: 672x376
  depth: true
  pixel_noise_std: 2.0
  min_depth_m: 0.1
  min_match_depth_m: 0.3
  max_depth_m: 15.0
  block_size: 7
  uniqueness_ratio: 10
  min_texture: 1.5
  depth_size: null       # [W, H] to match depth at (the pair area-downscaled); null: the image size, or the
                         # artifact network's input size in a run with artifacts on
thermal:
  enabled: true
  rate_hz: 5.0
  resolution: 320x256
  noise: true
  netd_c: 0.04
  vignetting_c: 1.0
  blur_px: 0.7
  background_c: 12.0
segmentation:
  enabled: true
  rate_hz: 5.0
  camera: zed_left
bluetooth:
  enabled: true
  rate_hz: 0.5
  tx_power_dbm: 0.0
  reference_loss_db: 40.0
  path_loss_exponent: 3.0
  bend_loss_db: 10.0
  shadowing_std_db: 4.0
  sensitivity_dbm: -80.0
  reply_prob: 0.9
radio:
  enabled: true
  rate_hz: 1.0
  tx_power_dbm: 20.0
  reference_loss_db: 40.0
  path_loss_exponent: 3.0
  bend_loss_db: 15.0
  shadowing_std_db: 2.0
  sensitivity_dbm: -90.0
  noise_floor_dbm: -100.0
  channel_bandwidth_hz: 20000000.0
  spectral_efficiency: 0.5
  bandwidth_cap_bps: 20000000.0
  basestation: null
materials: {}
render_range_m: 40.0
render_tile_m: 20.0
