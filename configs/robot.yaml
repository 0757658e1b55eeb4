# Vision 60 simulation (minequad.robot.config.RobotConfig). Every key is optional:
# the defaults below are what the code uses when this file is absent.
model: vision60    # robot model: sim/<model>/, spec in minequad.robot.model.MODELS
limits:            # what the mainboard accepts; larger commands are clamped
  vx: 1.5          # m/s
  vy: 0.5          # m/s
  wz: 1.0          # rad/s
  accel_xy: 1.0    # m/s^2 command smoothing
  accel_wz: 2.0    # rad/s^2
  joint_speed: 30.0  # rad/s
gait:
  period: 0.4      # s, trot cycle
  duty: 0.5
  swing_height: 0.15  # m toe clearance (12 cm trips on rail sleepers at 1 m/s)
  stand_height: 0.47  # m trunk (hip) height
  sit_height: 0.2
dynamic:
  physics_dt: 0.002   # s; joint PD (actuators) runs every physics step
  control_every: 4    # physics steps per leg-control update (125 Hz)
  qp_every: 4         # physics steps per balance QP (125 Hz)
  twist_ki: 1.0       # outer twist loop
kinematic:
  dt: 0.02            # s, largest internal step
  lag: 0.15           # s first-order lag of the trunk twist
  slip_std: 0.03      # relative velocity noise
  slip_tau: 0.3       # s, correlation time of the slip noise
  slip_smooth: 0.1    # s, low-pass on the slip (bounds its rate)
  max_slope_deg: 30.0
fall:
  tilt_deg: 50.0
  min_height: 0.12
  hold: 0.1           # s; falls are reported within hold + one control tick
