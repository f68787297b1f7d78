"""`bobmimic up`: its status line (on the in-process bus), recipes, ports and banner."""

import argparse
import socket
import time

import pytest

from services.common import free_port
from services.supervise import Child
from services.up import StatusLine, add_arguments, banner, children, main, with_defaults
from shared.rundir import RunDir
from shared.wire import keys
from shared.wire.bus import InProcBus
from shared.wire.messages import encode


def _learner_status(bus: InProcBus, steps: float) -> None:
    body = {"env_steps": steps, "weights_version": 7, "policy_lag": 0.5}
    message = encode("metrics", {"generated_at": time.time(), "body": body})
    bus.publish(keys.learner_status("r"), message)


def test_a_resumed_run_shows_its_own_rate_not_the_resumed_count():
    bus = InProcBus()
    line = StatusLine(bus, "r")
    assert "0 steps/s" in line.refresh()  # nothing from the learner yet
    _learner_status(bus, 11_000_000.0)  # a resumed run: 11 M steps before this session
    assert "11.00 M steps" in line.refresh() and line.rate == 0.0
    time.sleep(0.5)
    _learner_status(bus, 11_002_000.0)
    line.refresh()
    assert 1_000 < line.rate < 10_000  # 2,000 steps in about half a second


def test_the_status_line_shows_no_mass_before_the_curriculum_announces_one():
    bus = InProcBus()
    waiting, unsupervised = StatusLine(bus, "r"), StatusLine(bus, "r", curriculum=False)
    _learner_status(bus, 1000.0)
    assert "mass - (no curriculum yet)" in waiting.refresh()
    assert "mass 1.00 (no curriculum)" in unsupervised.refresh()
    update = {"version": 1, "stage": 0, "mass_scale": 0.01}
    bus.publish(keys.curriculum("r"), encode("curriculum", update))
    assert "mass 0.01 (stage 0)" in waiting.refresh()


def test_the_status_line_shows_the_success_under_the_evaluators_push_when_there_is_one():
    bus = InProcBus()
    key = keys.metrics("r", "latest")
    bus.declare_queryable(key)
    calm = {"walk": {"success_rate": 1.0}}
    for pushed, shown in (
        (
            {"walk": {"success_rate": 0.75, "push_force_n": 300.0}},
            "walk success 1.00 (0.75 under 300 N)",
        ),
        ({}, "walk success 1.00"),
        ("garbage", "walk success 1.00"),
    ):
        body = {"eval": calm, "eval_under_push": pushed}
        bus.set_latest(key, encode("metrics", {"generated_at": time.time(), "body": body}))
        line = StatusLine(bus, "r")
        assert line.refresh().endswith(f"| {shown}")


def _args(*argv: str) -> argparse.Namespace:
    """Parse `bobmimic up` options."""
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


def _children(tmp_path, *argv):
    args = _args(*argv)
    args.motion, args.run = ["walk"], "walk"
    return {child.name: child for child in children(args, "tcp/127.0.0.1:1", tmp_path)}


def test_recipes_reach_the_learner_and_decide_the_curriculum(tmp_path):
    paper = _children(tmp_path)
    assert "curriculum" in paper
    learner = paper["learner"].argv
    assert learner[learner.index("--recipe") + 1] == "paper"
    strong = _children(tmp_path, "--recipe", "strong", "--learner-args", "--gamma", "0.95")
    assert "curriculum" not in strong  # full mass from the start
    learner = strong["learner"].argv
    assert learner[learner.index("--recipe") + 1] == "strong"
    assert learner.index("--gamma") > learner.index("--recipe")  # the user's flags are passed


def test_the_walk_push_recipe_has_the_evaluator_push_bob_unless_told_otherwise(tmp_path):
    def evaluator(*argv: str) -> list[str]:
        return _children(tmp_path, *argv)["evaluator"].argv

    pushed = evaluator("--recipe", "walk-push")
    assert pushed[pushed.index("--push-force") + 1] == "300"
    assert "--push-force" not in evaluator("--recipe", "strong")
    assert "--push-force" not in evaluator("--recipe", "walk-push", "--eval-push", "0")
    told = evaluator("--recipe", "strong", "--eval-push", "250")
    assert told[told.index("--push-force") + 1] == "250"


