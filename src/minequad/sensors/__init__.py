"""Simulated sensors of the paper's robot (Fig. 2): pure models over arrays plus shared ray casting.

MuJoCo picks its OpenGL platform when it is first imported: render on the CPU
through EGL unless the user chose otherwise, before anything imports mujoco.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
