"""Nothing on the bus is trusted: malformed input on every topic is rejected and counted.

A learner and an actor run in this process on real Zenoh sessions (through an in-process router),
so that the Prometheus counters can be read directly; the test then checks that training goes on.
"""

import dataclasses
import resource
import threading
import time

import msgpack
import numpy as np
import pytest

from services.actor.service import ActorConfig, ActorService
from services.learner.service import LearnerConfig, LearnerService
from shared.rl.synthetic import synthetic_chunk
from shared.wire import keys
from shared.wire.bus import ZenohBus, start_router
from shared.wire.messages import encode
from shared.wire.metrics import value
from tests.support import free_port, shut_down, wait_for

RUN = "faults"


def rejected(kind: str, cause: str) -> float:
    return value("bobmimic_messages_rejected_total", kind=kind, cause=cause)


@pytest.fixture()
def system(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start_router([endpoint])
    buses = [ZenohBus(connect=[endpoint]) for _ in range(3)]
    config = LearnerConfig(
        run=RUN, run_dir=str(tmp_path), batch_samples=256, resume=False, queue_chunks=32
    )
    learner = LearnerService(buses[0], config, "learner")
    learner.start()
    actor = ActorService(
        buses[1], ActorConfig(run=RUN, envs=2, chunk=16, seed=0, curriculum_wait_s=0.2), "actor"
    )
    actor.start()
    stop = threading.Event()
    threads = [threading.Thread(target=actor.run, args=(stop,), daemon=True)]
    threads[0].start()
    yield learner, actor, buses[2]
    shut_down(stop, threads, buses, router)


def valid_chunk_payload(obs_dim: int, **changes) -> dict:
    chunk = synthetic_chunk(
        np.random.default_rng(0), steps=4, num_envs=2, obs_dim=obs_dim, act_dim=26
    )
    payload = {
        **chunk.as_dict(),
        "actor_id": "intruder",
        "policy_version": 0,
    }
    payload.update(changes)
    return payload


def raw(kind: str, payload: dict, schema: int = 1) -> bytes:
    """Pack a message by hand, bypassing encode()'s sender-side checks."""

    def pack_array(a):
        a = np.ascontiguousarray(a)
        return {"dtype": str(a.dtype), "shape": list(a.shape), "data": a.tobytes()}

    body = {k: pack_array(v) if isinstance(v, np.ndarray) else v for k, v in payload.items()}
    return msgpack.packb({"schema": schema, "kind": kind, "payload": body}, use_bin_type=True)


def test_malformed_input_on_every_topic_is_rejected_and_counted(system):
    learner, actor, intruder = system
    obs_dim = learner.obs_dim
    traj = keys.traj(RUN, "intruder")
    nan_rewards = valid_chunk_payload(obs_dim)
    nan_rewards["rewards"] = nan_rewards["rewards"].copy()
    nan_rewards["rewards"][0, 0] = np.nan
    cases = [
        (traj, b"\x00garbage\xff" * 10, "traj_chunk", "decode"),
        (traj, raw("traj_chunk", valid_chunk_payload(obs_dim), schema=99), "traj_chunk", "schema"),
        (traj, raw("telepathy", {"x": 1}), "traj_chunk", "kind"),
        (traj, raw("traj_chunk", valid_chunk_payload(obs_dim + 3)), "traj_chunk", "shape"),
        (traj, raw("traj_chunk", nan_rewards), "traj_chunk", "nonfinite"),
        (keys.weights(RUN), b"not weights", "weights", "decode"),
        (
            keys.curriculum(RUN),
            raw("curriculum", {"version": 99, "stage": 1, "mass_scale": 7.0}),
            "curriculum",
            "range",
        ),
        (keys.episodes(RUN, "intruder"), raw("episode", {"actor_id": "x"}), "episode", "field"),
    ]
    # No training during the barrage: an update would let the honest actor's chunks overflow
    # the queue, and a dropped message is counted as dropped, not as rejected by its cause.
    training = learner.config
    learner.config = dataclasses.replace(training, batch_samples=10**9)
    for key, data, kind, cause in cases:
        before = rejected(kind, cause)
        intruder.publish(key, data, block=True)
        deadline = time.monotonic() + 20
        while rejected(kind, cause) == before and time.monotonic() < deadline:
            learner.poll(0.05)  # keep the learner's queue drained, as its loop does
        assert rejected(kind, cause) > before, (kind, cause)
    learner.config = training
    assert actor.env.mass_scale <= 1.0 and actor.policy_version >= 0
    # Nothing crashed: the learner keeps training on the honest actor's chunks.
    version = learner.version
    deadline = time.monotonic() + 60
    while learner.version < version + 2 and time.monotonic() < deadline:
        learner.poll(0.1)
    assert learner.version >= version + 2
    assert learner.consumed_by_actor.get("intruder", 0) == 0


def test_foreign_weights_with_a_bad_blob_never_reach_the_actor(system):
    learner, actor, intruder = system
    version = actor.policy_version
    forged = encode(
        "weights", {"version": 10_000, "blob": b"\x00" * 1000, "published_at": time.time()}
    )
    intruder.publish(keys.weights(RUN), forged, block=True)
    time.sleep(2.0)
    assert actor.policy_version < 10_000
    assert actor.policy_version >= version


def test_a_flood_leaves_memory_bounded(system):
    learner, _, intruder = system
    data = encode(
        "traj_chunk", valid_chunk_payload(learner.obs_dim, policy_version=learner.version)
    )
    dropped_before = value("bobmimic_bus_dropped_total", key=keys.traj_all(RUN))
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for _ in range(3000):  # the learner is not polling: its queue fills and overflows
        intruder.publish(keys.traj(RUN, "flood"), data, block=True)
    wait_for(
        lambda: value("bobmimic_bus_dropped_total", key=keys.traj_all(RUN)) > dropped_before + 1000,
        30,
        "overflow to be counted",
    )
    assert learner._traj.qsize() <= learner.config.queue_chunks
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss_before) / 1024
    assert grown_mb < 200, f"resident memory grew by {grown_mb:.0f} MB"


def test_a_huge_chunk_is_rejected_before_decoding(tmp_path):
    """20 MB on a trajectory key, past the learner's chunk limit: counted as too_large."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        start_router([endpoint]),
        ZenohBus(connect=[endpoint]) as lbus,
        ZenohBus(connect=[endpoint]) as intruder,
    ):
        config = LearnerConfig(run=RUN, run_dir=str(tmp_path), resume=False)
        learner = LearnerService(lbus, config, "learner")
        learner.start()
        time.sleep(0.5)  # let the subscription reach the router
        before = rejected("traj_chunk", "too_large")
        intruder.publish(keys.traj(RUN, "intruder"), b"\x00" * (20 << 20), block=True)
        deadline = time.monotonic() + 30
        while rejected("traj_chunk", "too_large") == before and time.monotonic() < deadline:
            learner.poll(0.1)
        assert rejected("traj_chunk", "too_large") > before
        assert learner.version == 0 and len(learner.storage) == 0
