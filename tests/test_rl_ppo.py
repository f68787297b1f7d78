"""Actor-critic, normaliser and PPO: exact checks, stale behaviour data, and learning Pendulum."""

import math
import time
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch

from shared.rl.chunk import ChunkBuilder
from shared.rl.config import PPOConfig
from shared.rl.model import ActorCritic, RunningNormalizer
from shared.rl.ppo import PPO
from shared.rl.serialize import model_from_bytes, weights_to_bytes
from shared.rl.storage import RolloutStorage
from shared.rl.synthetic import synthetic_chunk

OBS, ACT = 5, 3
SMALL = PPOConfig(hidden_sizes=(16, 16), minibatch_size=32, epochs=2, device="cpu")


@pytest.fixture(autouse=True)
def one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def make_model(seed=0, config=SMALL):
    torch.manual_seed(seed)
    return ActorCritic.from_config(OBS, ACT, config)


def make_batch(n=96, seed=0):
    """Return a random training batch of n transitions (keys as in storage.Batch)."""
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(n, OBS, generator=g),
        "actions": torch.randn(n, ACT, generator=g) * 0.4,
        "logp": torch.randn(n, generator=g) * 0.1 - 2.0,
        "values": torch.randn(n, generator=g),
        "advantages": torch.randn(n, generator=g),
        "returns": torch.randn(n, generator=g),
    }


def test_act_and_evaluate_agree_with_torch_normal():
    model = make_model()
    obs = torch.randn(7, OBS)
    action, logp, value = model.act(obs)
    mean = model.mean_action(obs)
    dist = torch.distributions.Normal(mean, model.log_std.exp())
    assert action.shape == (7, ACT) and logp.shape == (7,) and value.shape == (7,)
    assert torch.allclose(logp, dist.log_prob(action).sum(-1), atol=1e-5)
    logp2, entropy, value2 = model.evaluate(obs, action)
    assert torch.allclose(logp2, logp) and torch.allclose(value2, value)
    assert torch.allclose(entropy, dist.entropy().sum(-1))
    assert torch.equal(model.act(obs, deterministic=True)[0], mean.detach())
    assert torch.allclose(model.log_std, torch.full((ACT,), -1.0))


def test_normalizer_merges_batches_like_one_pass():
    data = torch.randn(1000, 4, dtype=torch.float64) * torch.tensor([1.0, 10.0, 0.1, 3.0]) + 5.0
    norm = RunningNormalizer(4, clip=100.0)
    for part in data.split([1, 10, 300, 689]):
        norm.update(part)
    assert norm.count.tolist() == [1000.0] * 4
    assert torch.allclose(norm.mean, data.mean(0), atol=1e-10)
    assert torch.allclose(norm.var, data.var(0, unbiased=False), atol=1e-10)
    z = norm(data.float())
    assert torch.allclose(z.mean(0), torch.zeros(4), atol=1e-4)
    assert torch.allclose(z.std(0, unbiased=False), torch.ones(4), atol=1e-3)
    assert RunningNormalizer(1, clip=2.0)(torch.tensor([[50.0]])).item() == 2.0


