"""bobmimic's library: robot, motion, environment, PPO, wire format, policies on disk.

Imports itself and third-party packages only, never `services` (tests/test_layout.py): the
services and the command line build on it.
"""

import os

# Offscreen rendering without a display: MuJoCo reads this when it is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")
