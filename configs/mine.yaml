# Mine generation (minequad.worlds.MineConfig). Every key is optional; these are the defaults.
seed: 0
length_m: 1000.0        # total drift length of a random mine
voxel_m: 0.4            # marching-cubes voxel of the rock surface
wall_m: 1.0             # rock kept between neighbouring drifts (beyond their half widths)
rough_m: 0.12           # wall and roof roughness amplitude
width_min_m: 2.5
width_max_m: 5.5
height_min_m: 2.0
height_max_m: 4.0
ramp_m: 3.0             # height relief of laid-out courses (gentle ramps)
hfield_res_m: 0.1       # collision height-field resolution
chunk_m: 6.0            # longest straight-ish floor/wall chunk
n_artifacts: 20         # random artifacts when no --artifacts file is given
staging_radius_m: 8.0
friction: {concrete: 1.0, gravel: 0.9, rail: 0.8, ruts: 0.9, mud: 0.35, rubble: 0.8}
floor_weights: {concrete: 1.0, gravel: 1.5, rail: 1.0, ruts: 1.0, mud: 0.8, rubble: 0.8}