def test_actor_settings_reach_every_actor(tmp_path):
    procs = _children(tmp_path, "--actors", "2", "--actor-set", "noise_correlation=0.9")
    for name in ("actor-0", "actor-1"):
        argv = procs[name].argv
        assert argv[argv.index("--set") + 1] == "noise_correlation=0.9"
    assert (
        "--set" not in procs["learner"].argv and "--set" not in _children(tmp_path)["actor-0"].argv
    )


def test_evaluator_settings_reach_the_evaluator_alone(tmp_path):
    procs = _children(tmp_path, "--evaluator-set", "episodes=10", "--evaluator-set", "seed=3")
    argv = procs["evaluator"].argv
    told = [argv[i + 1] for i, flag in enumerate(argv) if flag == "--set"]
    assert told == ["episodes=10", "seed=3"]
    assert all("episodes=10" not in procs[name].argv for name in procs if name != "evaluator")
    assert "--set" not in _children(tmp_path)["evaluator"].argv


def test_actors_wait_for_a_curriculum_only_where_one_runs(tmp_path):
    """Without a curriculum service the actors start at once (they waited 5 s for an answer
    that could not come); an --actor-set given goes after, so it wins."""

    def settings(*argv):
        actor = _children(tmp_path, *argv)["actor-0"].argv
        return [actor[i + 1] for i, flag in enumerate(actor) if flag == "--set"]

    assert settings("--recipe", "strong") == ["curriculum_wait_s=0"]
    assert settings("--recipe", "strong", "--curriculum") == []
    assert settings("--recipe", "paper") == []
    told = settings("--recipe", "strong", "--actor-set", "curriculum_wait_s=2")
    assert told == ["curriculum_wait_s=0", "curriculum_wait_s=2"]


def test_the_curriculum_can_run_under_a_full_mass_recipe_with_its_own_settings(tmp_path):
    assert "curriculum" not in _children(tmp_path, "--recipe", "strong")
    procs = _children(
        tmp_path, "--recipe", "strong", "--curriculum", "--curriculum-set", "rules.start_scale=0.5"
    )
    argv = procs["curriculum"].argv
    assert argv[argv.index("--set") + 1] == "rules.start_scale=0.5"
    with pytest.raises(SystemExit):
        _args("--curriculum", "--no-curriculum")


def test_a_skill_recipe_picks_the_clip_and_the_run_name_unless_given():
    assert with_defaults(_args()).motion == ["walk"]
    jump = with_defaults(_args("--recipe", "jump"))
    assert jump.motion == ["jump"] and jump.run == "jump"
    given = with_defaults(_args("--recipe", "jump", "--motion", "walk", "--run", "mine"))
    assert given.motion == ["walk"] and given.run == "mine"
    assert with_defaults(_args("--recipe", "commands")).motion == ["walk"]


@pytest.mark.parametrize("held", ["router", "learner metrics", "last actor metrics"])
def test_a_port_in_use_stops_up_with_one_line_before_any_child_starts(
    tmp_path, monkeypatch, capsys, held
):
    started: list[str] = []
    monkeypatch.setattr(Child, "start", lambda child: started.append(child.name))
    router, metrics = free_port(), free_port()
    port, host = {
        "router": (router, "127.0.0.1"),
        "learner metrics": (metrics, "0.0.0.0"),
        "last actor metrics": (metrics + 4, "0.0.0.0"),  # learner, curriculum, evaluator, 2 actors
    }[held]
    argv = ["--actors", "2", "--run", "t", "--run-dir", str(tmp_path), "--duration", "1"]
    args = _args(*argv, "--port", str(router), "--metrics-port", str(metrics))
    with socket.socket() as other:  # what another `bobmimic up` holds
        other.bind((host, port))
        other.listen()
        code = main(args)
    err = capsys.readouterr().err
    assert code == 2 and started == []
    assert err.count("\n") == 1 and f"port {port} is in use (another `bobmimic up`?)" in err
    flag = "--port PORT" if held == "router" else "--metrics-port PORT"
    assert flag in err


def test_the_banner_says_how_to_ask_this_run_for_its_metrics():
    args = _args("--actors", "2", "--port", "7600")
    args.motion, args.run = ["walk"], "walk"
    text = banner(args, "tcp/127.0.0.1:7600", RunDir.of("walk"))
    assert "router tcp/127.0.0.1:7600" in text and "2 actor(s) x 32 envs" in text
    assert "metrics: bobmimic metrics --connect tcp/127.0.0.1:7600 --run walk" in text
