# Local terrain mapping, planning and control (paper Sec. V). Every field of
# minequad.planning.config.PlannerConfig, at its default; names follow the paper.
# Lengths in metres, angles in radians; the local map is robot-centred, x forward, y left.

# --- local map
cell: 0.1  # grid cell size [m]
window: 160  # cells per side of the robot-centred map
headings: 32  # number of C-space headings theta
# --- height map, eq. (1)-(2)
T_z: 0.1  # half width of the z indicator |p_z - z| < T_z [m]
T_d: 0.2  # xy radius of the points a cell uses [m]
T_f: 250.0  # d_z must exceed T_f [1/m^2]: filters sparse points
dz: 0.1  # spacing of the z grid the argmin of eq. 2 runs over [m]
z_lo: -1.5  # lowest z of the grid, levelled body frame [m]
z_hi: 1.0  # highest z of the grid, levelled body frame [m]
d_eps: 0.005  # floor on d_i in 1/d_i^2 (point at a cell centre)
max_range: 12.0  # sensor points farther than this are dropped [m]
tof_stride: 3  # use every n-th ToF pixel each way: 224x171 px at ~1 cm is finer than the grid
# --- costmap, eq. (3)-(4)
propagate_linear: true  # eq. 3 resampling: bilinear carrying a known weight (True) or nearest (False)
blind_radius: 1.0  # unknown cells this near count as flat [m], 0 = off (cspace.fill_blind)
# --- configuration space, eq. (5)
length: 0.9  # robot rectangle along x [m]
width: 0.5  # robot rectangle along y [m]
cspace_device: cpu  # cpu: OpenCV; cuda[:N]: torch on that GPU (same C)
blur_sigma: 1.5  # 1-D Gaussian blur across the robot's y axis [cells]
# --- planner, eq. (6)
L_theta: 0.3  # rotation cost per radian
L_xy: 1.0  # distance cost per metre
L_G: 0.1  # traversability cost: L_G log C per metre
L_s: 1.0  # sidestep cost per step, times angle^2
L_b: 5.0  # reversal cost per metre backwards
L_D: 2.0  # direction cost weight
C_min: 0.01  # C is floored here inside log C (flat floor: log 0)
cost_threshold: 1.0  # admissible: never a C-space cell above this
goal_distance: 3.0  # search ends this far along d_des [m]
max_cost_per_m: 4.0  # a best path dearer than this per metre of goal_distance is 'cost too high'
# --- control
v_lin: 0.6  # time parametrisation linear speed [m/s]
v_ang: 0.6  # time parametrisation angular speed [rad/s]
K_xy: 1.5  # proportional gain on position [1/s]
K_theta: 1.5  # proportional gain on heading [1/s]
lookahead: 0.67  # tau is read this far ahead of now [s]; 1/K makes the P-loop reach v_lin
vx_max: 1.5
vx_min: -0.5
vy_max: 0.5
wz_max: 1.0
rate_hz: 10.0  # replanning rate
control_hz: 50.0  # P-controller rate
