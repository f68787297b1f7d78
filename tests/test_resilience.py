"""Issue 11, in one process on real Zenoh: what arrives over the bus never stops a service.

Each test sends what a faulty or hostile peer could send (extreme but finite numbers, fields of
the wrong type, puts on wildcard keys, flooding ids, oversized history) to the real service
objects over a real router, and checks that it is bounded, rejected and counted, never fatal.
"""

from __future__ import annotations

import json
import math
import queue
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
import zenoh

from services.curriculum.rules import CurriculumConfig
from services.curriculum.service import CurriculumService, CurriculumServiceConfig
from services.evaluator.history import append_history, load_history
from services.evaluator.service import EvaluatorConfig, EvaluatorService
from services.learner.service import LearnerConfig, LearnerService
from services.statusline import StatusLine
from services.supervise import Child, GaveUp, RestartPolicy
from shared.rl.synthetic import synthetic_chunk
from shared.rundir import RunDir
from shared.wire import keys
from shared.wire.bus import Delivery, ZenohBus, start_router
from shared.wire.messages import encode, validate
from shared.wire.metrics import value
from tests.support import free_endpoint, wait_for

RUN = "resilience"


@pytest.fixture()
def zenoh_pair():
    """A router and two client sessions on it."""
    endpoint = free_endpoint()
    with (
        start_router([endpoint]),
        ZenohBus(connect=[endpoint]) as a,
        ZenohBus(connect=[endpoint]) as b,
    ):
        yield endpoint, a, b


@pytest.fixture()
def learner(tmp_path, zenoh_pair):
    """A started learner on a real session (small batches, no resume)."""
    _, bus, _ = zenoh_pair
    config = LearnerConfig(
        run=RUN, run_dir=str(tmp_path / "run"), batch_samples=64, resume=False, max_actors=16
    )
    service = LearnerService(bus, config, "learner")
    service.start()
    yield service
    service.close()


def chunk_data(learner: LearnerService, actor: str = "a", **changes) -> bytes:
    """Return an encoded, schema-valid chunk at the learner's epoch and version."""
    chunk = synthetic_chunk(
        np.random.default_rng(0), steps=4, num_envs=2, obs_dim=learner.obs_dim, act_dim=26
    )
    payload = {
        **chunk.as_dict(),
        "actor_id": actor,
        "policy_version": learner.version,
        "policy_epoch": learner.epoch,
    }
    for name, v in changes.items():
        scalar = name in chunk.as_dict() and not isinstance(v, np.ndarray)
        payload[name] = np.full_like(payload[name], v) if scalar else v
    return encode("traj_chunk", payload)


def evaluator_config(run_dir: Path, **changes) -> EvaluatorConfig:
    """Return the evaluator config of RUN in run_dir, with changes."""
    return EvaluatorConfig(run=RUN, run_dir=str(run_dir), **changes)


def status_message(body: dict) -> bytes:
    """Return a learner status message with body."""
    return encode("metrics", {"generated_at": time.time(), "body": body})


# ---- items 3 and 5: extreme but finite numbers; statistics never break a publish ------------


@pytest.mark.parametrize(
    ("field", "extreme"), [("logp", -1e4), ("rewards", 1e30), ("obs", 1e30), ("obs", -5e3)]
)
def test_extreme_finite_numbers_are_rejected_and_counted(learner, field, extreme):
    before = value("bobmimic_samples_dropped_total", cause="out_of_bounds")
    mean = learner.model.normalizer.mean.clone()
    assert not learner.consume(chunk_data(learner, **{field: extreme}))
    assert value("bobmimic_samples_dropped_total", cause="out_of_bounds") == before + 8
    assert len(learner.storage) == 0
    for _ in range(8):  # honest chunks still train, and the normaliser is not poisoned
        assert learner.consume(chunk_data(learner))
    learner.update()
    assert learner.version == 1
    assert torch.isfinite(learner.model.normalizer.mean).all()
    assert (learner.model.normalizer.mean - mean).abs().max() < 10.0


