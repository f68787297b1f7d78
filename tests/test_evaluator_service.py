"""Evaluator service: run config, weights, curriculum and learner status in, metrics out."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import msgpack
import pytest

from services.evaluator import client
from services.evaluator.history import load_history
from services.evaluator.service import EvaluatorConfig, EvaluatorService
from shared.env import BobVecEnv
from shared.env.config import EnvConfig, TerminationConfig
from shared.rl import ActorCritic, weights_to_bytes
from shared.rundir import RunDir
from shared.wire import keys
from shared.wire.bus import Bus, InProcBus, InProcHub, ZenohBus, start_router
from shared.wire.messages import encode, validate
from shared.wire.metrics import value
from tests.support import free_endpoint, wait_for

RUN = "t"
ENV = EnvConfig(termination=TerminationConfig(episode_seconds=0.5))
FAST = EvaluatorConfig(run=RUN, episodes=2, every_versions=1, alive_seconds=0.0)
STATUS = {
    "weights_version": 3,
    "env_steps": 12000,
    "samples_consumed": 11000,
    "dropped": {"stale": 2},
    "policy_lag": 0.5,
    "updates": 3,
}


@pytest.fixture(scope="module")
def dims() -> tuple[int, int]:
    env = BobVecEnv(ENV, 1, 0)
    return env.obs_dim, env.act_dim


def weights(version: int, dims: tuple[int, int]) -> bytes:
    """Return an encoded weights message of a fresh model."""
    blob = weights_to_bytes(ActorCritic(*dims), version)
    return encode("weights", {"version": version, "blob": blob, "published_at": time.time()})


def serve_learner(bus: Bus, dims: tuple[int, int], version: int = 3, **config: Any) -> None:
    """Answer the config and weights queryables as the learner does (``config``: more run
    config fields)."""
    run_config = {"env": ENV.to_dict(), "obs_dim": dims[0], "act_dim": dims[1], "run": RUN}
    run_config.update(config)
    for key, data in (
        (keys.config(RUN), encode("run_config", run_config)),
        (keys.weights(RUN), weights(version, dims)),
    ):
        bus.declare_queryable(key)
        bus.set_latest(key, data)


def status() -> bytes:
    """Return an encoded learner status."""
    return encode("metrics", {"generated_at": time.time(), "body": STATUS})


def publish_state(bus: Bus, with_status: bool = True) -> None:
    """Publish a curriculum update and a learner status."""
    curriculum = {"version": 2, "stage": 1, "mass_scale": 0.5}
    bus.publish(keys.curriculum(RUN), encode("curriculum", curriculum))
    if with_status:
        bus.publish(keys.learner_status(RUN), status())


def latest(bus: Bus, name: str = "latest") -> dict:
    """Return the body of a metrics document the evaluator serves."""
    (answer,) = bus.get(keys.metrics(RUN, name))
    return validate("metrics", answer).payload["body"]


def in_dir(config: EvaluatorConfig, run_dir: Path) -> EvaluatorConfig:
    """Return config with its run directory at run_dir."""
    return replace(config, run_dir=str(run_dir))


def poll_until(service: EvaluatorService, condition: Callable[[], bool], timeout: float) -> None:
    """Poll the service until condition holds; fail after timeout seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        service.poll(0.05)


def test_evaluates_serves_persists_and_reloads(tmp_path: Path, dims: tuple[int, int]) -> None:
    hub = InProcHub()
    learner, actor = InProcBus(hub), InProcBus(hub)
    serve_learner(learner, dims)
    learner.declare_queryable(keys.status(RUN, "learner", "l1"))  # the status, for late joiners
    learner.set_latest(keys.status(RUN, "learner", "l1"), status())
    for name in ("a1", "a2"):
        actor.declare_token(keys.alive(RUN, "actor", name))
    service = EvaluatorService(InProcBus(hub), in_dir(FAST, tmp_path), "e1")
    service.start()
    try:
        publish_state(learner, with_status=False)
        poll_until(service, lambda: bool(service.history), timeout=45)
        service.poll(0.0)
    finally:
        service.close()
    doc = latest(learner)
    assert {k: doc[k] for k in STATUS} == STATUS
    assert (doc["live_actors"], doc["mass_scale"], doc["curriculum_stage"]) == (2, 0.5, 1)
    assert doc["evaluated_version"] == 3
    walk, scaled = doc["eval"]["walk"], doc["eval_at_curriculum_scale"]["walk"]
    assert (walk["mass_scale"], scaled["mass_scale"], walk["episodes"]) == (1.0, 0.5, 2)
    assert 0.0 < walk["episode_fraction"] <= 1.0 and walk["body_pos_error_mm"] > 0.0
    assert value("bobmimic_eval_return", motion="walk") == walk["return"]
    assert value("bobmimic_env_steps") == 12000 and value("bobmimic_live_actors") == 2
    assert value("bobmimic_weights_version") == 3
    assert learner.alive(keys.alive_all(RUN, "evaluator")) == [keys.alive(RUN, "evaluator", "e1")]
    (saved,) = load_history(RunDir(tmp_path).eval_history)
    assert saved["eval"] == doc["eval"] and latest(learner, "history")["history"] == [saved]

    service.bus.close()
    again = EvaluatorService(InProcBus(hub), in_dir(FAST, tmp_path), "e2")
    again.start()
    again.poll(0.0)
    assert again.history == [saved] and not again.evaluation_due()  # v3 was evaluated already
    assert latest(learner)["eval"] == doc["eval"]
    learner.publish(keys.weights(RUN), weights(4, dims))
    again.poll(0.1)
    try:
        assert latest(learner)["evaluating"] and latest(learner)["weights_version"] == 4
    finally:
        again.close()


