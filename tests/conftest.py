"""Shared fixtures: the real assets directory and Bob's model."""

import atexit
import os
import shutil
import tempfile

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen renders without a screen (DESIGN 9)
# One torch/OpenMP thread, as every service process runs (services/supervise.py, deploy/): with
# two, a thread spins at each barrier while the other waits for a core that the background
# training or a sibling process holds, and in-process learners and actors crawl under load.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
# No signing unless a test sets a key: a key in the shell would turn forged-message tests' causes
# into "unsigned" (tests/test_wire_signing.py sets its own).
os.environ.pop("BOBMIMIC_SIGNING_KEY", None)
# Retargeted references cached for this session's processes alone, not in the user's ~/.cache.
_CACHE = tempfile.mkdtemp(prefix="bobmimic-test-cache-")
os.environ.setdefault("BOBMIMIC_CACHE", _CACHE)
atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)

import pytest  # noqa: E402

from shared.robot.model import load_model  # noqa: E402


@pytest.fixture(scope="session")
def bob_model():
    """Return one MuJoCo model of Bob for read-only checks."""
    return load_model()
