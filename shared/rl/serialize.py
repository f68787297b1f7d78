"""Policy weights and normaliser to bytes and back: safetensors with a JSON header, no pickle."""

from __future__ import annotations

import json
from typing import Any

import safetensors.torch
import torch
from torch import Tensor

from shared.rl.config import ACTIVATIONS
from shared.rl.model import ActorCritic

FORMAT = "bobmimic.actor_critic"
FORMAT_VERSION = 1
_META_KEY = "bobmimic"


class WeightsError(ValueError):
    """Serialised weights are malformed or do not fit the model; the message names the problem."""


def model_metadata(model: ActorCritic) -> dict[str, Any]:
    """Return the JSON-able description from which model_from_metadata rebuilds the model."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "obs_dim": model.obs_dim,
        "act_dim": model.act_dim,
        "hidden_sizes": list(model.hidden_sizes),
        "critic_hidden_sizes": list(model.critic_hidden_sizes),
        "activation": model.activation,
        "obs_clip": model.obs_clip,
        "critic_inputs": model.critic_inputs,
        "value_scale": model.value_scale is not None,
        "state_std": model.std_head is not None,
    }


def read_model_metadata(meta: Any) -> dict[str, Any]:
    """Validate a model description and return it with what older files lack filled in
    (`critic_hidden_sizes`: the policy's widths; `critic_inputs`: none; `value_scale` and
    `state_std`: off); raise WeightsError naming a bad field."""
    if not isinstance(meta, dict):
        raise WeightsError("metadata must be a JSON object")
    older = {
        "critic_hidden_sizes": meta.get("hidden_sizes"),
        "critic_inputs": 0,
        "value_scale": False,
        "state_std": False,
    }
    meta = {**older, **meta}
    _check_metadata(meta)
    return meta


def model_from_metadata(meta: dict[str, Any]) -> ActorCritic:
    """Build a freshly initialised ActorCritic of the shape that metadata describes."""
    return _build(read_model_metadata(meta))


def _build(meta: dict[str, Any]) -> ActorCritic:
    """Build the ActorCritic of an already validated description."""
    return ActorCritic(
        meta["obs_dim"],
        meta["act_dim"],
        tuple(meta["hidden_sizes"]),
        meta["activation"],
        obs_clip=float(meta["obs_clip"]),
        critic_hidden_sizes=tuple(meta["critic_hidden_sizes"]),
        critic_inputs=meta["critic_inputs"],
        value_scale=meta["value_scale"],
        state_std=meta["state_std"],
    )


def state_tensors(model: ActorCritic) -> dict[str, Tensor]:
    """Return the model's state (parameters and normaliser buffers) as contiguous CPU tensors."""
    return {name: t.detach().cpu().contiguous() for name, t in model.state_dict().items()}


def weights_to_bytes(model: ActorCritic, version: int) -> bytes:
    """Serialise weights, normaliser and shape metadata, tagged with the policy version."""
    meta = {**model_metadata(model), "version": int(version)}
    return safetensors.torch.save(state_tensors(model), metadata={_META_KEY: json.dumps(meta)})


def load_weights(model: ActorCritic, data: bytes) -> int:
    """Validate data against model, copy it into model and return the policy version."""
    meta, tensors = _read_weights(data)
    expected = model_metadata(model)
    for key, value in expected.items():
        if meta.get(key) != value:
            raise WeightsError(f"metadata {key}={meta.get(key)!r}, this model has {value!r}")
    check_state(model, tensors)
    model.load_state_dict(tensors)
    return meta["version"]


def model_from_bytes(data: bytes, device: torch.device | str = "cpu") -> tuple[ActorCritic, int]:
    """Build the model that data describes, load it and return (model, policy version)."""
    meta, tensors = _read_weights(data)
    with torch.device("meta"):  # shapes only: nothing is allocated before validation
        model = _build(meta)  # validated by _read_weights
    check_state(model, tensors)
    model = model.to_empty(device=device)
    model.load_state_dict(tensors)
    return model, meta["version"]


