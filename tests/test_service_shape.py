"""Every service has one shape: ``Service(bus, config, instance=None)`` (services/common.py)."""

import inspect

import pytest

from services.actor.service import ActorService
from services.curriculum.service import CurriculumService
from services.evaluator.service import EvaluatorService
from services.learner.service import LearnerService


@pytest.mark.parametrize(
    "service", [ActorService, CurriculumService, EvaluatorService, LearnerService]
)
def test_one_constructor_shape(service: type) -> None:
    params = list(inspect.signature(service).parameters.values())
    assert [p.name for p in params] == ["bus", "config", "instance"]
    assert params[2].default is None
    assert all(hasattr(service, name) for name in ("start", "run"))
