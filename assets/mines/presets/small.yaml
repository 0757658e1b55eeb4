# A small random mine (~300 m, every floor type, 10 artifacts) that generates in a few seconds: for tests.
config: {length_m: 300.0, voxel_m: 0.45, n_artifacts: 10}
