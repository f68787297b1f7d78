"""Every service has one shape: ``Service(bus, config, instance=None)`` (services/common.py)."""

import ast
import inspect
import socket
import subprocess
import sys

import pytest

from services.actor.service import ActorService
from services.curriculum.service import CurriculumService
from services.evaluator.service import EvaluatorService
from services.learner.service import LearnerService
from services.supervise import REFUSED
from tests.support import free_endpoint


@pytest.mark.parametrize(
    "service", [ActorService, CurriculumService, EvaluatorService, LearnerService]
)
def test_one_constructor_shape(service: type) -> None:
    params = list(inspect.signature(service).parameters.values())
    assert [p.name for p in params] == ["bus", "config", "instance"]
    assert params[2].default is None
    assert all(hasattr(service, name) for name in ("start", "run"))


def test_metrics_are_made_by_a_service_not_by_its_import(tmp_path) -> None:
    """A process serves the metrics of the services it runs (so `bobmimic` imports them all)."""
    code = (
        "import services.cli\n"
        "from services.curriculum.service import CurriculumService, CurriculumServiceConfig\n"
        "from shared.wire.bus import InProcBus\n"
        "from shared.wire.metrics import REGISTRY\n"
        "def names(): return sorted(m.name for m in REGISTRY.collect())\n"
        "services.cli.build_parser()\n"
        "print(names())\n"
        f"CurriculumService(InProcBus(), CurriculumServiceConfig(run_dir={str(tmp_path)!r}))\n"
        "print(names())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    at_import, at_start = (ast.literal_eval(line) for line in out.stdout.splitlines())
    wire = ["bobmimic_bus_dropped", "bobmimic_bus_publish_failed", "bobmimic_messages_rejected"]
    assert at_import == wire
    assert set(at_start) - set(wire) == {
        "bobmimic_mass_scale",
        "bobmimic_curriculum_stage",
        "bobmimic_curriculum_episodes",
    }


def test_a_service_whose_metrics_port_is_taken_exits_with_one_line(tmp_path) -> None:
    """A Prometheus port in use (another `bobmimic up`): one line, exit REFUSED, no traceback."""
    with socket.socket() as other:
        other.bind(("0.0.0.0", 0))
        other.listen()
        port = other.getsockname()[1]
        argv = [sys.executable, "-m", "services.cli", "curriculum", "--metrics-port", str(port)]
        argv += ["--connect", free_endpoint(), "--run", "t", "--run-dir", str(tmp_path)]
        done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert done.returncode == REFUSED, done.stderr
    assert "Traceback" not in done.stderr and done.stderr.count("\n") == 1
    assert f"metrics port {port}" in done.stderr and "--metrics-port PORT" in done.stderr
