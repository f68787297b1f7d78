"""Learner checkpoints: exact resume, keep-last-K, fallback past corruption, atomic writes."""

import json
import logging
import os
from dataclasses import replace

import pytest
import torch

from shared.rl.checkpoint import CheckpointError, list_checkpoints, load_latest, save_checkpoint
from shared.rl.config import PPOConfig
from shared.rl.model import ActorCritic
from shared.rl.ppo import PPO

OBS, ACT = 4, 2
CONFIG = PPOConfig(hidden_sizes=(8,), minibatch_size=16, epochs=2, device="cpu")


def batch(seed):
    g = torch.Generator().manual_seed(seed)
    keys = ("obs", "actions", "logp", "values", "advantages", "returns")
    shapes = ((32, OBS), (32, ACT), (32,), (32,), (32,), (32,))
    return {k: torch.randn(s, generator=g) for k, s in zip(keys, shapes, strict=True)}


def trained_ppo(seed=0, updates=2):
    """Return a PPO whose Adam state, normaliser and weights have moved from their defaults."""
    torch.manual_seed(seed)
    ppo = PPO(ActorCritic.from_config(OBS, ACT, CONFIG), CONFIG, seed=seed)
    for i in range(updates):
        ppo.model.normalizer.update(torch.randn(32, OBS) + i)
        ppo.update(batch(i))
    return ppo


def fresh_ppo(seed=99):
    torch.manual_seed(seed)
    return PPO(ActorCritic.from_config(OBS, ACT, CONFIG), CONFIG)


def assert_same_optimizer(a, b):
    sa, sb = a.state_dict(), b.state_dict()
    assert sa["param_groups"] == sb["param_groups"]
    assert sa["state"].keys() == sb["state"].keys()
    for index, entries in sa["state"].items():
        assert entries.keys() == sb["state"][index].keys()
        assert all(torch.equal(v, sb["state"][index][k]) for k, v in entries.items())


def assert_same_model(a, b):
    sa, sb = a.state_dict(), b.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_resume_restores_everything_exactly(tmp_path):
    source = trained_ppo()
    counters = {"samples": 123456, "updates": 2, "wall_s": 12.5}
    path = save_checkpoint(tmp_path, source.model, source.optimizer, 17, counters)
    target = fresh_ppo()
    restored = load_latest(tmp_path, target.model, target.optimizer)
    assert (restored.version, restored.counters, restored.path) == (17, counters, path)
    assert_same_model(source.model, target.model)
    assert_same_optimizer(source.optimizer, target.optimizer)
    # training on from the restored state matches training on from the original
    source.generator.manual_seed(5)
    target.generator.manual_seed(5)
    source.update(batch(9))
    target.update(batch(9))
    assert_same_model(source.model, target.model)


def test_resume_restores_adapted_learning_rate(tmp_path):
    config = replace(CONFIG, kl_mode="adaptive_lr", target_kl=1e-9)
    source = PPO(ActorCritic.from_config(OBS, ACT, config), config)
    source.update(batch(0))
    assert source.learning_rate < CONFIG.learning_rate
    save_checkpoint(tmp_path, source.model, source.optimizer, 1, {})
    target = fresh_ppo()
    load_latest(tmp_path, target.model, target.optimizer)
    assert target.learning_rate == source.learning_rate


def test_a_critic_of_its_own_rate_resumes_exactly_and_across_a_change_of_groups(tmp_path):
    config = replace(CONFIG, critic_learning_rate=1e-3)

    def two_groups() -> PPO:
        torch.manual_seed(0)
        return PPO(ActorCritic.from_config(OBS, ACT, config), config)

    two = two_groups()
    two.update(batch(0))
    save_checkpoint(tmp_path / "two", two.model, two.optimizer, 1, {})
    again = two_groups()
    load_latest(tmp_path / "two", again.model, again.optimizer)
    assert_same_optimizer(two.optimizer, again.optimizer)
    assert [g["lr"] for g in again.optimizer.param_groups] == [CONFIG.learning_rate, 1e-3]
    # one group saved, two now, and back: Adam's moments carry over, the rates are the config's
    one = trained_ppo()
    save_checkpoint(tmp_path / "one", one.model, one.optimizer, 2, {})
    for directory, saved, target, rates in (
        (tmp_path / "one", one, two_groups(), [CONFIG.learning_rate, 1e-3]),
        (tmp_path / "two", two, fresh_ppo(), [CONFIG.learning_rate]),
    ):
        load_latest(directory, target.model, target.optimizer)
        kept, restored = saved.optimizer.state_dict(), target.optimizer.state_dict()
        assert kept["state"].keys() == restored["state"].keys()
        for index, entries in kept["state"].items():
            assert all(torch.equal(v, restored["state"][index][k]) for k, v in entries.items())
        assert [g["lr"] for g in target.optimizer.param_groups] == rates
    partial = fresh_ppo()  # an optimizer over other parameters: still refused
    with pytest.raises(CheckpointError):
        load_latest(
            tmp_path / "one", partial.model, torch.optim.Adam(partial.model.actor.parameters())
        )


