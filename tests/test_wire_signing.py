"""Signed weights, curriculum and run config (issue 11, item 15): what steers the actors.

With BOBMIMIC_SIGNING_KEY set, encode signs the SIGNED kinds and validate rejects them unsigned
or signed under another key, counted by cause; without it nothing is signed or checked. Forged
messages are packed here as a foreign publisher would pack them (by hand, with its own key or
none), and on real Zenoh a real actor must ignore them and apply what the real learner signs.
"""

from __future__ import annotations

import hashlib
import hmac
import threading
import time

import msgpack
import pytest

from services.actor.service import ActorConfig, ActorService
from services.learner.service import LearnerConfig, LearnerService
from shared.wire import keys
from shared.wire import messages as m
from shared.wire.bus import ZenohBus, start_router
from shared.wire.metrics import value
from tests.support import free_endpoint, shut_down, wait_for

KEY = "test-signing-key-not-a-secret"
RUN = "signing"
PAYLOADS = {
    "run_config": {"env": {"motion": "walk"}, "obs_dim": 5, "act_dim": 2, "run": "r1"},
    "weights": {"version": 9, "blob": b"\x00safetensors" * 10, "published_at": 1.7e9, "epoch": 3},
    "curriculum": {"version": 2, "mass_scale": 0.26, "stage": 1},
    "episode": {
        "actor_id": "a1",
        "length": 41,
        "return": 12.5,
        "motion": "walk",
        "mass_scale": 0.5,
        "terminated": True,
        "policy_version": 3,
    },
    "metrics": {"generated_at": 1.7e9, "body": {"walk": {"success_rate": 0.5}}},
}


def forge(kind: str, payload: dict, key: bytes | None) -> bytes:
    """Pack a message as a foreign publisher would: unsigned, or HMAC-signed under key."""
    envelope = {"schema": m.SCHEMA, "kind": kind, "payload": payload}
    if key is not None:
        packed = msgpack.packb(envelope, use_bin_type=True)
        envelope["sig"] = hmac.new(key, packed, hashlib.sha256).digest()
    return msgpack.packb(envelope, use_bin_type=True)


def rejected(kind: str, cause: str) -> float:
    """Return the rejection counter of kind and cause."""
    return value("bobmimic_messages_rejected_total", kind=kind, cause=cause)


def assert_rejected(kind: str, data: bytes, cause: str) -> None:
    """Assert validate returns None for data and counts one rejection with cause."""
    before = rejected(kind, cause)
    assert m.validate(kind, data) is None
    assert rejected(kind, cause) == before + 1


@pytest.mark.parametrize("kind", sorted(PAYLOADS))
def test_under_a_key_only_the_steering_kinds_are_signed(kind: str, monkeypatch):
    monkeypatch.setenv(m.SIGNING_KEY_ENV, KEY)
    data = m.encode(kind, PAYLOADS[kind])
    assert ("sig" in msgpack.unpackb(data, raw=False)) == (kind in m.SIGNED)
    assert m.validate(kind, data).payload == PAYLOADS[kind]
    assert data == forge(kind, PAYLOADS[kind], KEY.encode() if kind in m.SIGNED else None)


@pytest.mark.parametrize("kind", sorted(m.SIGNED))
def test_under_a_key_unsigned_and_foreign_signatures_are_rejected(kind: str, monkeypatch):
    monkeypatch.setenv(m.SIGNING_KEY_ENV, KEY)
    payload = PAYLOADS[kind]
    assert_rejected(kind, forge(kind, payload, None), "unsigned")
    assert_rejected(kind, forge(kind, payload, b"another-key"), "bad_signature")
    tampered = msgpack.unpackb(m.encode(kind, payload), raw=False)
    tampered["payload"]["run" if kind == "run_config" else "version"] = (
        "r2" if kind == "run_config" else 10_000
    )
    assert_rejected(kind, msgpack.packb(tampered, use_bin_type=True), "bad_signature")
    not_bytes = msgpack.unpackb(m.encode(kind, payload), raw=False)
    not_bytes["sig"] = "a signature"
    assert_rejected(kind, msgpack.packb(not_bytes, use_bin_type=True), "bad_signature")


@pytest.mark.parametrize("unset", ["absent", "empty"])
def test_without_a_key_nothing_is_signed_or_checked(unset: str, monkeypatch):
    if unset == "empty":
        monkeypatch.setenv(m.SIGNING_KEY_ENV, "")
    else:
        monkeypatch.delenv(m.SIGNING_KEY_ENV, raising=False)
    assert "sig" not in msgpack.unpackb(m.encode("weights", PAYLOADS["weights"]), raw=False)
    for key in (None, b"any-key"):
        assert m.validate("weights", forge("weights", PAYLOADS["weights"], key)) is not None


@pytest.fixture()
def signed_system(tmp_path, monkeypatch):
    """A learner and an actor on real Zenoh with a signing key, and a foreign session."""
    monkeypatch.setenv(m.SIGNING_KEY_ENV, KEY)
    endpoint = free_endpoint()
    router = start_router([endpoint])
    buses = [ZenohBus(connect=[endpoint]) for _ in range(3)]
    config = LearnerConfig(run=RUN, run_dir=str(tmp_path), batch_samples=128, resume=False)
    learner = LearnerService(buses[0], config, "learner")
    learner.start()
    actor = ActorService(
        buses[1], ActorConfig(run=RUN, envs=2, chunk=16, seed=0, curriculum_wait_s=0.2), "actor"
    )
    actor.start()  # it fetched the signed config and weights
    stop = threading.Event()
    thread = threading.Thread(target=actor.run, args=(stop,), daemon=True)
    thread.start()
    yield learner, actor, buses[2]
    shut_down(stop, [thread], buses, router)


def test_a_real_actor_ignores_forged_weights_and_curriculum_and_applies_signed_ones(
    signed_system,
):
    learner, actor, foreign = signed_system
    (data,) = foreign.get(keys.weights(RUN))  # anyone may read the learner's weights ...
    genuine = m.validate("weights", data).payload
    forged = dict(genuine, version=10_000, epoch=genuine["epoch"] + 1, published_at=time.time())
    stage = {"version": 50, "stage": 3, "mass_scale": 0.5}
    for key, cause in ((None, "unsigned"), (b"the-forger's-key", "bad_signature")):
        for kind, payload, topic in (
            ("weights", forged, keys.weights(RUN)),
            ("curriculum", stage, keys.curriculum(RUN)),
        ):
            before = rejected(kind, cause)
            foreign.publish(topic, forge(kind, payload, key), block=True)
            wait_for(lambda k=kind, c=cause, b=before: rejected(k, c) > b, 30, f"{cause} {kind}")
    # ... but what it republishes, however newer it claims to be, never reaches the policy.
    assert (actor.policy_epoch, actor.policy_version) == (learner.epoch, 0)
    assert actor.env.mass_scale != 0.5
    # Signed updates are applied: the learner's next weights and a curriculum service's stage.
    foreign.publish(keys.curriculum(RUN), m.encode("curriculum", stage), block=True)
    wait_for(lambda: learner.poll(0.05) or learner.version >= 1, 120, "a PPO update", 0.0)
    wait_for(lambda: actor.policy_version == learner.version, 30, "the actor to take v1")
    assert actor.policy_epoch == learner.epoch
    wait_for(lambda: actor.env.mass_scale == 0.5, 30, "the signed stage")
