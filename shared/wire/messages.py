"""Bus message schema: msgpack maps with a schema version, a kind and a payload.

On the wire every message is the msgpack map ``{"schema": SCHEMA, "kind": KIND, "payload": {..}}``.
numpy arrays travel as ``{"dtype": NAME, "shape": [..], "data": BYTES}`` (little-endian, C order;
NAME one of float32, float64, int32, int64, uint8, bool). Never Python lists, never pickle.
Senders call `encode(kind, payload)`, which checks the payload and raises `WireError` on a sender
bug. Receivers call `validate(kind, data, **dims)`, which returns a `Message` or None: a rejected
message is counted in ``bobmimic_messages_rejected_total{kind, cause}`` (``kind`` is the kind the
receiver expected) and logged once per cause per minute; it never raises for bad data.
Decoded arrays are read-only views on the received bytes; copy before writing into them.
Unknown extra payload fields are kept (forward compatibility) but never checked: fields dropped
from the schema (traj_chunk's chunk_id, env_steps, mass_scale, curriculum_version and motion_ids,
curriculum's max_episode_steps: no receiver read them) still arrive from older senders.

Payload fields per kind (T steps, B parallel envs; "[..]" are array shapes):

run_config (learner queryable ``config``)
    env          dict   opaque JSON-able environment config (finite numbers, str keys)
    obs_dim      int    >= 1
    act_dim      int    >= 1
    run          str    run name
    noise_correlation  float  optional (default 0): in [0, 1), the actors' exploration noise
                        correlation from one step to the next (PPOConfig.noise_correlation)
    steps_per_version  int  optional, >= 1: the env steps all actors together may send under
                        one weights version (the learner's storage; LearnerConfig.backpressure);
                        absent: actors never wait for newer weights

traj_chunk (actor -> learner, ``traj/<actor>``)
    actor_id            str
    policy_version      int    version of the weights that produced the actions
    policy_epoch        int    optional (default 0): the learner incarnation of those weights
    the arrays of shared.chunk.TrajectoryChunk (obs, actions, logp, rewards, terminated,
    truncated, terminal_obs), each with the dtype and shape its field declares and checked by
    its `check_chunk`; raw (unnormalised) observations

episode (actor -> curriculum, evaluator, ``episodes/<actor>``)
    actor_id str; length int (steps); return float; motion str; mass_scale float in (0, 1];
    terminated bool (fell, versus time limit); policy_version int

weights (learner -> actors, evaluator, ``weights``)
    version int; blob bytes (opaque safetensors from shared.rl); published_at float (unix time);
    epoch int, optional (default 0): the learner's incarnation, higher after every learner start.
    env_steps int, optional: the env steps the learner had received when it published them (the
    episode-length curriculum's clock; absent from a learner before it: actors keep full episodes).
    Weights are ordered by (epoch, version) (`weights_rank`): a restarted learner's weights
    supersede everything an older incarnation published, whatever checkpoint it resumed from.

curriculum (curriculum -> actors, ``curriculum``)
    version int; mass_scale float in (0, 1]; stage int

metrics (evaluator queryable ``metrics/**``)
    generated_at float (unix time); body dict (JSON-able)

All ints are >= 0 unless stated; all floats must be finite.
Rejection causes: decode, schema, kind, field, range, dtype, shape, nonfinite, too_large, stale,
unknown_actor, unsigned, bad_signature.

Signing: where ``BOBMIMIC_SIGNING_KEY`` is set (non-empty), `encode` signs what steers the actors
(the SIGNED kinds: run_config, weights, curriculum) with an envelope field ``sig``, the
HMAC-SHA256 under that key of the message packed without ``sig``, and `validate` rejects those
kinds unsigned ("unsigned") or signed otherwise ("bad_signature"). The receiver repacks the
envelope it unpacked: msgpack gives back our encoder's bytes exactly. Without the key nothing
is signed or checked (a ``sig`` is ignored). Other kinds are never signed.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import math
import os
from collections.abc import Callable, Container, Mapping
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from shared.chunk import CHUNK_FIELDS, ChunkError, check_chunk
from shared.wire.metrics import MESSAGES_REJECTED, RateLimitedLog

SCHEMA = 1
KINDS = ("run_config", "traj_chunk", "episode", "weights", "curriculum", "metrics")
MiB = 1 << 20
MAX_BYTES: Mapping[str, int] = {
    "run_config": 1 * MiB,
    "traj_chunk": 64 * MiB,
    "episode": 64 * 1024,
    "weights": 256 * MiB,
    "curriculum": 64 * 1024,
    "metrics": 4 * MiB,
}
DTYPES: Mapping[str, np.dtype] = {
    "float32": np.dtype("<f4"),
    "float64": np.dtype("<f8"),
    "int32": np.dtype("<i4"),
    "int64": np.dtype("<i8"),
    "uint8": np.dtype("u1"),
    "bool": np.dtype("?"),
}
ARRAY_FIELDS: Mapping[str, tuple[str, ...]] = {"traj_chunk": CHUNK_FIELDS}
VERSION_FIELD: Mapping[str, str] = {
    "traj_chunk": "policy_version",
    "episode": "policy_version",
    "weights": "version",
    "curriculum": "version",
}
ACTOR_KINDS = ("traj_chunk", "episode")
SIGNED = frozenset({"run_config", "weights", "curriculum"})
SIGNING_KEY_ENV = "BOBMIMIC_SIGNING_KEY"
MAX_NDIM = 8
MAX_STR = 256
MAX_JSON_DEPTH = 32
INT_MAX = 2**63 - 1

_log = logging.getLogger(__name__)
_rate_log = RateLimitedLog(_log)


class WireError(ValueError):
    """A message that breaks the schema; cause is one of the rejection causes."""

    def __init__(self, cause: str, detail: str) -> None:
        super().__init__(f"{cause}: {detail}")
        self.cause = cause
        self.detail = detail


@dataclass(frozen=True)
class Message:
    """A decoded, validated message."""

    kind: str
    payload: dict[str, Any]


# --- field checks -------------------------------------------------------------------------------


def _get(p: Mapping[str, Any], name: str) -> Any:
    if name not in p:
        raise WireError("field", f"missing {name!r}")
    return p[name]


def _int(p: Mapping[str, Any], name: str, lo: int = 0) -> int:
    v = _get(p, name)
    if isinstance(v, bool) or not isinstance(v, int):
        raise WireError("field", f"{name!r} is {type(v).__name__}, not int")
    if not lo <= v <= INT_MAX:
        raise WireError("range", f"{name!r}={v} outside [{lo}, {INT_MAX}]")
    return v


def _float(p: Mapping[str, Any], name: str) -> float:
    v = _get(p, name)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise WireError("field", f"{name!r} is {type(v).__name__}, not float")
    if not math.isfinite(v):
        raise WireError("nonfinite", f"{name!r}={v}")
    return float(v)


def _scale(p: Mapping[str, Any], name: str) -> float:
    v = _float(p, name)
    if not 0.0 < v <= 1.0:
        raise WireError("range", f"{name!r}={v} outside (0, 1]")
    return v


def _str(p: Mapping[str, Any], name: str) -> str:
    v = _get(p, name)
    if not isinstance(v, str) or not v:
        raise WireError("field", f"{name!r} is not a non-empty str")
    if len(v) > MAX_STR:
        raise WireError("range", f"{name!r} longer than {MAX_STR}")
    return v


def _bool(p: Mapping[str, Any], name: str) -> bool:
    v = _get(p, name)
    if not isinstance(v, bool):
        raise WireError("field", f"{name!r} is {type(v).__name__}, not bool")
    return v


def _bytes(p: Mapping[str, Any], name: str) -> bytes:
    v = _get(p, name)
    if not isinstance(v, bytes):
        raise WireError("field", f"{name!r} is {type(v).__name__}, not bytes")
    return v


def _check_json(v: Any, where: str, depth: int = 0) -> None:
    if depth > MAX_JSON_DEPTH:
        raise WireError("field", f"{where} nested deeper than {MAX_JSON_DEPTH}")
    if v is None or isinstance(v, (bool, int, str)):
        return
    if isinstance(v, float):
        if not math.isfinite(v):
            raise WireError("nonfinite", f"{where}={v}")
    elif isinstance(v, list):
        for i, item in enumerate(v):
            _check_json(item, f"{where}[{i}]", depth + 1)
    elif isinstance(v, dict):
        for key, item in v.items():
            if not isinstance(key, str):
                raise WireError("field", f"{where} has a non-str key")
            _check_json(item, f"{where}.{key}", depth + 1)
    else:
        raise WireError("field", f"{where} is {type(v).__name__}, not JSON-able")


def _json_dict(p: Mapping[str, Any], name: str) -> dict[str, Any]:
    v = _get(p, name)
    if not isinstance(v, dict):
        raise WireError("field", f"{name!r} is not a dict")
    _check_json(v, name)
    return v


def _expect_dim(name: str, got: int, expected: int | None) -> None:
    if expected is not None and got != expected:
        raise WireError("shape", f"{name}={got}, receiver expects {expected}")


# --- one check per kind -------------------------------------------------------------------------


def check_run_config(
    p: Mapping[str, Any], obs_dim: int | None = None, act_dim: int | None = None
) -> None:
    """Check a run_config payload; raise WireError if it breaks the schema."""
    _json_dict(p, "env")
    _str(p, "run")
    if "noise_correlation" in p:  # absent from a learner before it: independent noise
        rho = _float(p, "noise_correlation")
        if not 0.0 <= rho < 1.0:
            raise WireError("range", f"'noise_correlation'={rho} outside [0, 1)")
    if "steps_per_version" in p:  # absent: actors never wait for newer weights
        _int(p, "steps_per_version", lo=1)
    _expect_dim("obs_dim", _int(p, "obs_dim", lo=1), obs_dim)
    _expect_dim("act_dim", _int(p, "act_dim", lo=1), act_dim)


def check_traj_chunk(
    p: Mapping[str, Any], obs_dim: int | None = None, act_dim: int | None = None
) -> None:
    """Check a traj_chunk payload (fields, the chunk's declared dtypes and shapes, finiteness)."""
    _str(p, "actor_id")
    _int(p, "policy_version")
    if "policy_epoch" in p:
        _int(p, "policy_epoch")
    try:
        check_chunk(p, obs_dim, act_dim)
    except ChunkError as err:
        raise WireError(err.cause, str(err)) from None


def check_episode(p: Mapping[str, Any]) -> None:
    """Check an episode summary payload."""
    _str(p, "actor_id")
    _str(p, "motion")
    _int(p, "length")
    _int(p, "policy_version")
    _float(p, "return")
    _scale(p, "mass_scale")
    _bool(p, "terminated")


def check_weights(p: Mapping[str, Any]) -> None:
    """Check a weights payload (the blob itself is opaque here)."""
    _int(p, "version")
    _bytes(p, "blob")
    _float(p, "published_at")
    if "epoch" in p:
        _int(p, "epoch")
    if "env_steps" in p:
        _int(p, "env_steps")


def weights_rank(p: Mapping[str, Any]) -> tuple[int, int]:
    """Return the order of a valid weights payload: (learner epoch, version)."""
    return int(p.get("epoch", 0)), int(p["version"])


def check_curriculum(p: Mapping[str, Any]) -> None:
    """Check a curriculum update payload."""
    _int(p, "version")
    _int(p, "stage")
    _scale(p, "mass_scale")


def check_metrics(p: Mapping[str, Any]) -> None:
    """Check a metrics payload."""
    _float(p, "generated_at")
    _json_dict(p, "body")


CHECKS: Mapping[str, Callable[..., None]] = {
    "run_config": check_run_config,
    "traj_chunk": check_traj_chunk,
    "episode": check_episode,
    "weights": check_weights,
    "curriculum": check_curriculum,
    "metrics": check_metrics,
}
DIMS: Mapping[str, frozenset[str]] = {
    kind: frozenset({"obs_dim", "act_dim"}) if kind in ("run_config", "traj_chunk") else frozenset()
    for kind in KINDS
}


# --- arrays -------------------------------------------------------------------------------------


def _pack_array(a: np.ndarray) -> dict[str, Any]:
    name = a.dtype.name
    if name not in DTYPES:
        raise WireError("dtype", f"dtype {name} cannot travel")
    a = np.ascontiguousarray(a, dtype=DTYPES[name])
    return {"dtype": name, "shape": list(a.shape), "data": a.tobytes()}


def _unpack_array(name: str, v: Any) -> np.ndarray:
    if not isinstance(v, dict) or set(v) != {"dtype", "shape", "data"}:
        raise WireError("field", f"{name!r} is not an array map")
    dtype = DTYPES.get(v["dtype"]) if isinstance(v["dtype"], str) else None
    if dtype is None:
        raise WireError("dtype", f"{name!r} has unknown dtype {v['dtype']!r}")
    shape = v["shape"]
    valid = isinstance(shape, list) and len(shape) <= MAX_NDIM
    if not valid or not all(
        isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape
    ):
        raise WireError("shape", f"{name!r} has an invalid shape")
    data = v["data"]
    if not isinstance(data, bytes) or len(data) != math.prod(shape) * dtype.itemsize:
        raise WireError("shape", f"{name!r} data does not match shape {shape} of {v['dtype']}")
    return np.frombuffer(data, dtype=dtype).reshape(shape)


# --- signatures ---------------------------------------------------------------------------------


def signing_key() -> bytes | None:
    """Return the HMAC key from BOBMIMIC_SIGNING_KEY, or None where it is unset or empty."""
    key = os.environ.get(SIGNING_KEY_ENV, "")
    return key.encode() if key else None


def _signature(key: bytes, envelope: Mapping[str, Any]) -> bytes:
    """Return the HMAC-SHA256 of the envelope's schema, kind and payload, packed in that order."""
    unsigned = {name: envelope[name] for name in ("schema", "kind", "payload")}
    return hmac.new(key, msgpack.packb(unsigned, use_bin_type=True), hashlib.sha256).digest()


def _check_signature(obj: Mapping[str, Any], kind: str) -> None:
    """Raise WireError where a key is set and a SIGNED kind lacks that key's signature."""
    key = signing_key()
    if key is None or kind not in SIGNED:
        return
    sig = obj.get("sig")
    if sig is None:
        raise WireError("unsigned", f"{kind} without a signature, and a signing key is set")
    if not isinstance(sig, bytes) or not hmac.compare_digest(sig, _signature(key, obj)):
        raise WireError("bad_signature", f"{kind} not signed with this signing key")


# --- encode / decode / validate -----------------------------------------------------------------


def _plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (bytearray, memoryview)):
        return bytes(v)
    return v