def test_pushed_episodes_are_served_persisted_gauged_and_plotted(
    tmp_path: Path, dims: tuple[int, int]
) -> None:
    hub = InProcHub()
    learner = InProcBus(hub)
    serve_learner(learner, dims)
    config = in_dir(replace(FAST, push_force=300.0, push_episodes=3), tmp_path)
    service = EvaluatorService(InProcBus(hub), config, "e1")
    service.start()
    try:
        poll_until(service, lambda: bool(service.history), timeout=45)
        service.poll(0.0)
    finally:
        service.close()
    doc = latest(learner)
    calm, pushed = doc["eval"]["walk"], doc["eval_under_push"]["walk"]
    assert (calm["episodes"], pushed["episodes"], pushed["push_force_n"]) == (2, 3, 300.0)
    assert "push_force_n" not in calm and pushed["mass_scale"] == 1.0
    assert value("bobmimic_eval_push_success_rate", motion="walk") == pushed["success_rate"]
    (saved,) = load_history(RunDir(tmp_path).eval_history)
    assert saved["eval_under_push"] == doc["eval_under_push"]
    table = client.format_table(doc)
    assert "evaluation under one 300 N push per episode, full mass" in table
    assert client.plot_history([saved], tmp_path / "p.png").stat().st_size > 10_000


def test_evaluates_after_enough_versions_or_seconds(tmp_path: Path, dims: tuple[int, int]) -> None:
    past = {"evaluated_version": 5, "generated_at": time.time(), "eval": {}}
    RunDir(tmp_path).eval_history.write_text(json.dumps(past) + "\n{torn")
    hub = InProcHub()
    learner = InProcBus(hub)
    serve_learner(learner, dims, version=5)
    config = EvaluatorConfig(run=RUN, every_versions=3, every_seconds=30.0)
    service = EvaluatorService(InProcBus(hub), in_dir(config, tmp_path), "e1")
    service.start()
    service.fetch_config()
    assert service.history == [past] and not service.evaluation_due()
    service.on_weights(weights(7, dims))
    assert not service.evaluation_due()
    service.on_weights(weights(8, dims))
    assert service.evaluation_due()
    old = {**past, "generated_at": time.time() - 31.0}
    RunDir(tmp_path).eval_history.write_text(json.dumps(old) + "\n")
    late = EvaluatorService(InProcBus(hub), in_dir(config, tmp_path), "e2")
    late.start()
    late.fetch_config()
    late.on_weights(weights(6, dims))
    assert late.evaluation_due()


def forged(data: bytes, **overrides: object) -> bytes:
    """Return the encoded message with payload fields overridden past the encoder's checks."""
    msg = msgpack.unpackb(data, raw=False)
    msg["payload"].update(overrides)
    return msgpack.packb(msg, use_bin_type=True)


def test_garbage_is_counted_and_ignored(tmp_path: Path, dims: tuple[int, int]) -> None:
    hub = InProcHub()
    learner = InProcBus(hub)
    learner.declare_queryable(keys.config(RUN))
    learner.set_latest(keys.config(RUN), b"\xc1 not msgpack")
    service = EvaluatorService(InProcBus(hub), in_dir(FAST, tmp_path), "e1")
    curriculum = {"version": 1, "stage": 0, "mass_scale": 0.5}
    learner_status = {"generated_at": 1.0, "body": {}}
    bad = [
        ("weights", keys.weights(RUN), b"\x00garbage", "decode"),
        ("weights", keys.weights(RUN), forged(weights(1, dims), blob=b"abc"), "decode"),
        ("weights", keys.weights(RUN), encode("curriculum", curriculum), "kind"),
        (
            "curriculum",
            keys.curriculum(RUN),
            forged(encode("curriculum", curriculum), mass_scale=3.0),
            "range",
        ),
        ("curriculum", keys.curriculum(RUN), b"", "decode"),
        (
            "metrics",
            keys.learner_status(RUN),
            forged(encode("metrics", learner_status), body=[1, 2]),
            "field",
        ),
        ("metrics", keys.learner_status(RUN), msgpack.packb({"schema": 99}), "schema"),
    ]
    counts = {
        (k, c): value("bobmimic_messages_rejected_total", kind=k, cause=c) for k, _, _, c in bad
    }
    config_before = value("bobmimic_messages_rejected_total", kind="run_config", cause="decode")
    service.start()
    for _, key, data, _ in bad:
        learner.publish(key, data)
    assert service.poll(0.1) == len(bad)
    for (kind, cause), before in counts.items():
        expected = before + sum(1 for k, _, _, c in bad if (k, c) == (kind, cause))
        assert value("bobmimic_messages_rejected_total", kind=kind, cause=cause) == expected
    assert value("bobmimic_messages_rejected_total", kind="run_config", cause="decode") > (
        config_before
    )
    assert service.weights is None and service.curriculum is None and service.run_config is None
    assert latest(learner)["eval"] == {}  # still answering
    forged_config = forged(
        encode("run_config", {"env": {}, "obs_dim": 1, "act_dim": 1, "run": RUN}),
        env={"no_such_field": 1},
    )
    learner.set_latest(keys.config(RUN), forged_config)
    assert not service.fetch_config()


