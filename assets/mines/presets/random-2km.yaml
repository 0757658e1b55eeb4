# A random 2 km mine with 20 artifacts (the benchmark's second world).
config: {length_m: 2000.0, seed: 1}