def encode(kind: str, payload: Mapping[str, Any]) -> bytes:
    """Check payload against kind's schema, pack it and sign it (SIGNED kinds, with a key)."""
    if kind not in KINDS:
        raise WireError("kind", f"unknown kind {kind!r}")
    body = {k: _plain(v) for k, v in payload.items()}
    CHECKS[kind](body)
    body = {k: _pack_array(v) if isinstance(v, np.ndarray) else v for k, v in body.items()}
    envelope: dict[str, Any] = {"schema": SCHEMA, "kind": kind, "payload": body}
    key = signing_key()
    if key is not None and kind in SIGNED:
        envelope["sig"] = _signature(key, envelope)
    data = msgpack.packb(envelope, use_bin_type=True)
    if len(data) > MAX_BYTES[kind]:
        raise WireError("too_large", f"{kind} of {len(data)} bytes > {MAX_BYTES[kind]}")
    return data


def _unpack(data: Any, limit: int) -> dict[str, Any]:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError("decode", f"payload is {type(data).__name__}, not bytes")
    if len(data) > limit:
        raise WireError("too_large", f"{len(data)} bytes > {limit}")
    try:
        obj = msgpack.unpackb(data, raw=False)
    except Exception as err:  # msgpack raises several unrelated types on garbage
        raise WireError("decode", f"not msgpack ({type(err).__name__})") from None
    if not isinstance(obj, dict):
        raise WireError("decode", "not a msgpack map")
    return obj


