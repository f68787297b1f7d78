"""The episode-length curriculum across the bus: actors end their episodes at the time limit of
the env steps the learner's weights carry, on real Zenoh sessions through an in-process router."""

import threading
import time

import pytest

from services.actor.service import ActorConfig, ActorService
from services.learner.service import LearnerConfig, LearnerService
from shared.env.config import EnvConfig, TerminationConfig
from shared.wire import keys
from shared.wire.bus import ZenohBus, start_router
from shared.wire.messages import encode
from tests.support import free_port, shut_down

RUN = "limits"
TERMINATION = TerminationConfig(
    episode_seconds=10.0, limit_start_seconds=0.5, limit_anneal_steps=20_000
)


@pytest.fixture()
def system(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start_router([endpoint])
    buses = [ZenohBus(connect=[endpoint]) for _ in range(3)]
    config = LearnerConfig(
        run=RUN,
        run_dir=str(tmp_path),
        batch_samples=256,
        resume=False,
        queue_chunks=32,
        env=EnvConfig(termination=TERMINATION),
    )
    learner = LearnerService(buses[0], config, "learner")
    learner.start()
    actor = ActorService(
        buses[1], ActorConfig(run=RUN, envs=2, chunk=16, seed=0, curriculum_wait_s=0.2), "actor"
    )
    actor.start()
    stop = threading.Event()
    thread = threading.Thread(target=actor.run, args=(stop,), daemon=True)
    yield learner, actor, buses[2], stop, thread
    shut_down(stop, [thread], buses, router)


def test_actors_follow_the_learners_env_steps_to_longer_episodes(system):
    learner, actor, intruder, _, thread = system
    dt = actor.env.config.control_dt
    assert actor.env.terminations.max_steps == round(0.5 / dt)  # weights v0 carry 0 steps
    thread.start()
    deadline = time.monotonic() + 120
    while (learner.env_steps() < 4_000 or actor.policy_version < 3) and time.monotonic() < deadline:
        learner.poll(0.05)
    assert actor.policy_version >= 3, "the actor never took newer weights"
    # Weights v3 or later carry at least the steps of three updates of 256 samples.
    seen = actor.env.terminations.max_steps
    assert round(TERMINATION.time_limit(3 * 256) / dt) <= seen
    assert seen <= round(TERMINATION.time_limit(learner.env_steps()) / dt)
    assert seen > round(0.5 / dt)


def test_weights_whose_blob_fails_leave_the_time_limit_as_it_was(system):
    """A forged weights message claiming the curriculum is over moves nothing when its blob is
    not weights: the count is taken only with weights the actor could load."""
    _, actor, intruder, _, thread = system
    before = actor.env.terminations.max_steps
    forged = {"version": 10_000, "blob": b"\x00" * 1000, "published_at": time.time()}
    intruder.publish(
        keys.weights(RUN), encode("weights", dict(forged, env_steps=10**9)), block=True
    )
    thread.start()
    time.sleep(2.0)
    assert actor.policy_version < 10_000
    assert actor.env.terminations.max_steps == before