def test_a_nan_statistic_never_breaks_the_status(learner, zenoh_pair):
    _, _, observer = zenoh_pair
    sink = observer.subscribe(keys.learner_status(RUN))
    time.sleep(0.5)
    # Constant returns (zero reward, every step terminal) make the explained variance NaN.
    for _ in range(8):
        none = np.zeros((0, learner.obs_dim), np.float32)
        constant = {"rewards": 0.0, "terminated": True, "truncated": False, "terminal_obs": none}
        assert learner.consume(chunk_data(learner, **constant))
    stats = learner.update()
    assert math.isnan(stats["explained_variance"])
    learner._publish_status()
    body = {}
    while body.get("weights_version") != 1:  # (start's status, version 0, may arrive first)
        body = validate("metrics", sink.get(timeout=10).data).payload["body"]
    assert "explained_variance" not in body["update"] and "loss" in body["update"]


def test_nonfinite_weights_are_never_checkpointed(learner):
    with torch.no_grad():
        learner.model.log_std.fill_(float("nan"))
    assert not learner.checkpoint()
    assert not list(learner.run_dir.checkpoints.glob("ckpt-*.json"))


# ---- items 4 and 10: state and counters taken from payloads are bounded -----------------


def test_per_actor_tables_are_bounded(learner):
    for i in range(100):
        learner.consume(chunk_data(learner, actor=f"id-{i:03d}"))
    assert len(learner.consumed_by_actor) <= learner.config.max_actors
    learner._publish_status()  # still encodes


def test_a_chunk_counts_only_for_the_actor_whose_key_it_came_on(learner):
    """An actor id in a payload is only as good as the key it arrived on (the router's access
    control applies to keys): one that names another actor is dropped, counted."""
    own = keys.traj(RUN, "a")
    assert learner.consume(chunk_data(learner, actor="a"), own)
    assert not learner.consume(chunk_data(learner, actor="b"), own)
    assert learner.dropped()["wrong_sender"] == 8
    assert learner.consumed_by_actor.as_dict() == {"a": 8}


def test_env_steps_count_what_arrived_not_what_payloads_claim(tmp_path, zenoh_pair):
    _, bus, _ = zenoh_pair
    config = LearnerConfig(run=RUN, run_dir=str(tmp_path / "run"), batch_samples=10**6)
    first = LearnerService(bus, config, "first")
    first.start()
    first.consume(chunk_data(first, env_steps=2**62))
    assert first.env_steps() == 8
    first.consume(chunk_data(first, env_steps=1000))
    first.checkpoint()
    first.close()
    second = LearnerService(bus, config, "second")  # resumes: 16 steps so far
    second.start()
    second.consume(chunk_data(second, env_steps=1008))  # the same actor's cumulative count
    assert second.env_steps() == 24
    second.close()


# ---- item 12: one learner per run directory -----------------------------------------------


def test_a_second_learner_on_one_run_directory_refuses_to_start(learner, zenoh_pair):
    from services.common import RunDirLocked

    _, _, other = zenoh_pair
    second = LearnerService(other, learner.config, "second")
    with pytest.raises(RunDirLocked):
        second.start()


# ---- items 2 and the status line: nothing on the bus stops `up`; it tells the truth ---------


def test_the_status_line_survives_fields_that_are_not_numbers(zenoh_pair):
    _, up, intruder = zenoh_pair
    line = StatusLine(up, RUN)
    time.sleep(0.5)
    garbage = {
        "weights_version": "v9",
        "env_steps": [1, 2],
        "samples_consumed": {"a": 1},
        "policy_lag": None,
        "dropped": "lots",
    }
    intruder.publish(keys.learner_status(RUN), status_message(garbage))
    wait_for(lambda: line.refresh() and line.learner, 10, "the garbage status")
    assert "v0 |" in line.refresh()


def test_the_status_line_shows_trained_samples_and_warns_of_drops(zenoh_pair):
    _, up, learner = zenoh_pair
    line = StatusLine(up, RUN)
    time.sleep(0.5)
    for i in range(3):
        body = {
            "weights_version": 5,
            "env_steps": 10_000.0 * i,
            "samples_consumed": 4_000.0 * i,
            "dropped": {"old_epoch": 6_000.0 * i, "policy_lag": 0.0},
        }
        learner.publish(keys.learner_status(RUN), status_message(body))
        time.sleep(0.5)
        text = line.refresh()
    assert line.trained.value > 1000 and "samples/s trained" in text
    assert "WARNING learner dropping" in text and "old_epoch" in text


