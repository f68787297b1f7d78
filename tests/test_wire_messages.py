"""Message schema: round trips of every kind and counted rejections that never raise."""

from __future__ import annotations

import logging
import subprocess
import sys

import msgpack
import numpy as np
import pytest

from shared.wire import messages as m
from shared.wire.metrics import RateLimitedLog, value

T, B, OBS, ACT = 4, 3, 5, 2


def traj_payload(**overrides: object) -> dict:
    """Return a valid traj_chunk payload, with fields replaced by overrides."""
    rng = np.random.default_rng(0)
    payload = {
        "actor_id": "a1",
        "policy_version": 3,
        "policy_epoch": 5,
        "obs": rng.standard_normal((T + 1, B, OBS), dtype=np.float32),
        "actions": rng.standard_normal((T, B, ACT), dtype=np.float32),
        "logp": rng.standard_normal((T, B), dtype=np.float32),
        "rewards": rng.random((T, B), dtype=np.float32),
        "terminated": np.zeros((T, B), dtype=bool),
        "truncated": np.eye(T, B, dtype=bool),
        "terminal_obs": np.ones((min(T, B), OBS), dtype=np.float32),  # one row per truncated
    }
    payload.update(overrides)
    return payload


PAYLOADS = {
    "run_config": {
        "env": {"motion": "walk", "dt": 0.033, "k": [1, 2]},
        "obs_dim": OBS,
        "act_dim": ACT,
        "run": "r1",
    },
    "traj_chunk": traj_payload(),
    "episode": {
        "actor_id": "a1",
        "length": 41,
        "return": 12.5,
        "motion": "walk",
        "mass_scale": 0.01,
        "terminated": True,
        "policy_version": 3,
    },
    "weights": {"version": 9, "blob": b"\x00safetensors" * 10, "published_at": 1.7e9},
    "curriculum": {"version": 2, "mass_scale": 0.26, "stage": 1},
    "metrics": {"generated_at": 1.7e9, "body": {"walk": {"success_rate": 0.5}}},
}


def rejected(kind: str, cause: str) -> float:
    """Return the rejection counter for kind and cause."""
    return value("bobmimic_messages_rejected_total", kind=kind, cause=cause)


def envelope(kind: str, payload: dict, schema: object = m.SCHEMA) -> bytes:
    """Pack a raw envelope without the encoder's checks (for forging bad messages)."""
    return msgpack.packb({"schema": schema, "kind": kind, "payload": payload}, use_bin_type=True)


def raw_traj(**overrides: object) -> dict:
    """Return the msgpack form of a traj_chunk payload with raw (unchecked) overrides."""
    body = msgpack.unpackb(m.encode("traj_chunk", traj_payload()), raw=False)["payload"]
    body.update(overrides)
    return body


def assert_rejected(kind: str, data: object, cause: str, **kwargs: object) -> None:
    """Assert validate returns None and counts exactly one rejection with cause."""
    before = rejected(kind, cause)
    assert m.validate(kind, data, **kwargs) is None
    assert rejected(kind, cause) == before + 1


@pytest.mark.parametrize("kind", m.KINDS)
def test_round_trip_every_kind(kind: str) -> None:
    msg = m.validate(kind, m.encode(kind, PAYLOADS[kind]))
    assert msg is not None and msg.kind == kind
    for name, sent in PAYLOADS[kind].items():
        got = msg.payload[name]
        if isinstance(sent, np.ndarray):
            assert got.dtype == sent.dtype and np.array_equal(got, sent)
        else:
            assert got == sent


def test_traj_chunk_dims_checked_by_receiver() -> None:
    data = m.encode("traj_chunk", PAYLOADS["traj_chunk"])
    assert m.validate("traj_chunk", data, obs_dim=OBS, act_dim=ACT) is not None
    assert_rejected("traj_chunk", data, "shape", obs_dim=OBS + 1)
    assert_rejected("traj_chunk", data, "shape", act_dim=ACT + 1)


def test_numpy_scalars_are_accepted_by_encode() -> None:
    payload = dict(PAYLOADS["episode"], length=np.int64(5), mass_scale=np.float32(0.5))
    assert m.validate("episode", m.encode("episode", payload)).payload["length"] == 5


@pytest.mark.parametrize(
    "data",
    [b"", b"\xc1\xc1garbage", b"\x93\x01\x02\x03", "not bytes", None, b"\xdf\xff\xff\xff\xff"],
)
def test_garbage_is_a_decode_rejection(data: object) -> None:
    assert_rejected("episode", data, "decode")