def test_keeps_only_the_newest_k(tmp_path):
    ppo = trained_ppo(updates=1)
    for version in range(1, 6):
        save_checkpoint(tmp_path, ppo.model, ppo.optimizer, version, {}, keep=2)
    assert [p.name for p in list_checkpoints(tmp_path)] == [
        "ckpt-000000000005.json",
        "ckpt-000000000004.json",
    ]
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".json"] * 2 + [".safetensors"] * 2


def test_keep_every_keeps_the_first_checkpoint_of_each_span_besides_the_newest(tmp_path):
    ppo = trained_ppo(updates=1)
    for version in range(10, 260, 10):  # every 10 updates, as the learner checkpoints
        save_checkpoint(tmp_path, ppo.model, ppo.optimizer, version, {}, keep=3, keep_every=100)
    versions = [int(p.stem.split("-")[1]) for p in list_checkpoints(tmp_path)]
    assert versions == [250, 240, 230, 200, 100, 10]
    assert len(list(tmp_path.glob("*.safetensors"))) == 6
    save_checkpoint(tmp_path, ppo.model, ppo.optimizer, 260, {}, keep=3)  # the option off
    versions = [int(p.stem.split("-")[1]) for p in list_checkpoints(tmp_path)]
    assert versions == [260, 250, 240]


def corrupt_flip(path):
    tensors = path.with_suffix(".safetensors")
    data = bytearray(tensors.read_bytes())
    data[-3] ^= 0xFF
    tensors.write_bytes(bytes(data))


def corrupt_truncate(path):
    tensors = path.with_suffix(".safetensors")
    tensors.write_bytes(tensors.read_bytes()[:100])


def corrupt_json(path):
    path.write_text(path.read_text()[:50])


def corrupt_missing_tensors(path):
    path.with_suffix(".safetensors").unlink()


def corrupt_nan_with_valid_checksum(path):
    """Write NaN weights and a JSON whose checksum matches them."""
    import hashlib

    import safetensors.torch

    tensors_path = path.with_suffix(".safetensors")
    tensors = safetensors.torch.load(tensors_path.read_bytes())
    tensors["model.log_std"][0] = float("nan")
    blob = safetensors.torch.save(tensors)
    tensors_path.write_bytes(blob)
    doc = json.loads(path.read_text())
    doc.update(tensors_size=len(blob), tensors_sha256=hashlib.sha256(blob).hexdigest())
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize(
    "corrupt",
    [
        corrupt_flip,
        corrupt_truncate,
        corrupt_json,
        corrupt_missing_tensors,
        corrupt_nan_with_valid_checksum,
    ],
)
def test_corrupt_newest_falls_back_to_previous(tmp_path, caplog, corrupt):
    old = trained_ppo(seed=0)
    save_checkpoint(tmp_path, old.model, old.optimizer, 1, {"updates": 1})
    new = trained_ppo(seed=1)
    corrupt(save_checkpoint(tmp_path, new.model, new.optimizer, 2, {"updates": 2}))
    target = fresh_ppo()
    with caplog.at_level(logging.WARNING, logger="shared.rl.checkpoint"):
        restored = load_latest(tmp_path, target.model, target.optimizer)
    assert (restored.version, restored.counters) == (1, {"updates": 1})
    assert_same_model(old.model, target.model)
    assert_same_optimizer(old.optimizer, target.optimizer)
    assert "skipping corrupt checkpoint" in caplog.text and "ckpt-000000000002" in caplog.text


def test_empty_directory_gives_none_and_all_corrupt_raises(tmp_path):
    ppo = trained_ppo(updates=1)
    assert load_latest(tmp_path / "absent", ppo.model, ppo.optimizer) is None
    corrupt_flip(save_checkpoint(tmp_path, ppo.model, ppo.optimizer, 1, {}))
    with pytest.raises(CheckpointError, match="none of the 1 checkpoints"):
        load_latest(tmp_path, ppo.model, ppo.optimizer)


def test_other_architecture_is_refused(tmp_path, caplog):
    ppo = trained_ppo(updates=1)
    save_checkpoint(tmp_path, ppo.model, ppo.optimizer, 1, {})
    other = ActorCritic(OBS, ACT, (16,))
    with pytest.raises(CheckpointError):
        load_latest(tmp_path, other, torch.optim.Adam(other.parameters()))
    assert "differs" in caplog.text


@pytest.mark.parametrize("failing_call", [1, 2, 3, 4])  # fsync of: tensors, dir, JSON, dir
def test_failed_write_leaves_no_partial_file(tmp_path, monkeypatch, failing_call):
    ppo = trained_ppo(updates=1)
    save_checkpoint(tmp_path, ppo.model, ppo.optimizer, 1, {"updates": 1})
    before = sorted(p.name for p in tmp_path.iterdir())
    calls, real_fsync = [], os.fsync

    def broken_fsync(fd):
        calls.append(fd)
        if len(calls) == failing_call:
            raise OSError("disk full")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(tmp_path, ppo.model, ppo.optimizer, 2, {"updates": 2})
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no temp or half file
    assert load_latest(tmp_path, ppo.model, ppo.optimizer).version == 1


def test_model_only_resume_without_optimizer(tmp_path):
    source = trained_ppo()
    save_checkpoint(tmp_path, source.model, source.optimizer, 3, {})
    model = ActorCritic.from_config(OBS, ACT, CONFIG)
    assert load_latest(tmp_path, model).version == 3
    assert_same_model(source.model, model)