def test_plot_history_writes_a_png(tmp_path: Path) -> None:
    history = [
        {
            "evaluated_version": v,
            "env_steps": 1000 * v,
            "mass_scale": min(1.0, 0.25 * v),
            "generated_at": float(v),
            "eval": {
                m: {
                    "return": float(v + i),
                    "episode_length_s": 1.0 + v,
                    "episode_fraction": 0.2 * v,
                    "success_rate": 0.1 * v,
                    "body_pos_error_mm": 300.0 - 50 * v,
                    "body_pos_error_relative_mm": 200.0 - 40 * v,
                    "joint_angle_error_rad": 0.3 - 0.05 * v,
                }
                for i, m in enumerate(("walk", "run"))
            },
        }
        for v in range(1, 5)
    ]
    out = client.plot_history(history, tmp_path / "curves.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    RunDir(tmp_path).eval_history.write_text("".join(json.dumps(e) + "\n" for e in history))
    args = metrics_args(
        "tcp/127.0.0.1:1", "--plot", str(tmp_path / "b.png"), "--run-dir", str(tmp_path)
    )
    assert client.main(args) == 0 and (tmp_path / "b.png").stat().st_size > 10_000
    table = client.format_table({**history[-1], "eval": history[-1]["eval"]})
    assert "walk" in table and "success" in table
    other = tmp_path / "other"
    other.mkdir()
    RunDir(other).eval_history.write_text("".join(json.dumps(e) + "\n" for e in history[:2]))

    def compare(*argv: str) -> int:
        return client.main(metrics_args("tcp/127.0.0.1:1", *argv))

    png = str(tmp_path / "c.png")
    assert compare("--plot", png, "--compare", str(tmp_path), str(other)) == 0
    assert (tmp_path / "c.png").stat().st_size > 10_000
    assert compare("--plot", png, "--compare", str(tmp_path), str(tmp_path / "missing")) == 1
    assert compare("--compare", str(tmp_path)) == 1  # --compare draws: it needs --plot


def metrics_args(endpoint: str, *extra: str) -> argparse.Namespace:
    """Parse `bobmimic metrics` options."""
    parser = argparse.ArgumentParser()
    client.add_arguments(parser)
    return parser.parse_args(["--connect", endpoint, "--run", RUN, "--timeout", "2", *extra])


MAIN = (
    "import argparse, sys\n"
    "from services.evaluator.service import add_arguments, main\n"
    "p = argparse.ArgumentParser(); add_arguments(p)\n"
    "sys.exit(main(p.parse_args(sys.argv[1:])))\n"
)


def test_zenoh_client_prints_what_the_service_serves(
    tmp_path: Path, dims: tuple[int, int], capsys: pytest.CaptureFixture[str]
) -> None:
    endpoint = free_endpoint()
    assert client.main(metrics_args(endpoint, "--json")) == 1  # no router yet
    assert "bobmimic metrics:" in capsys.readouterr().err
    with start_router([endpoint]), ZenohBus(connect=[endpoint]) as learner:
        serve_learner(learner, dims)
        learner.declare_token(keys.alive(RUN, "actor", "a1"))
        args = ["--connect", endpoint, "--run", RUN, "--run-dir", str(tmp_path), "--id", "e9"]
        proc = subprocess.Popen(
            [sys.executable, "-c", MAIN, *args, "--episodes", "2", "--every-versions", "1"],
            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
        )

        def evaluated() -> bool:
            publish_state(learner)  # again until the service, still starting, has subscribed
            answers = learner.get(keys.metrics(RUN, "latest"), timeout=0.5)
            return bool(answers) and bool(validate("metrics", answers[0]).payload["body"]["eval"])

        try:
            assert wait_for(evaluated, 60)
            assert wait_for(lambda: latest(learner)["live_actors"] == 1, 10)
            assert client.main(metrics_args(endpoint, "--json")) == 0
            printed = json.loads(capsys.readouterr().out)
            served = latest(learner)
            assert {**printed, "generated_at": 0} == {**served, "generated_at": 0}
            assert printed["eval"]["walk"]["episodes"] == 2 and printed["env_steps"] == 12000
            assert client.main(metrics_args(endpoint, "--run", "other")) == 1
            assert "no evaluator answered" in capsys.readouterr().err
        finally:
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=15) == 0