def test_wrong_schema_and_kind() -> None:
    assert_rejected("episode", envelope("episode", PAYLOADS["episode"], schema=2), "schema")
    assert_rejected("episode", envelope("episode", PAYLOADS["episode"], schema=True), "schema")
    assert_rejected("episode", envelope("gossip", PAYLOADS["episode"]), "kind")
    assert_rejected("episode", m.encode("curriculum", PAYLOADS["curriculum"]), "kind")


def raw_array(
    dtype: str, shape: tuple[int, ...], itemsize: int = 4, nbytes: int | None = None
) -> dict:
    """Return the wire form of an array of zeros, with nbytes of data if given."""
    size = itemsize * int(np.prod(shape)) if nbytes is None else nbytes
    return {"dtype": dtype, "shape": list(shape), "data": bytes(size)}


K = min(T, B)  # truncated rows in traj_payload


@pytest.mark.parametrize(
    ("overrides", "cause"),
    [
        ({"obs": raw_array("float64", (T + 1, B, OBS), itemsize=8)}, "dtype"),
        ({"obs": raw_array("object", (1,), itemsize=8)}, "dtype"),
        ({"terminated": raw_array("uint8", (T, B), itemsize=1)}, "dtype"),
        ({"logp": raw_array("float32", (T, B), nbytes=3)}, "shape"),
        ({"logp": raw_array("float32", (T + 1, B))}, "shape"),
        ({"actions": raw_array("float32", (T, B + 1, ACT))}, "shape"),
        ({"terminal_obs": raw_array("float32", (K + 1, OBS))}, "shape"),
        ({"terminal_obs": raw_array("float32", (K, OBS + 1))}, "shape"),
        ({"terminal_obs": raw_array("float32", (T, B, OBS))}, "shape"),
        ({"rewards": {"dtype": "float32", "shape": [-1], "data": b""}}, "shape"),
        ({"rewards": [[0.0] * B] * T}, "field"),
        ({"actor_id": 5}, "field"),
        ({"policy_version": True}, "field"),
        ({"policy_version": -1}, "range"),
        ({"policy_epoch": -1}, "range"),
        ({"obs": None}, "field"),
    ],
)
def test_bad_traj_fields(overrides: dict, cause: str) -> None:
    assert_rejected("traj_chunk", envelope("traj_chunk", raw_traj(**overrides)), cause)


def test_what_older_senders_still_send_is_accepted_unchecked() -> None:
    """Fields dropped from the schema (no receiver read them) pass through, whatever they hold."""
    old = {
        "chunk_id": -1,
        "env_steps": 1200,
        "mass_scale": float("inf"),
        "curriculum_version": 2,
        "motion_ids": raw_array("float32", (T, B + 1)),
    }
    msg = m.validate("traj_chunk", envelope("traj_chunk", raw_traj(**old)), obs_dim=OBS)
    assert msg is not None and msg.payload["chunk_id"] == -1
    stage = dict(PAYLOADS["curriculum"], max_episode_steps=0)
    assert m.validate("curriculum", m.encode("curriculum", stage)) is not None


def test_policy_epoch_is_optional() -> None:
    payload = {k: v for k, v in traj_payload().items() if k != "policy_epoch"}
    assert m.validate("traj_chunk", m.encode("traj_chunk", payload)) is not None


def test_the_run_configs_noise_correlation_is_optional_and_below_one() -> None:
    """A run config may name the actors' noise correlation (a learner before it did not); one
    of 1 or more (noise that never forgets its start) or below 0 is refused."""
    config = PAYLOADS["run_config"]
    for rho in (0.0, 0.5, 0.99):
        msg = m.validate("run_config", m.encode("run_config", dict(config, noise_correlation=rho)))
        assert msg is not None and msg.payload["noise_correlation"] == rho
    for rho in (1.0, -0.1, 3e9):
        bad = envelope("run_config", dict(config, noise_correlation=rho))
        assert_rejected("run_config", bad, "range")
    assert_rejected(
        "run_config", envelope("run_config", dict(config, noise_correlation="0.5")), "field"
    )


def test_the_run_configs_steps_per_version_is_optional_whole_and_positive() -> None:
    """The back-pressure budget (absent from a learner without it) is a count of steps: none
    (actors that would never send a step), a fraction or a string is refused."""
    config = PAYLOADS["run_config"]
    msg = m.validate("run_config", m.encode("run_config", dict(config, steps_per_version=32768)))
    assert msg is not None and msg.payload["steps_per_version"] == 32768
    for bad_value, cause in ((0, "range"), (-5, "range"), (1.5, "field"), ("8", "field")):
        bad = envelope("run_config", dict(config, steps_per_version=bad_value))
        assert_rejected("run_config", bad, cause)


