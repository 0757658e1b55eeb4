"""minequad: autonomy stack and MuJoCo simulation for legged robots exploring mines."""

__version__ = "0.1.0"