# ---- item 6: a put on a wildcard key --------------------------------------------------------


def test_a_put_on_a_wildcard_key_is_dropped_and_counted(tmp_path, zenoh_pair):
    endpoint, bus, _ = zenoh_pair
    evaluator = EvaluatorService(bus, evaluator_config(tmp_path, config_retry_seconds=60))
    evaluator.start()
    before = value("bobmimic_messages_rejected_total", kind="any", cause="wildcard_key")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(cfg) as raw:
        for expr in (f"{keys.root(RUN)}/*", f"{keys.root(RUN)}/**", f"{keys.root(RUN)}/status/*"):
            raw.put(expr, status_message({"weights_version": 1}))
        wait_for(
            lambda: (
                (evaluator.poll(0.1) or True)
                and value("bobmimic_messages_rejected_total", kind="any", cause="wildcard_key")
                >= before + 3
            ),
            20,
            "the wildcard puts to be counted",
        )
    evaluator.close()


# ---- items 7 and 14: the evaluator's history on disk ---------------------------------------


def entry(version: int, **extra) -> dict:
    """Return a complete history entry."""
    return {"evaluated_version": version, "generated_at": time.time(), "eval": {}, **extra}


def test_a_bad_history_never_stops_the_evaluator(tmp_path, zenoh_pair):
    _, bus, _ = zenoh_pair
    path = RunDir(tmp_path).eval_history
    huge = entry(1, dropped={f"cause-{i}": i for i in range(300_000)})  # over the message limit
    path.write_text(json.dumps(entry(0)) + "\n" + json.dumps(huge) + "\n")
    evaluator = EvaluatorService(bus, evaluator_config(tmp_path, config_retry_seconds=60))
    evaluator.start()  # before the fix: the history did not fit its message and start raised
    assert [e["evaluated_version"] for e in evaluator.history] == [0]
    evaluator.close()


def test_a_huge_learner_status_never_reaches_the_history(tmp_path, zenoh_pair):
    _, bus, _ = zenoh_pair
    evaluator = EvaluatorService(bus, evaluator_config(tmp_path))
    huge = {"weights_version": 3, "dropped": {f"c{i}": i for i in range(100_000)}}
    evaluator.on_learner_status(status_message(huge))
    assert len(evaluator.system()["dropped"]) <= 16
    assert len(json.dumps(evaluator.system())) < 4096


def test_a_torn_last_line_costs_only_itself(tmp_path):
    path = RunDir(tmp_path).eval_history
    path.write_text(json.dumps(entry(1)) + "\n" + json.dumps(entry(2))[:25])  # killed mid-write
    append_history(path, entry(3))
    assert [e["evaluated_version"] for e in load_history(path)] == [1, 3]


def test_temporary_files_of_killed_saves_are_removed(tmp_path, zenoh_pair):
    _, bus, _ = zenoh_pair
    checkpoints = RunDir(tmp_path / "run").checkpoints
    checkpoints.mkdir(parents=True)
    stale = checkpoints / ".ckpt-000000000007.safetensors.4242.tmp"
    stale.write_bytes(b"\x00" * 1000)
    learner = LearnerService(bus, LearnerConfig(run=RUN, run_dir=str(tmp_path / "run")), "l")
    learner.start()
    assert not stale.exists()
    learner.close()


def test_a_checkpoint_that_cannot_be_written_does_not_stop_the_learner(tmp_path, zenoh_pair):
    _, bus, _ = zenoh_pair
    run = tmp_path / "run"
    learner = LearnerService(bus, LearnerConfig(run=RUN, run_dir=str(run), resume=False), "l")
    learner.start()
    RunDir(run).checkpoints.write_text("not a directory")  # every save now fails with OSError
    assert not learner.checkpoint()
    learner.close()


# ---- item 8: the curriculum ---------------------------------------------------------------


def episode(actor: str, length: int) -> Delivery:
    """Return an episode delivery as actor's key delivers it."""
    payload = {
        "actor_id": actor,
        "length": length,
        "return": 1.0,
        "motion": "walk",
        "mass_scale": 0.01,
        "terminated": True,
        "policy_version": 0,
    }
    return Delivery(keys.episodes(RUN, actor), encode("episode", payload))


