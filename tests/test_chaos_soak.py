"""The chaos soak of issue 11: 30 minutes of training with a kill -9 every minute (opt-in).

Skipped unless BOBMIMIC_SOAK=1 (it takes 30 minutes and a whole machine); run it with
``BOBMIMIC_SOAK=1 .venv/bin/python -m pytest -q tests/test_chaos_soak.py`` or use
``deploy/chaos-soak.sh``, which prints the same report.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.support import free_port

pytestmark = [
    pytest.mark.slow,
    pytest.mark.soak,
    pytest.mark.skipif(os.environ.get("BOBMIMIC_SOAK") != "1", reason="set BOBMIMIC_SOAK=1"),
]


@pytest.mark.timeout(2400)
def test_walk_training_survives_a_kill_every_minute(tmp_path):
    argv = [
        sys.executable,
        "-m",
        "services.chaos",
        "--duration",
        os.environ.get("BOBMIMIC_SOAK_SECONDS", "1800"),
        "--run-dir",
        str(tmp_path / "chaos"),
        "--metrics-port",
        str(free_port()),
    ]
    result = subprocess.run(argv, capture_output=True, text=True, timeout=2300)
    report = json.loads(result.stdout)
    assert result.returncode == 0, report
    assert sum(report["kills"].values()) >= 20, report
    assert report["max_stall_s"] <= 60.0, report
    assert report["checkpoint_problems"] == [], report
    assert report["success_rate"] == 1.0, report