def test_the_weights_env_steps_are_optional_whole_and_not_negative() -> None:
    """Weights may carry the learner's env steps (the episode-length curriculum's clock); a
    learner before them sent none. A count below zero, a fraction or a string is refused."""
    weights = PAYLOADS["weights"]
    assert "env_steps" not in weights and m.validate("weights", m.encode("weights", weights))
    msg = m.validate("weights", m.encode("weights", dict(weights, env_steps=4_000_000)))
    assert msg is not None and msg.payload["env_steps"] == 4_000_000
    assert_rejected("weights", envelope("weights", dict(weights, env_steps=-1)), "range")
    for bad in (1.5, "9", True):
        assert_rejected("weights", envelope("weights", dict(weights, env_steps=bad)), "field")


def test_a_bad_scale_is_rejected() -> None:
    episode = PAYLOADS["episode"]
    assert_rejected("episode", envelope("episode", dict(episode, mass_scale=0.0)), "range")
    inf = dict(episode, mass_scale=float("inf"))
    assert_rejected("episode", envelope("episode", inf), "nonfinite")


@pytest.mark.parametrize("field", ["obs", "rewards", "logp", "terminal_obs"])
def test_nan_in_arrays_is_rejected(field: str) -> None:
    bad = traj_payload()
    bad[field] = bad[field].copy()
    bad[field].flat[1] = np.nan
    with pytest.raises(m.WireError):
        m.encode("traj_chunk", bad)
    packed = {"dtype": "float32", "shape": list(bad[field].shape), "data": bad[field].tobytes()}
    assert_rejected("traj_chunk", envelope("traj_chunk", raw_traj(**{field: packed})), "nonfinite")


def test_nan_in_json_body_and_missing_field() -> None:
    body = dict(PAYLOADS["metrics"], body={"x": [1.0, float("nan")]})
    assert_rejected("metrics", envelope("metrics", body), "nonfinite")
    episode = {k: v for k, v in PAYLOADS["episode"].items() if k != "motion"}
    assert_rejected("episode", envelope("episode", episode), "field")


def test_huge_message_rejected_before_decoding() -> None:
    data = b"\xff" * (m.MAX_BYTES["curriculum"] + 1)
    assert_rejected("curriculum", data, "too_large")
    weights = m.encode("weights", dict(PAYLOADS["weights"], blob=bytes(2048)))
    assert_rejected("weights", weights, "too_large", max_bytes=1024)
    assert m.validate("weights", weights) is not None


def test_stale_and_unknown_actor() -> None:
    data = m.encode("episode", PAYLOADS["episode"])
    assert m.validate("episode", data, min_version=3, actors={"a1"}) is not None
    assert_rejected("episode", data, "stale", min_version=4)
    before = rejected("episode", "unknown_actor")
    assert m.validate("episode", data, actors={"a2"}) is None
    assert rejected("episode", "unknown_actor") == before + 1


def test_sender_bugs_raise_at_encode() -> None:
    with pytest.raises(m.WireError):
        m.encode("traj_chunk", traj_payload(obs=np.zeros((T + 1, B, OBS))))  # float64
    with pytest.raises(m.WireError):
        m.encode("nope", {})
    with pytest.raises(ValueError):
        m.validate("episode", b"", obs_dim=3)  # a receiver bug, not bad data


def test_rl_trajectory_chunk_travels() -> None:
    from shared.chunk import TrajectoryChunk, check_chunk

    payload = traj_payload()
    chunk = TrajectoryChunk.from_arrays(payload)
    check_chunk(chunk.as_dict(), OBS, ACT)
    assert set(payload) - set(chunk.as_dict()) == {"actor_id", "policy_version", "policy_epoch"}
    msg = m.validate("traj_chunk", m.encode("traj_chunk", {**payload, **chunk.as_dict()}))
    assert msg is not None and np.array_equal(msg.payload["terminal_obs"], chunk.terminal_obs)


def test_rate_limited_log_logs_once_per_key(caplog: pytest.LogCaptureFixture) -> None:
    log = RateLimitedLog(logging.getLogger("test.ratelimit"), interval_s=60.0)
    with caplog.at_level(logging.WARNING, logger="test.ratelimit"):
        assert [log.warning("a", "x"), log.warning("a", "x"), log.warning("b", "y")] == [
            True,
            False,
            True,
        ]
    assert [r.getMessage() for r in caplog.records] == ["x", "y"]


def test_the_schema_needs_no_torch() -> None:
    """The chunk declaration is numpy only: `bobmimic metrics` and the curriculum stay light."""
    code = "import sys, shared.wire.messages; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