def curriculum(tmp_path: Path, bus: ZenohBus) -> CurriculumService:
    """Return a started curriculum service with the paper's rule (longest episode)."""
    rules = CurriculumConfig(rule="longest")
    config = CurriculumServiceConfig(run=RUN, run_dir=str(tmp_path), rules=rules)
    service = CurriculumService(bus, config, "c")
    service.start()
    return service


def test_absurd_episode_lengths_are_rejected(tmp_path, zenoh_pair):
    _, bus, _ = zenoh_pair
    service = curriculum(tmp_path, bus)
    before = value("bobmimic_messages_rejected_total", kind="episode", cause="range")
    assert service.handle(episode("a", 10**9)) is None
    assert value("bobmimic_messages_rejected_total", kind="episode", cause="range") == before + 1
    assert service.curriculum.state.stage == 0


def test_one_sender_cannot_advance_a_stage_alone(tmp_path, zenoh_pair):
    _, bus, actors = zenoh_pair
    for name in ("a", "b"):
        actors.declare_token(keys.alive(RUN, "actor", name))
    service = curriculum(tmp_path, bus)
    wait_for(lambda: service.refresh() or service.curriculum.required_senders == 2, 10, "2 live")
    for _ in range(50):
        service.handle(episode("a", 100))
    assert service.curriculum.state.stage == 0
    forged = Delivery(keys.episodes(RUN, "a"), episode("b", 100).data)  # b's id on a's key
    assert service.handle(forged) is None and service.curriculum.state.stage == 0
    assert service.handle(episode("b", 100)) is not None  # a second actor: the stage ends


# ---- item 11: byte-bounded queues ---------------------------------------------------------


def test_a_subscription_is_bounded_in_bytes(zenoh_pair):
    _, receiver, sender = zenoh_pair
    key = f"{keys.root(RUN)}/bytes"
    sink = receiver.subscribe(key, maxsize=1000, max_bytes=1 << 20)
    time.sleep(0.5)
    before = value("bobmimic_bus_dropped_total", key=key)
    for _ in range(40):
        sender.publish(key, b"\x00" * (100 << 10), block=True)
    wait_for(lambda: value("bobmimic_bus_dropped_total", key=key) >= before + 29, 20, "drops")
    held = 0
    while True:
        try:
            held += len(sink.get_nowait().data)
        except queue.Empty:
            break
    assert held <= 1 << 20


# ---- item 13: back-off and giving up --------------------------------------------------------


