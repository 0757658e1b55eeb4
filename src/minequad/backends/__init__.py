"""Backends behind :class:`minequad.backend.Backend`: the simulator (``sim``)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported anywhere: CPU rendering via EGL
