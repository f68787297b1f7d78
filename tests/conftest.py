"""Shared fixtures: the real assets directory and Bob's model."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen renders without a screen (DESIGN 9)
# No signing unless a test sets a key: a key in the shell would turn forged-message tests' causes
# into "unsigned" (tests/test_wire_signing.py sets its own).
os.environ.pop("BOBMIMIC_SIGNING_KEY", None)

import pytest  # noqa: E402

from shared.robot.model import load_model  # noqa: E402


@pytest.fixture(scope="session")
def bob_model():
    """Return one MuJoCo model of Bob for read-only checks."""
    return load_model()
