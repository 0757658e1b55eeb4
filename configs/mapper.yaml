# Atlas mapper (minequad.mapping.config.MapperConfig). Every key is optional:
# the values below are the defaults the code uses when this file is absent.
device: auto               # hot path: auto (cuda if torch sees a GPU, else numba), numba, numpy (reference), cpu/cuda (torch)
odometry: auto             # T265: auto (use it when messages arrive), t265 (expect it), none (ICP + gyro + constant velocity)
icp:
  row_step: 2              # sweep subsampling for registration (rows, columns)
  col_step: 8
  max_iterations: 6        # Gauss-Newton steps, early stop on a tiny update
  min_iterations: 2
  gate_start_m: 0.5        # projective association gate, shrinking over the iterations
  gate_end_m: 0.15
  huber_m: 0.05
  min_inliers: 100         # fewer: the sweep keeps the odometry guess
  degeneracy_threshold: 0.025  # normalised eigenvalue of the ICP normal matrix below which a direction is degenerate
  converged_rad: 1.0e-4    # early stop: an update smaller than both
  converged_m: 1.0e-4
keyframe:
  agree_abs_m: 0.10        # ranges within max(agree_abs_m, agree_rel * range) are averaged
  agree_rel: 0.02
  max_confidence: 20.0
  edge_rel: 0.05           # neighbours further apart than this (relative to the range) make no normal
  normal_cols: 2           # normals from the pixels this many columns left and right
  fuse_col_step: 2         # sweep subsampling for the keyframe update
  min_coverage: 0.6        # new keyframe when the active one represents less of the sweep
  max_distance_m: 3.0      # ... or the pose is farther than this from its origin
  max_angle_deg: 30.0
graph:
  icp_sigma_m: 0.02        # residual noise that scales the ICP information
  icp_floor_rad: 0.001     # unmodelled error added to every ICP edge
  icp_floor_m: 0.01
  degenerate_sigma_m: 10.0 # sigma along degenerate directions: odometry decides there
  motion_sigma_m: 0.3      # ... when there is no odometry edge: the constant-velocity guess ICP kept
  odom: true               # T265 edges between consecutive keyframes
  odom_sigma_m: 0.02
  odom_sigma_per_m: 0.015
  odom_sigma_rad: 0.005
  odom_sigma_rad_per_m: 0.002
  attitude: true           # level every keyframe with the T265's gravity-referenced roll and pitch
  attitude_sigma_rad: 0.005
  robust: cauchy           # loop-closure noise model: cauchy or huber
  robust_k: 1.0
loop:
  enabled: true
  radius_m: 8.0            # candidates: keyframes this close in the current estimate ...
  min_index_gap: 5         # ... that are not neighbours in the graph ...
  min_path_m: 25.0         # ... nor close along the path
  min_overlap: 0.25        # geometric check before ICP
  min_inlier_fraction: 0.25  # of the source points the target sees
  max_rms_m: 0.06
  drift_fraction: 0.05     # accepted correction <= drift_floor_m + drift_fraction * path between
  drift_floor_m: 0.5
  max_candidates: 2
  max_angle_rad: 0.35      # accepted rotation of the correction
  cloud_step: 3            # the finished keyframe's panorama subsampling for the verification ICP
  icp:                     # the verification ICP (keys of icp: above): wider gate, more iterations
    max_iterations: 25
    min_iterations: 5
    gate_start_m: 1.0
    gate_end_m: 0.1
deskew_translation: true   # besides the IMU de-rotation, remove the odometry translation within a sweep
velocity_gain: 0.3         # without odometry: weight of the newest ICP velocity in the smoothed one (de-skew, guess)
odom_jump_mps: 0.3         # a T265 velocity this far from ICP's last one is a relocalisation jump: ignored
png_col_step: 2            # keyframe depth downsampling for transmission
png_row_step: 1