def _open_envelope(obj: Mapping[str, Any], kind: str | None) -> tuple[str, dict[str, Any]]:
    if obj.get("schema") != SCHEMA or isinstance(obj.get("schema"), bool):
        raise WireError("schema", f"schema {obj.get('schema')!r}, expected {SCHEMA}")
    got = obj.get("kind")
    if got not in KINDS or (kind is not None and got != kind):
        raise WireError("kind", f"kind {got!r}, expected {kind or 'a known kind'}")
    payload = obj.get("payload")
    if not isinstance(payload, dict):
        raise WireError("field", "payload is not a map")
    return got, payload


def _check_context(
    kind: str, p: Mapping[str, Any], min_version: int | None, actors: Container[str] | None
) -> None:
    if min_version is not None and p[VERSION_FIELD[kind]] < min_version:
        raise WireError("stale", f"{VERSION_FIELD[kind]}={p[VERSION_FIELD[kind]]} < {min_version}")
    if actors is not None and p["actor_id"] not in actors:
        raise WireError("unknown_actor", f"actor {p['actor_id']!r} is not known")


def _check_call(
    kind: str, min_version: int | None, actors: Container[str] | None, dims: Mapping[str, Any]
) -> None:
    if kind not in KINDS:
        raise ValueError(f"unknown kind {kind!r}")
    if not set(dims) <= DIMS[kind]:
        raise ValueError(f"{kind} takes dims {sorted(DIMS[kind])}, got {sorted(dims)}")
    if min_version is not None and kind not in VERSION_FIELD:
        raise ValueError(f"{kind} has no version to compare with min_version")
    if actors is not None and kind not in ACTOR_KINDS:
        raise ValueError(f"{kind} has no actor_id to check")