def test_same_seed_and_data_give_identical_parameters():
    params = []
    for _ in range(2):
        ppo = _ppo()
        stats = ppo.update(make_batch())
        params.append([p.detach().clone() for p in ppo.model.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(*params, strict=True))
    assert stats["epochs_run"] == 2.0 and stats["samples"] == 96.0
    expected = {"loss", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"}
    expected |= {"grad_norm", "policy_grad_norm", "critic_grad_norm", "explained_variance"}
    expected |= {"behaviour_kl", "learning_rate"}
    assert expected <= stats.keys() and all(isinstance(v, float) for v in stats.values())
    other = PPO(make_model(seed=3), SMALL, seed=12)
    other.update(make_batch())
    pairs = zip(params[0], other.model.parameters(), strict=True)
    assert not all(torch.equal(a, b) for a, b in pairs)  # a different seed shuffles differently


def stale_batch(model, ratios):
    """Return a batch whose behaviour logp makes pi_current / mu equal `ratios` (n = len)."""
    batch = make_batch(n=len(ratios))
    with torch.no_grad():
        current = model.evaluate(batch["obs"], batch["actions"])[0]
    batch["logp"] = current - torch.log(torch.tensor(ratios))  # log mu = log pi - log r
    batch["advantages"] = torch.tensor([1.0, -1.0] * (len(ratios) // 2))
    return batch


# r = pi / mu for 8 samples; with eps = 0.2, |r - 1| > 0.2 for all but 1.1 and 0.9: 6 of 8
RATIOS = [1.5, 1.5, 0.5, 0.5, 1.1, 0.9, 1.3, 0.7]
ONE_STEP = replace(SMALL, epochs=1, minibatch_size=8, normalize_advantages=False, target_kl=None)


def test_ratio_uses_behaviour_logp_not_current_policy():
    model = make_model()
    stats = PPO(model, ONE_STEP).update(stale_batch(model, RATIOS))
    # A = +1, -1, +1, -1, ...; per-sample min(r A, clip(r, 0.8, 1.2) A):
    #   r=1.5,A=+1 -> 1.2   r=1.5,A=-1 -> -1.5   r=0.5,A=+1 -> 0.5   r=0.5,A=-1 -> -0.8
    #   r=1.1,A=+1 -> 1.1   r=0.9,A=-1 -> -0.9   r=1.3,A=+1 -> 1.2   r=0.7,A=-1 -> -0.8
    # sum = 0.0, so policy_loss = 0; against the current policy (r = 1) it would be 0 as well,
    # but the clip fraction would be 0 instead of 6 / 8.
    assert stats["clip_fraction"] == pytest.approx(0.75)
    assert stats["policy_loss"] == pytest.approx(0.0, abs=1e-6)
    # KL(mu || pi) by the k3 estimator over samples from mu: mean((r - 1) - log r)
    expected_kl = sum((r - 1) - math.log(r) for r in RATIOS) / 8
    assert stats["behaviour_kl"] == pytest.approx(expected_kl, rel=1e-4)


def test_policy_loss_against_behaviour_logp_hand_computed():
    model = make_model()
    ratios = [1.5, 0.5, 1.1, 0.7]
    batch = stale_batch(model, ratios)
    batch["advantages"] = torch.tensor([2.0, 1.0, -1.0, -3.0])
    stats = PPO(model, replace(ONE_STEP, minibatch_size=4)).update(batch)
    # min(r A, clip(r) A): 1.5*2 vs 1.2*2 -> 2.4; 0.5*1 vs 0.8*1 -> 0.5;
    # 1.1*-1 -> -1.1 (inside); 0.7*-3 = -2.1 vs 0.8*-3 = -2.4 -> -2.4
    # policy_loss = -(2.4 + 0.5 - 1.1 - 2.4) / 4 = 0.15; with r = 1 it would be 0.25
    assert stats["policy_loss"] == pytest.approx(0.15, abs=1e-5)
    assert stats["clip_fraction"] == pytest.approx(0.75)  # 1.5, 0.5 and 0.7 lie outside


def test_decoupled_surrogate_weights_by_behaviour_ratio():
    model = make_model()
    ratios = [1.5, 0.5, 1.1, 4.0]  # pi_start / mu
    batch = stale_batch(model, ratios)
    batch["advantages"] = torch.tensor([2.0, 1.0, -1.0, -3.0])
    config = replace(ONE_STEP, minibatch_size=4, surrogate="decoupled", max_behaviour_weight=2.0)
    stats = PPO(model, config).update(batch)
    # pi_theta = pi_start at the first step, so r = 1 and the loss is -mean(min(w, 2) A):
    # -(1.5 * 2 + 0.5 * 1 + 1.1 * -1 + 2.0 * -3) / 4 = -(3 + 0.5 - 1.1 - 6) / 4 = 0.9
    # (0.25 without the behaviour weights)
    assert stats["policy_loss"] == pytest.approx(0.9, abs=1e-5)
    assert stats["clip_fraction"] == 0.0


def test_kl_early_stop_and_adaptive_learning_rate():
    batch = make_batch(n=256)
    batch["advantages"] *= 100.0
    config = replace(SMALL, epochs=5, learning_rate=1e-2, normalize_advantages=False)
    stopped = PPO(make_model(), replace(config, target_kl=1e-7)).update(batch)
    assert stopped["epochs_run"] == 1.0
    adaptive = replace(config, target_kl=1e-7, kl_mode="adaptive_lr", min_learning_rate=1e-4)
    stats = PPO(make_model(), adaptive).update(batch)
    assert stats["epochs_run"] == 5.0 and stats["learning_rate"] < 1e-2
    calm = replace(config, target_kl=10.0, kl_mode="adaptive_lr", learning_rate=1e-5)
    assert PPO(make_model(), calm).update(batch)["learning_rate"] > 1e-5


def _moved(before, after):
    """Return per tensor whether it moved by more than 1e-6 anywhere (Adam's first step moves
    each entry by about the learning rate)."""
    return [
        not torch.allclose(a, b, rtol=0.0, atol=1e-6) for a, b in zip(before, after, strict=True)
    ]


def test_critic_learning_rate_drives_the_value_network_alone():
    assert len(PPO(make_model(), SMALL).optimizer.param_groups) == 1  # the default: one group
    batch = make_batch()
    for policy_rate, critic_rate in ((1e-2, 1e-30), (1e-30, 1e-2)):
        config = replace(SMALL, learning_rate=policy_rate, critic_learning_rate=critic_rate)
        ppo = PPO(make_model(), config)
        assert [g["lr"] for g in ppo.optimizer.param_groups] == [policy_rate, critic_rate]
        policy = [p for n, p in ppo.model.named_parameters() if not n.startswith("critic.")]
        before = (
            [p.detach().clone() for p in policy],
            [p.detach().clone() for p in ppo.model.critic.parameters()],
        )
        ppo.update(dict(batch))
        moved_policy = _moved(before[0], policy)
        moved_critic = _moved(before[1], ppo.model.critic.parameters())
        assert all(moved_policy) == (policy_rate > 1e-3) and any(moved_policy) == all(moved_policy)
        assert all(moved_critic) == (critic_rate > 1e-3) and any(moved_critic) == all(moved_critic)
    with pytest.raises(ValueError, match="critic_learning_rate"):
        replace(SMALL, critic_learning_rate=0.0)


def test_adaptive_learning_rate_leaves_the_critics_own_rate():
    batch = make_batch(n=256)
    batch["advantages"] *= 100.0
    config = replace(
        SMALL,
        learning_rate=1e-2,
        critic_learning_rate=3e-3,
        target_kl=1e-7,
        kl_mode="adaptive_lr",
        normalize_advantages=False,
    )
    ppo = PPO(make_model(), config)
    stats = ppo.update(batch)
    assert stats["learning_rate"] < 1e-2 and ppo.optimizer.param_groups[1]["lr"] == 3e-3


def _gradient_norms(ppo):
    """Return the 2-norms of the policy's and the value network's gradients as they stand."""
    critic = {id(p) for p in ppo.model.critic.parameters()}
    grads = [(id(p) in critic, p.grad.ravel()) for p in ppo.model.parameters()]
    policy = torch.cat([g for in_critic, g in grads if not in_critic])
    return policy.norm().item(), torch.cat([g for in_critic, g in grads if in_critic]).norm().item()


@pytest.mark.parametrize("per_network", [False, True])
def test_gradients_clip_globally_or_per_network(per_network):
    batch = make_batch()
    batch["returns"] = batch["returns"] * 1e3  # the value loss's gradient dwarfs the policy's
    config = replace(ONE_STEP, minibatch_size=96, max_grad_norm=0.5, clip_per_network=per_network)
    ppo = PPO(make_model(), config)
    stats = ppo.update(batch)  # one minibatch: the clipped gradients stay on the parameters
    policy, critic = _gradient_norms(ppo)
    before = stats["policy_grad_norm"], stats["critic_grad_norm"]
    assert before[1] > 100.0 * before[0] and before[0] > 0.5
    assert stats["grad_norm"] == pytest.approx(math.hypot(*before), rel=1e-5)
    if per_network:  # each network's own norm at the clip
        assert policy == pytest.approx(0.5, rel=1e-4) and critic == pytest.approx(0.5, rel=1e-4)
    else:  # one factor for both: the policy's step shrinks with the critic's gradient
        assert math.hypot(policy, critic) == pytest.approx(0.5, rel=1e-4)
        assert policy / before[0] == pytest.approx(critic / before[1], rel=1e-4)
        assert policy < 0.005


def _ppo():
    return PPO(make_model(seed=3), SMALL, seed=11)


def _demonstrations(n=64):
    g = torch.Generator().manual_seed(5)
    obs = torch.randn(n, OBS, generator=g)
    return obs, torch.tanh(obs[:, :ACT]) * 0.8  # actions the fresh policy does not take


def _demo_error(ppo, obs, actions):
    with torch.no_grad():
        return float((ppo.model.mean_action(obs) - actions).square().sum(-1).mean())


def test_the_cloning_term_pulls_the_mean_action_toward_the_demonstrations():
    obs, actions = _demonstrations()
    plain, cloned = _ppo(), _ppo()
    cloned.set_demonstrations(obs, actions)
    cloned.demo_weight = 5.0
    before = _demo_error(cloned, obs, actions)
    for _ in range(40):
        plain.update(make_batch())
        stats = cloned.update(make_batch())
    assert stats["demo_weight"] == 5.0 and stats["demo_error"] > 0.0
    assert _demo_error(cloned, obs, actions) < 0.5 * before
    assert _demo_error(plain, obs, actions) > 0.8 * before  # PPO alone does not get there


def test_at_weight_zero_the_demonstrations_change_nothing():
    obs, actions = _demonstrations()
    plain, held = _ppo(), _ppo()
    held.set_demonstrations(obs, actions)  # demo_weight stays 0
    for _ in range(3):
        stats = held.update(make_batch())
        plain.update(make_batch())
    pairs = zip(plain.model.parameters(), held.model.parameters(), strict=True)
    assert all(torch.equal(a, b) for a, b in pairs) and "demo_error" not in stats
    held.demo_weight = 0.5  # and once weighed, they do
    held.update(make_batch())
    plain.update(make_batch())
    pairs = zip(plain.model.parameters(), held.model.parameters(), strict=True)
    assert not all(torch.equal(a, b) for a, b in pairs)


def test_the_weight_halves_every_half_life_and_bad_settings_are_refused():
    config = PPOConfig(demo_coef=0.8, demo_half_life=50.0)
    assert [config.demo_weight(v) for v in (0, 50, 100)] == pytest.approx([0.8, 0.4, 0.2])
    assert PPOConfig().demo_weight(0) == 0.0
    for bad in ({"demo_coef": -1.0}, {"demo_coef": float("nan")}, {"demo_half_life": 0.0}):
        with pytest.raises(ValueError, match="demo_"):
            PPOConfig(**bad)
    with pytest.raises(ValueError, match="demo_minibatch_size"):
        PPOConfig(demo_minibatch_size=0)
    with pytest.raises(ValueError, match="as many"):
        _ppo().set_demonstrations(torch.zeros(3, OBS), torch.zeros(2, ACT))


class _ToyMirror:
    """A mirror of the toy problem: inputs negated, the first two actions trading places."""

    def observations(self, obs):
        return -obs

    def actions(self, actions):
        return actions[..., [1, 0, 2]] * torch.tensor([1.0, 1.0, -1.0])

    def on_reference(self, obs):
        return torch.zeros_like(obs)


def _mirror_error(ppo, obs):
    mirror = _ToyMirror()
    with torch.no_grad():
        mirrored = mirror.actions(ppo.model.mean_action(mirror.observations(obs)))
        return float((ppo.model.mean_action(obs) - mirrored).square().sum(-1).mean())


def test_the_mirror_term_makes_the_policy_symmetric_where_ppo_alone_does_not():
    plain = _ppo()
    mirrored = PPO(make_model(seed=3), replace(SMALL, mirror_coef=5.0), seed=11)
    mirrored.set_mirror(_ToyMirror())
    for ppo in (plain, mirrored):  # a policy far from symmetric to start from
        torch.nn.init.normal_(ppo.model.actor[-1].weight, std=0.5)
    states = make_batch(seed=9)["obs"]
    before = _mirror_error(mirrored, states)
    for _ in range(40):
        plain.update(make_batch())
        stats = mirrored.update(make_batch())
    assert stats["mirror_error"] > 0.0
    assert _mirror_error(mirrored, states) < 0.2 * before
    assert _mirror_error(plain, states) > 0.8 * before


def test_the_feedback_mirror_leaves_the_nominal_actions_free():
    """A policy that acts the same everywhere, asymmetrically, breaks the mirror of its
    actions and not that of its answers to deviations (it has none)."""
    states = make_batch(seed=9)["obs"]
    errors = {}
    for feedback in (False, True):
        ppo = PPO(make_model(seed=3), replace(SMALL, mirror_coef=1.0, mirror_feedback=feedback))
        ppo.set_mirror(_ToyMirror())
        with torch.no_grad():
            ppo.model.actor[-1].weight.zero_()
            ppo.model.actor[-1].bias.copy_(torch.tensor([0.3, -0.2, 0.1]))
            errors[feedback] = ppo._mirror_error(states, ppo.model.mean_action(states)).item()
    assert errors[False] > 0.1 and errors[True] == 0.0


def test_at_weight_zero_the_mirror_changes_nothing():
    plain, held = _ppo(), _ppo()
    held.set_mirror(_ToyMirror())  # mirror_coef stays 0
    for _ in range(3):
        stats = held.update(make_batch())
        plain.update(make_batch())
    pairs = zip(plain.model.parameters(), held.model.parameters(), strict=True)
    assert all(torch.equal(a, b) for a, b in pairs) and "mirror_error" not in stats
    with pytest.raises(ValueError, match="mirror_coef"):
        PPOConfig(mirror_coef=float("nan"))


def test_value_clipping_limits_value_loss_gradient():
    batch = make_batch()
    clipped = PPO(make_model(), replace(SMALL, value_clip=1e-6, epochs=1, minibatch_size=96))
    plain = PPO(make_model(), replace(SMALL, epochs=1, minibatch_size=96))
    assert clipped.update(dict(batch))["value_loss"] >= plain.update(dict(batch))["value_loss"]


def test_learn_updates_normalizer_then_clears_storage():
    model = make_model()
    storage = RolloutStorage(1000, OBS, ACT)
    rng = np.random.default_rng(0)
    for _ in range(3):
        storage.add_chunk(synthetic_chunk(rng, 8, 4, OBS, ACT, end_prob=0.1))
    raw = storage.observations()
    stats = PPO(model, SMALL).learn(storage)
    assert len(storage) == 0 and stats["samples"] == 96.0
    assert set(model.normalizer.count.tolist()) == {96.0}
    assert torch.allclose(model.normalizer.mean, raw.double().mean(0))


# --- learning a real task ----------------------------------------------------------------------

PENDULUM = PPOConfig(
    hidden_sizes=(64, 64),
    activation="tanh",
    init_log_std=0.0,
    learning_rate=1e-3,
    epochs=10,
    minibatch_size=256,
    device="cpu",
)
ENVS, STEPS, UPDATES = 8, 256, 30  # 30 updates x 2048 transitions = 61,440 env steps
THRESHOLD = -400.0  # mean return of the last 16 episodes; a random policy scores about -1200


def final_observations(info, next_obs):
    """Return [B, D] with each finished env's final observation (gymnasium SAME_STEP reset)."""
    if "_final_obs" not in info:
        return None
    rows = zip(info["final_obs"], info["_final_obs"], next_obs, strict=True)
    return np.stack([final if done else obs for final, done, obs in rows])


def train_pendulum(seed, config, lag):
    """Train on Pendulum-v1 through the actor/learner path; return the last 16 episode returns.

    Actors act with weights `lag` updates old, rebuilt from weights_to_bytes as a remote actor
    would; they record ChunkBuilder chunks that the learner stores and learns from.
    """
    torch.manual_seed(seed)
    envs = gym.make_vec(
        "Pendulum-v1",
        num_envs=ENVS,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
    )
    learner = PPO(ActorCritic.from_config(3, 1, config), config, seed=seed)
    storage = RolloutStorage(ENVS * STEPS, 3, 1)
    builder = ChunkBuilder(STEPS, ENVS, 3, 1)
    published = [weights_to_bytes(learner.model, 0)]
    obs, _ = envs.reset(seed=seed)
    episode_return, returns = np.zeros(ENVS), []
    for version in range(UPDATES):
        actor, _ = model_from_bytes(published[max(0, version - lag)])
        while not builder.full:
            action, logp, _ = actor.act(torch.from_numpy(obs).float())
            torque = 2.0 * np.clip(action.numpy(), -1.0, 1.0)  # env clips to [-1, 1], scaled
            next_obs, reward, terminated, truncated, info = envs.step(torque)
            scaled = (reward / 10.0).astype(np.float32)
            final = final_observations(info, next_obs)
            builder.add(obs, action.numpy(), logp.numpy(), scaled, terminated, truncated, final)
            episode_return += reward
            for i in np.flatnonzero(terminated | truncated):
                returns.append(episode_return[i])
                episode_return[i] = 0.0
            obs = next_obs
        storage.add_chunk(builder.build(obs))
        learner.learn(storage)
        published.append(weights_to_bytes(learner.model, version + 1))
    envs.close()
    return returns[-16:]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("seed", "surrogate", "lag"),
    [(0, "behaviour", 0), (1, "decoupled", 2)],
)
def test_learns_pendulum(seed, surrogate, lag):
    start = time.perf_counter()
    returns = train_pendulum(seed, replace(PENDULUM, surrogate=surrogate), lag)
    elapsed = time.perf_counter() - start
    assert np.mean(returns) > THRESHOLD, f"mean return {np.mean(returns):.0f} in {elapsed:.1f}s"
