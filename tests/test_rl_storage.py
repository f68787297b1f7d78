"""Trajectory chunks, the chunk builder and the rollout storage."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from shared.chunk import ChunkError, check_chunk
from shared.rl.chunk import ChunkBuilder
from shared.rl.gae import compute_gae
from shared.rl.storage import RolloutStorage, StorageFullError, iterate_minibatches
from shared.rl.synthetic import synthetic_chunk

OBS, ACT = 3, 2


def chunk(steps=4, envs=2, seed=0, end_prob=0.2):
    """Return a small random chunk."""
    return synthetic_chunk(np.random.default_rng(seed), steps, envs, OBS, ACT, end_prob)


def numbered_chunk(first_id, steps=5, envs=3):
    """Return a chunk whose obs[t, b, 0] is a unique transition id, first_id + t * envs + b."""
    c = chunk(steps, envs, end_prob=0.0)
    ids = first_id + np.arange((steps + 1) * envs, dtype=np.float32).reshape(steps + 1, envs)
    c.obs[..., 0] = ids
    return c


def test_every_transition_exactly_once_per_epoch():
    storage = RolloutStorage(capacity=100, obs_dim=OBS, act_dim=ACT)
    storage.add_chunk(numbered_chunk(0))  # ids 0..14 (15..17 is the bootstrap row)
    storage.add_chunk(numbered_chunk(1000, steps=4, envs=7))  # ids 1000..1027
    storage.compute_batch(lambda obs: obs[..., 0], gamma=0.9, lam=0.9)
    expected = sorted([*range(15), *range(1000, 1028)])
    generator = torch.Generator().manual_seed(0)
    orders = []
    for _ in range(3):
        minibatches = list(storage.minibatches(batch_size=8, generator=generator))
        assert [len(mb["obs"]) for mb in minibatches] == [8, 8, 8, 8, 8, 3]
        ids = torch.cat([mb["obs"][:, 0] for mb in minibatches]).long().tolist()
        assert sorted(ids) == expected
        orders.append(ids)
    assert orders[0] != orders[1]  # shuffled anew each epoch


def test_minibatches_keep_fields_aligned():
    batch = {"a": torch.arange(10.0), "b": torch.arange(10.0) * 2}
    for mb in iterate_minibatches(batch, 4):
        assert torch.equal(mb["b"], mb["a"] * 2)


def test_overfill_raises_and_keeps_contents():
    storage = RolloutStorage(capacity=10, obs_dim=OBS, act_dim=ACT)
    storage.add_chunk(chunk(steps=4, envs=2))
    assert (len(storage), storage.free) == (8, 2)
    with pytest.raises(StorageFullError, match="does not fit"):
        storage.add_chunk(chunk(steps=2, envs=2))
    assert len(storage) == 8
    storage.clear()
    assert len(storage) == 0 and storage.free == 10


def test_minibatches_before_compute_batch_raise():
    storage = RolloutStorage(capacity=10, obs_dim=OBS, act_dim=ACT)
    with pytest.raises(RuntimeError, match="empty"):
        storage.compute_batch(lambda obs: obs[..., 0], 0.9, 0.9)
    storage.add_chunk(chunk())
    with pytest.raises(RuntimeError, match="compute_batch"):
        next(storage.minibatches(4))


def test_batch_bootstraps_truncations_from_terminal_obs():
    c = chunk(steps=6, envs=3, seed=1, end_prob=0.3)
    assert c.truncated.any() and c.terminated.any()
    storage = RolloutStorage(capacity=100, obs_dim=OBS, act_dim=ACT)
    storage.add_chunk(c)

    def value_fn(obs):  # V(s) = 2 s_0 - s_1
        return 2 * obs[..., 0] - obs[..., 1]

    batch = storage.compute_batch(value_fn, gamma=0.9, lam=0.8)
    obs = torch.from_numpy(c.obs)
    next_values = value_fn(obs[1:])
    next_values[torch.from_numpy(c.truncated)] = value_fn(torch.from_numpy(c.terminal_obs))
    flags = torch.from_numpy(c.terminated), torch.from_numpy(c.truncated)
    adv, ret = compute_gae(
        torch.from_numpy(c.rewards), value_fn(obs[:-1]), next_values, *flags, 0.9, 0.8
    )
    assert torch.allclose(batch["advantages"], adv.reshape(-1))
    assert torch.allclose(batch["returns"], ret.reshape(-1))
    assert torch.equal(batch["obs"], obs[:-1].reshape(-1, OBS))
    assert torch.equal(batch["logp"], torch.from_numpy(c.logp).reshape(-1))
    assert torch.equal(storage.observations(), batch["obs"])


def test_builder_records_terminal_obs_in_row_major_order():
    builder = ChunkBuilder(steps=2, num_envs=3, obs_dim=OBS, act_dim=ACT)
    zeros = np.zeros(3, np.float32)
    final = np.arange(9, dtype=np.float32).reshape(3, OBS)
    step = dict(actions=np.zeros((3, ACT)), logp=zeros, rewards=zeros, terminated=zeros > 1)
    builder.add(np.zeros((3, OBS)), truncated=np.array([0, 1, 1], bool), final_obs=final, **step)
    builder.add(np.ones((3, OBS)), truncated=np.array([1, 0, 0], bool), final_obs=-final, **step)
    with pytest.raises(BufferError, match="full"):
        builder.add(np.ones((3, OBS)), truncated=zeros > 1, **step)
    c = builder.build(np.full((3, OBS), 2.0))
    check_chunk(c.as_dict(), OBS, ACT)
    np.testing.assert_array_equal(c.terminal_obs, [final[1], final[2], -final[0]])
    assert c.obs[2].tolist() == [[2.0] * OBS] * 3 and c.steps == 2 and c.num_envs == 3
    assert not builder.full  # reset for the next chunk


def test_builder_needs_final_obs_when_truncated():
    builder = ChunkBuilder(steps=1, num_envs=1, obs_dim=OBS, act_dim=ACT)
    z = np.zeros(1, np.float32)
    with pytest.raises(ValueError, match="final_obs"):
        builder.add(np.zeros((1, OBS)), np.zeros((1, ACT)), z, z, z > 1, z < 1)


@pytest.mark.parametrize(
    ("field", "value", "cause", "message"),
    [
        ("obs", lambda c: c.obs.astype(np.float64), "dtype", "obs: dtype float64"),
        ("actions", lambda c: c.actions[:, :, :1], "shape", r"actions: shape \(4, 2, 1\)"),
        (
            "rewards",
            lambda c: np.where(c.truncated, np.nan, c.rewards),
            "nonfinite",
            "rewards: contains NaN",
        ),
        ("terminal_obs", lambda c: c.terminal_obs[1:], "shape", "terminal_obs: shape"),
        (
            "terminated",
            lambda c: c.terminated.astype(np.float32),
            "dtype",
            "terminated: dtype float32",
        ),
        ("logp", lambda c: c.logp.tolist(), "field", "logp: expected a numpy array"),
        ("obs", lambda c: c.obs[:1], "shape", r"obs: shape \(1, 2, 3\)"),
    ],
)
def test_malformed_chunks_are_refused(field, value, cause, message):
    c = chunk(steps=4, envs=2, seed=3, end_prob=0.3)
    assert c.truncated.any()
    with pytest.raises(ChunkError, match=message) as refused:
        check_chunk(replace(c, **{field: value(c)}).as_dict(), OBS, ACT)
    assert refused.value.cause == cause
