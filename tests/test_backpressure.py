"""Back-pressure across the bus: with the learner's `backpressure` each actor stops at its share
of the steps the learner's storage takes per weights version and goes on when newer weights
come; without it the actors run on and the learner drops, and says it drops, what overflows its
storage. Real Zenoh sessions through an in-process router, real MuJoCo."""

import threading
import time

import pytest

from services.actor.service import ActorConfig, ActorService
from services.learner.service import LearnerConfig, LearnerService
from services.statusline import dropped_transitions
from shared.wire.bus import ZenohBus, start_router
from tests.support import free_port, shut_down

RUN = "pressure"
BATCH = 256
STORAGE = 4 * BATCH  # the learner's storage: what all actors together may send per version
CHUNK = 2 * 16  # transitions per chunk: 2 envs x 16 steps


@pytest.fixture()
def start(tmp_path):
    """Return a function that starts a learner and ``actors`` actor threads (the learner is
    never polled unless a test does it)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start_router([endpoint])
    buses, stop, threads = [], threading.Event(), []

    def start_system(backpressure: bool, actors: int = 1, wait_s: float = 60.0):
        buses.extend(ZenohBus(connect=[endpoint]) for _ in range(1 + actors))
        config = LearnerConfig(
            run=RUN,
            run_dir=str(tmp_path),
            batch_samples=BATCH,
            resume=False,
            queue_chunks=128,
            backpressure=backpressure,
        )
        learner = LearnerService(buses[0], config, "learner")
        learner.start()
        started = []
        for i in range(actors):
            actor_config = ActorConfig(
                run=RUN, envs=2, chunk=16, seed=i, curriculum_wait_s=0.0, version_wait_s=wait_s
            )
            actor = ActorService(buses[1 + i], actor_config, f"actor-{i}")
            actor.start()
            started.append(actor)
        for actor in started:  # all tokens are up: every share is counted over all of them
            threads.append(threading.Thread(target=actor.run, args=(stop,), daemon=True))
            threads[-1].start()
        return learner, started

    yield start_system
    shut_down(stop, threads, buses, router)


def _settle(actors, seconds: float = 1.5) -> list[int]:
    """Wait until no actor's step count moved for ``seconds``; return the counts."""
    deadline = time.monotonic() + 60
    counts = [a.env_steps for a in actors]
    while time.monotonic() < deadline:
        time.sleep(seconds)
        now = [a.env_steps for a in actors]
        if now == counts:
            return now
        counts = now
    raise AssertionError(f"the actors never stopped: {counts} steps")


def test_an_actor_waits_at_the_storages_size_and_goes_on_with_newer_weights(start):
    learner, (actor,) = start(backpressure=True)
    assert actor.steps_per_version == STORAGE
    assert _settle([actor]) == [STORAGE]  # whole chunks: STORAGE is 32 of them
    assert actor.waited_s > 0
    deadline = time.monotonic() + 60
    while actor.policy_version < 1 and time.monotonic() < deadline:
        learner.poll(0.05)  # takes the stored steps, trains, publishes v1
    assert actor.policy_version >= 1
    assert learner.dropped()["storage_full"] == 0
    steps = _settle([actor])
    assert STORAGE < steps[0] <= STORAGE * (1 + learner.version)


def test_two_actors_share_the_storage(start):
    _, actors = start(backpressure=True, actors=2)
    assert _settle(actors) == [STORAGE // 2, STORAGE // 2]


def test_a_learner_that_sends_nothing_newer_holds_its_actors_back_only_for_a_while(start):
    """Past version_wait_s the actor goes on, one chunk per wait: a learner that stopped
    publishing does not stall it for good."""
    wait_s = 0.3
    _, (actor,) = start(backpressure=True, wait_s=wait_s)
    deadline = time.monotonic() + 60
    while actor.env_steps < STORAGE + 3 * CHUNK and time.monotonic() < deadline:
        time.sleep(0.1)
    assert actor.env_steps >= STORAGE + 3 * CHUNK
    assert actor.policy_version == 0
    # It waited out its full share and each of the three chunks past it.
    assert actor.waited_s >= 3 * wait_s


def test_without_backpressure_the_actors_run_on_and_the_overflow_is_counted(start):
    learner, (actor,) = start(backpressure=False)
    assert actor.steps_per_version is None
    deadline = time.monotonic() + 60
    while actor.env_steps < 2 * STORAGE and time.monotonic() < deadline:
        time.sleep(0.1)
    assert actor.env_steps >= 2 * STORAGE
    learner.poll(0.5)  # one queue's worth: more than the storage holds
    dropped = learner.dropped()["storage_full"]
    assert dropped > 0 and dropped % CHUNK == 0
    # Every step received is trained on, still stored or counted as dropped: none vanishes.
    kept = learner.counters["samples_consumed"] + len(learner.storage)
    assert learner.steps_received == kept + dropped
    assert dropped_transitions({"dropped": learner.dropped()}) == dropped  # `up` warns of it
