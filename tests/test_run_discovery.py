"""`bobmimic metrics` without --run finds the one run on a real router, and lists several."""

import argparse
import contextlib
import io
import json
import threading
import time
from collections import Counter

import pytest

from services.cli import main
from shared.wire import keys
from shared.wire.bus import ZenohBus, start_router
from shared.wire.messages import encode
from shared.wire.runs import RunChoiceError, choose_run, live_runs
from tests.support import free_endpoint, wait_for


@pytest.fixture
def router():
    """Yield the endpoint of a fresh Zenoh router on a free loopback port."""
    endpoint = free_endpoint()
    with start_router([endpoint]):
        yield endpoint


def serve(bus: ZenohBus, run: str, service: str, steps: float | None = None) -> None:
    """Stand up as a service of ``run``: its liveliness token, and an evaluator's metrics."""
    bus.declare_token(keys.alive(run, service, f"{service}-1"))
    if steps is not None:
        bus.declare_queryable(keys.metrics(run, "latest"))
        body = {"env_steps": steps, "eval": {}}
        bus.set_latest(
            keys.metrics(run, "latest"),
            encode("metrics", {"generated_at": time.time(), "body": body}),
        )


def metrics(endpoint: str, *flags: str) -> tuple[int, str, str]:
    """Run `bobmimic metrics --connect endpoint ...`; return (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["metrics", "--connect", endpoint, "--timeout", "3", *flags])
    return code, out.getvalue(), err.getvalue()


def test_metrics_finds_the_only_run_and_lists_them_when_it_cannot_choose(router):
    with ZenohBus(connect=[router]) as walk, ZenohBus(connect=[router]) as other:
        code, _, err = metrics(router)
        assert code == 1 and "no run is up" in err
        serve(walk, "walk", "evaluator", steps=123.0)
        serve(walk, "walk", "learner")
        wait_for(lambda: live_runs(walk).get("walk", {}).get("learner"), what="walk's tokens")
        code, out, _ = metrics(router, "--json")  # as `up --motion walk` names it: no flag
        assert code == 0 and json.loads(out)["env_steps"] == 123.0
        code, out, _ = metrics(router)
        assert code == 0 and out.splitlines()[0].split() == ["run", "walk"]

        serve(other, "skills", "learner")  # a second run, but without an evaluator: still walk
        wait_for(lambda: "skills" in live_runs(walk), what="the skills run's token")
        assert metrics(router, "--json")[0] == 0
        serve(other, "skills", "evaluator", steps=456.0)
        wait_for(lambda: live_runs(walk)["skills"]["evaluator"], what="skills' evaluator")
        code, _, err = metrics(router)
        assert code == 1 and err.count("\n") == 1
        assert "2 runs have a live evaluator" in err and "skills (" in err and "walk (" in err
        code, out, _ = metrics(router, "--run", "skills", "--json")
        assert code == 0 and json.loads(out)["env_steps"] == 456.0


def test_choose_run_names_what_is_missing():
    runs = {"walk": Counter(learner=1, actor=2)}
    with pytest.raises(RunChoiceError, match="no run here has a live evaluator"):
        choose_run(runs, "evaluator")
    assert choose_run({**runs, "skills": Counter(evaluator=1)}, "evaluator") == "skills"


def test_services_without_a_run_join_the_one_whose_learner_is_up(router):
    """An actor, evaluator or curriculum started with no --run waits for a learner's token on
    the router and takes its run; with none it gives up, with two it refuses to guess."""
    from services.actor.service import ActorConfig
    from services.common import join_run

    stop = threading.Event()
    with ZenohBus(connect=[router]) as bus, ZenohBus(connect=[router]) as learner:
        assert join_run(ActorConfig(run="named"), bus, stop).run == "named"  # given: kept
        assert join_run(ActorConfig(), bus, stop, timeout=1.5) is None  # nobody up
        serve(learner, "walk", "evaluator")  # an evaluator alone is no learner
        late = threading.Timer(1.0, serve, (learner, "walk", "learner"))
        late.start()
        started = time.monotonic()
        assert join_run(ActorConfig(), bus, stop, timeout=20.0).run == "walk"
        assert time.monotonic() - started >= 0.9  # it waited for the token
        serve(learner, "skills", "learner")
        wait_for(lambda: "skills" in live_runs(bus), what="the second learner's token")
        started = time.monotonic()
        assert join_run(ActorConfig(), bus, stop, timeout=20.0) is None
        assert time.monotonic() - started < 5.0  # two runs: no waiting will choose


def test_a_learner_without_a_run_is_named_after_its_motions_as_up_names_it():
    from services.learner.service import add_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert config_from_args(parser.parse_args([])).run == "walk"
    flags = ["--motion", "walk", "--motion", "run", "--motion", "jump"]
    assert config_from_args(parser.parse_args(flags)).run == "walk-run-jump"
    assert config_from_args(parser.parse_args([*flags, "--run", "x"])).run == "x"
