"""Shared fixtures: the real assets directory and Bob's model."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen renders without a screen (DESIGN 9)

import pytest  # noqa: E402

from shared.robot.model import load_model  # noqa: E402


@pytest.fixture(scope="session")
def bob_model():
    """Return one MuJoCo model of Bob for read-only checks."""
    return load_model()
