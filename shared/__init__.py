"""bobmimic's shared library: robot, motion, environment, PPO and wire format."""

import os

# Offscreen rendering without a display: MuJoCo reads this when it is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")
