"""Shared fixtures: the real assets directory and Bob's model."""

import pytest

from shared.robot.model import load_model


@pytest.fixture(scope="session")
def bob_model():
    """Return one MuJoCo model of Bob for read-only checks."""
    return load_model()