def check_state(model: ActorCritic, tensors: dict[str, Tensor]) -> None:
    """Raise WeightsError unless tensors match model's state names, shapes, dtypes and are sane."""
    expected = model.state_dict()
    missing, unknown = expected.keys() - tensors.keys(), tensors.keys() - expected.keys()
    if missing or unknown:
        raise WeightsError(f"tensor names: missing {sorted(missing)}, unknown {sorted(unknown)}")
    for name, ref in expected.items():
        t = tensors[name]
        if name == "normalizer.count" and t.ndim == 0:  # one count for all (older blobs)
            ref = ref[0]
        if t.shape != ref.shape or t.dtype != ref.dtype:
            raise WeightsError(
                f"{name}: {t.dtype} {list(t.shape)}, expected {ref.dtype} {list(ref.shape)}"
            )
        if not torch.isfinite(t).all():
            raise WeightsError(f"{name}: contains NaN or infinite values")
    if (tensors["normalizer.var"] < 0).any() or (tensors["normalizer.count"] < 0).any():
        raise WeightsError("normalizer: negative variance or count")


def read_safetensors(data: bytes) -> tuple[dict[str, str], dict[str, Tensor]]:
    """Parse a safetensors blob into (header metadata, tensors), raising WeightsError if broken."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WeightsError(f"expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) < 8:
        raise WeightsError(f"blob of {len(data)} bytes is too short for a safetensors header")
    header_len = int.from_bytes(data[:8], "little")
    if 8 + header_len > len(data):
        raise WeightsError(f"truncated blob: header needs {8 + header_len} bytes, got {len(data)}")
    try:
        header = json.loads(data[8 : 8 + header_len])
        tensors = safetensors.torch.load(data)
    except Exception as err:  # safetensors raises its own untyped error
        raise WeightsError(f"unreadable safetensors blob: {err}") from err
    return header.get("__metadata__") or {}, tensors


def _read_weights(data: bytes) -> tuple[dict[str, Any], dict[str, Tensor]]:
    metadata, tensors = read_safetensors(data)
    try:
        meta = json.loads(metadata[_META_KEY])
    except (KeyError, ValueError) as err:
        raise WeightsError(f"missing or invalid {_META_KEY!r} JSON metadata") from err
    meta = read_model_metadata(meta)
    if not _is_int(meta.get("version")) or meta["version"] < 0:
        raise WeightsError(f"version must be a non-negative integer, got {meta.get('version')!r}")
    return meta, tensors


def _check_metadata(meta: dict[str, Any]) -> None:
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise WeightsError(
            f"format {meta.get('format')!r} v{meta.get('format_version')!r}, "
            f"expected {FORMAT!r} v{FORMAT_VERSION}"
        )
    for key in ("obs_dim", "act_dim"):
        if not _is_int(meta.get(key)) or meta[key] < 1:
            raise WeightsError(f"{key} must be a positive integer, got {meta.get(key)!r}")
    for key in ("hidden_sizes", "critic_hidden_sizes"):
        hidden = meta.get(key)
        widths = isinstance(hidden, list) and all(_is_int(h) and h > 0 for h in hidden)
        if not widths or not hidden:
            raise WeightsError(f"{key} must be a list of positive integers, got {hidden!r}")
    critic = meta.get("critic_inputs")
    if not _is_int(critic) or not 0 <= critic < meta["obs_dim"]:
        raise WeightsError(
            f"critic_inputs must be an integer in [0, obs_dim = {meta['obs_dim']}), got {critic!r}"
        )
    for key in ("value_scale", "state_std"):
        if not isinstance(meta.get(key), bool):
            raise WeightsError(f"{key} must be true or false, got {meta.get(key)!r}")
    if meta.get("activation") not in ACTIVATIONS:
        raise WeightsError(f"activation must be in {ACTIVATIONS}, got {meta.get('activation')!r}")
    clip = meta.get("obs_clip")
    if not isinstance(clip, (int, float)) or isinstance(clip, bool) or not 0 < clip < float("inf"):
        raise WeightsError(f"obs_clip must be a positive number, got {clip!r}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
