"""Weights + normaliser to bytes and back, and refusal of every kind of bad blob."""

import json

import pytest
import safetensors.torch
import torch

from shared.rl.model import ActorCritic
from shared.rl.serialize import (
    WeightsError,
    load_weights,
    model_from_bytes,
    read_safetensors,
    weights_to_bytes,
)

OBS, ACT, HIDDEN = 6, 2, (8, 4)


def trained_model(seed=0):
    """Return a small model with non-default weights and normaliser statistics."""
    torch.manual_seed(seed)
    model = ActorCritic(OBS, ACT, HIDDEN, "tanh", init_log_std=-0.5, obs_clip=5.0)
    model.normalizer.update(torch.randn(50, OBS) * 3 + 1)
    with torch.no_grad():
        model.log_std.add_(0.1)
    return model


def tampered(blob, edit):
    """Return blob with its tensors passed through edit(dict) and its metadata unchanged."""
    metadata, tensors = read_safetensors(blob)
    edit(tensors)
    return safetensors.torch.save(tensors, metadata=metadata)


def same_state(a, b):
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_round_trip_into_existing_model():
    source, target = trained_model(0), trained_model(1)
    assert not same_state(source, target)
    assert load_weights(target, weights_to_bytes(source, version=42)) == 42
    assert same_state(source, target)


def test_model_from_bytes_rebuilds_shape_and_behaviour():
    source = trained_model()
    model, version = model_from_bytes(weights_to_bytes(source, 7))
    assert version == 7 and same_state(source, model)
    assert (model.hidden_sizes, model.activation, model.obs_clip) == (HIDDEN, "tanh", 5.0)
    obs = torch.randn(3, OBS) * 20
    assert torch.equal(model.act(obs, True)[0], source.act(obs, True)[0])


def _with_metadata(blob, edit):
    """Return blob with its JSON metadata passed through edit(dict)."""
    metadata, tensors = read_safetensors(blob)
    meta = json.loads(metadata["bobmimic"])
    edit(meta)
    return safetensors.torch.save(tensors, metadata={"bobmimic": json.dumps(meta)})


def test_a_value_network_of_its_own_width_round_trips_and_older_blobs_still_load():
    torch.manual_seed(0)
    wide = ActorCritic(OBS, ACT, HIDDEN, critic_hidden_sizes=(16, 12))
    model, _version = model_from_bytes(weights_to_bytes(wide, 3))
    assert model.critic_hidden_sizes == (16, 12) and same_state(wide, model)
    # written before the value network had widths of its own: the policy's
    older = _with_metadata(
        weights_to_bytes(trained_model(), 5), lambda m: m.pop("critic_hidden_sizes")
    )
    model, version = model_from_bytes(older)
    assert version == 5 and model.critic_hidden_sizes == HIDDEN
    assert load_weights(trained_model(1), older) == 5
    with pytest.raises(WeightsError, match="critic_hidden_sizes"):
        load_weights(trained_model(), weights_to_bytes(wide, 1))
    bad = _with_metadata(weights_to_bytes(wide, 1), lambda m: m.update(critic_hidden_sizes=[0]))
    with pytest.raises(WeightsError, match="critic_hidden_sizes must be a list of positive"):
        model_from_bytes(bad)


def test_wrong_architecture_is_refused():
    blob = weights_to_bytes(ActorCritic(OBS, ACT, (8, 8)), 1)
    with pytest.raises(WeightsError, match="hidden_sizes"):
        load_weights(trained_model(), blob)


def test_wrong_shape_is_refused():
    def widen(tensors):
        tensors["actor.0.weight"] = torch.zeros(9, OBS)

    blob = tampered(weights_to_bytes(trained_model(), 1), widen)
    for load in (lambda b: load_weights(trained_model(), b), model_from_bytes):
        with pytest.raises(WeightsError, match=r"actor.0.weight: torch.float32 \[9, 6\]"):
            load(blob)


def test_wrong_dtype_is_refused():
    def to_double(tensors):
        tensors["log_std"] = tensors["log_std"].double()

    with pytest.raises(WeightsError, match="log_std: torch.float64"):
        model_from_bytes(tampered(weights_to_bytes(trained_model(), 1), to_double))


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_values_are_refused(bad):
    def poison(tensors):
        tensors["critic.2.bias"][0] = bad

    model = trained_model()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(WeightsError, match="critic.2.bias: contains NaN or infinite"):
        load_weights(model, tampered(weights_to_bytes(trained_model(1), 1), poison))
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())  # untouched


def test_negative_normaliser_variance_is_refused():
    def negate(tensors):
        tensors["normalizer.var"] = -tensors["normalizer.var"]

    with pytest.raises(WeightsError, match="negative variance"):
        model_from_bytes(tampered(weights_to_bytes(trained_model(), 1), negate))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.pop("log_std"), r"missing \['log_std'\]"),
        (lambda t: t.update(extra=torch.zeros(1)), r"unknown \['extra'\]"),
    ],
)
def test_wrong_tensor_names_are_refused(edit, message):
    with pytest.raises(WeightsError, match=message):
        model_from_bytes(tampered(weights_to_bytes(trained_model(), 1), edit))


@pytest.mark.parametrize("keep", [0, 5, 8, 100, -1])
def test_truncated_blob_is_refused(keep):
    blob = weights_to_bytes(trained_model(), 1)
    with pytest.raises(WeightsError, match="too short|truncated|unreadable"):
        model_from_bytes(blob[:keep] if keep >= 0 else blob[:-1])


def test_garbage_and_foreign_blobs_are_refused():
    with pytest.raises(WeightsError, match="expected bytes"):
        model_from_bytes("not bytes")
    with pytest.raises(WeightsError, match="unreadable"):
        model_from_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json at all}")
    plain = safetensors.torch.save({"w": torch.zeros(2)})
    with pytest.raises(WeightsError, match="metadata"):
        model_from_bytes(plain)
    meta = {"format": "bobmimic.actor_critic", "format_version": 1, "version": 1}
    bad = safetensors.torch.save({"w": torch.zeros(2)}, metadata={"bobmimic": json.dumps(meta)})
    with pytest.raises(WeightsError, match="obs_dim must be a positive integer"):
        model_from_bytes(bad)


def test_huge_declared_shape_is_refused_before_allocation():
    _, tensors = read_safetensors(weights_to_bytes(trained_model(), 1))
    meta = {
        "format": "bobmimic.actor_critic",
        "format_version": 1,
        "version": 1,
        "obs_dim": OBS,
        "act_dim": ACT,
        "hidden_sizes": [10**6, 10**6],  # 4 TB if it were allocated
        "activation": "tanh",
        "obs_clip": 5.0,
    }
    blob = safetensors.torch.save(tensors, metadata={"bobmimic": json.dumps(meta)})
    with pytest.raises(WeightsError, match="actor.0.weight"):
        model_from_bytes(blob)