def decode(
    data: bytes,
    kind: str | None = None,
    *,
    min_version: int | None = None,
    actors: Container[str] | None = None,
    max_bytes: int | None = None,
    **dims: int,
) -> Message:
    """Unpack and check a message (expected kind, receiver dims); raise WireError if it is bad."""
    if kind is not None:
        _check_call(kind, min_version, actors, dims)
    limit = max_bytes or (MAX_BYTES[kind] if kind else max(MAX_BYTES.values()))
    obj = _unpack(data, limit)
    got, payload = _open_envelope(obj, kind)
    _check_signature(obj, got)
    for name in ARRAY_FIELDS.get(got, ()):
        if name in payload:
            payload[name] = _unpack_array(name, payload[name])
    CHECKS[got](payload, **dims)
    _check_context(got, payload, min_version, actors)
    return Message(got, payload)


def reject(kind: str, cause: str, detail: str) -> None:
    """Count a rejected message of the expected kind and log it once per cause per minute."""
    MESSAGES_REJECTED.labels(kind=kind, cause=cause).inc()
    _rate_log.warning((kind, cause), "rejected %s message (%s): %s", kind, cause, detail)


def validate(
    kind: str,
    data: bytes,
    *,
    min_version: int | None = None,
    actors: Container[str] | None = None,
    max_bytes: int | None = None,
    **dims: int,
) -> Message | None:
    """Return the decoded message if it is a valid `kind`, else count the rejection and return None.

    dims: obs_dim, act_dim (run_config, traj_chunk). min_version rejects older versions as
    "stale"; actors rejects actor ids not in it as "unknown_actor". Bad data never raises; a
    wrong call (unknown kind or dim) raises ValueError.
    """
    _check_call(kind, min_version, actors, dims)
    try:
        return decode(
            data, kind, min_version=min_version, actors=actors, max_bytes=max_bytes, **dims
        )
    except WireError as err:
        reject(kind, err.cause, err.detail)
    except Exception as err:  # a check tripped on data it did not foresee: still bad data
        reject(kind, "decode", f"{type(err).__name__}: {err}")
    return None