def supervise_until(child: Child, seconds: float, done: Callable[[], bool] = lambda: False) -> None:
    """Call child.check() every 50 ms until done() or seconds passed (GaveUp propagates)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not done():
        child.check()
        time.sleep(0.05)


def test_a_child_that_keeps_failing_fast_is_given_up(tmp_path):
    import sys

    policy = RestartPolicy(backoff_s=0.1, healthy_s=30.0, max_fast_failures=3)
    child = Child("doomed", [sys.executable, "-c", "raise SystemExit(3)"], tmp_path / "d.log")
    child.policy = policy
    child.start()
    with pytest.raises(GaveUp, match="doomed failed 3 times in a row"):
        supervise_until(child, 30)


def test_a_child_that_refuses_its_configuration_is_given_up_at_once(tmp_path):
    import sys

    code = "print('starting'); print('not resuming: runs/walk holds another setup'); exit(2)"
    child = Child("learner", [sys.executable, "-c", code], tmp_path / "l.log")
    child.start()
    with pytest.raises(GaveUp, match="learner refused to start: not resuming: runs/walk holds"):
        supervise_until(child, 30)
    assert child.restarts == 0


def test_a_healthy_run_resets_the_back_off(tmp_path):
    import sys

    policy = RestartPolicy(backoff_s=0.1, healthy_s=0.3, max_fast_failures=2)
    argv = [sys.executable, "-c", "import time; time.sleep(0.5)"]
    child = Child("steady", argv, tmp_path / "s.log", policy=policy)
    child.start()
    # It dies after each healthy run: the count resets, so it is never given up (at two).
    supervise_until(child, 60, lambda: child.restarts >= 3)
    assert child.restarts >= 3 and child.fast_failures == 0
    child.stop()


def test_a_child_killed_from_outside_is_restarted_and_never_given_up(tmp_path):
    """SIGKILL from outside (an operator, the chaos soak) is not the child's failure: killed
    again and again within healthy_s of each start, it is restarted every time."""
    import os
    import signal
    import sys

    policy = RestartPolicy(backoff_s=0.05, healthy_s=30.0, max_fast_failures=2)
    argv = [sys.executable, "-c", "import time; time.sleep(60)"]
    child = Child("victim", argv, tmp_path / "v.log", policy=policy)
    child.start()
    for _ in range(4):
        killed = child.process
        os.kill(killed.pid, signal.SIGKILL)
        killed.wait()
        supervise_until(child, 10, lambda killed=killed: child.process is not killed)
    assert child.restarts == 4 and child.fast_failures == 0
    child.stop()


BURN = "import time\nwhile time.process_time() < {seconds}: pass\n"
"""A program that uses ``seconds`` of CPU, however busy the machine, then exits."""


def test_a_childs_cpu_counts_the_processes_under_it_and_its_earlier_runs(tmp_path):
    """The CPU of a child is its own, that of every process under it (the evaluator's worker)
    and, after a restart, that of its earlier processes too; a process that idles adds none."""
    import os
    import subprocess
    import sys

    from services.supervise import tree_cpu_seconds

    burn = [sys.executable, "-c", BURN.format(seconds=0.6)]
    parent = (
        "import subprocess, sys, time\n"
        f"subprocess.Popen({burn!r})\n"  # a grandchild that burns; the parent idles
        "time.sleep(30)\n"
    )
    idle = subprocess.Popen([sys.executable, "-c", parent])
    try:
        deadline = time.monotonic() + 30
        while (tree_cpu_seconds(idle.pid) or 0.0) < 0.6 and time.monotonic() < deadline:
            time.sleep(0.1)
        tree = tree_cpu_seconds(idle.pid)
        own = Path(f"/proc/{idle.pid}/stat").read_text().rsplit(")", 1)[1].split()
        assert tree >= 0.6  # the grandchild's CPU, live or reaped, is the child's
        assert (int(own[11]) + int(own[12])) / os.sysconf("SC_CLK_TCK") < 0.5  # not its own
    finally:
        idle.kill()
        idle.wait()
    assert tree_cpu_seconds(idle.pid) is None  # gone: nothing to read

    policy = RestartPolicy(backoff_s=0.05, healthy_s=0.1, max_fast_failures=5)
    child = Child("burner", [sys.executable, "-c", BURN.format(seconds=0.3)], tmp_path / "b.log")
    child.policy = policy
    child.start()
    deadline = time.monotonic() + 60
    while child.restarts < 2 and time.monotonic() < deadline:
        child.sample_cpu()
        child.check()
        time.sleep(0.02)
    child.process.wait()
    child.sample_cpu()
    # two runs ended, about 0.3 s each and the interpreter's start (the last sample before
    # each death may be up to one poll short of it), and a third may have begun
    assert 0.5 <= child.cpu_seconds <= 1.2
    child.stop()


def test_the_cpu_line_gives_each_child_and_the_total_in_cores(tmp_path):
    from services.supervise import cpu_summary, read_cpu_summary

    a, b = Child("learner", [], tmp_path / "l.log"), Child("actor-0", [], tmp_path / "a.log")
    a.cpu_banked, a.cpu_last, b.cpu_last = 10.0, 20.0, 45.0
    line = cpu_summary([a, b], own_seconds=3.0, wall_s=60.0)
    assert line.startswith(
        "CPU over the run's 60 s, in cores on average: learner 0.50, actor-0 0.75"
    )
    assert ", up itself 0.05; 1.30 in all of the machine's " in line
    log = f"bobmimic up: started\n[ 60 s] v9 | ...\nbobmimic up: {line}\nbobmimic up: stopping\n"
    cores = read_cpu_summary(log)  # what `bench time-to-walk` keeps of a run
    assert cores == {"learner": 0.5, "actor-0": 0.75, "up": 0.05, "total": 1.3}
    assert read_cpu_summary("bobmimic up: stopping\n") == {}
