"""PPO with a cloning term on demonstrations (DAPG): the rescues' actions pull the policy."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from services.learner.service import BadDemonstrations, LearnerConfig, LearnerService
from shared.env.vec_env import BobVecEnv
from shared.policy import load_policy
from shared.rl.config import PPOConfig
from shared.rl.model import ActorCritic
from shared.rl.ppo import PPO
from shared.wire.bus import InProcBus

OBS, ACT = 5, 3
SMALL = PPOConfig(hidden_sizes=(16, 16), minibatch_size=32, epochs=2, device="cpu")


@pytest.fixture(autouse=True)
def one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def _ppo(seed=11):
    torch.manual_seed(3)
    return PPO(ActorCritic.from_config(OBS, ACT, SMALL), SMALL, seed=seed)


def _batch(n=96):
    g = torch.Generator().manual_seed(0)
    return {
        "obs": torch.randn(n, OBS, generator=g),
        "actions": torch.randn(n, ACT, generator=g) * 0.4,
        "logp": torch.randn(n, generator=g) * 0.1 - 2.0,
        "values": torch.randn(n, generator=g),
        "advantages": torch.randn(n, generator=g),
        "returns": torch.randn(n, generator=g),
    }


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
        plain.update(_batch())
        stats = cloned.update(_batch())
    assert stats["demo_weight"] == 5.0 and stats["demo_error"] > 0.0
    assert _demo_error(cloned, obs, actions) < 0.5 * before
    assert _demo_error(plain, obs, actions) > 0.8 * before  # PPO alone does not get there


def test_at_weight_zero_the_demonstrations_change_nothing():
    obs, actions = _demonstrations()
    plain, held = _ppo(), _ppo()
    held.set_demonstrations(obs, actions)  # demo_weight stays 0
    for _ in range(3):
        stats = held.update(_batch())
        plain.update(_batch())
    pairs = zip(plain.model.parameters(), held.model.parameters(), strict=True)
    assert all(torch.equal(a, b) for a, b in pairs) and "demo_error" not in stats
    held.demo_weight = 0.5  # and once weighed, they do
    held.update(_batch())
    plain.update(_batch())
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


def _rescues(path, env, obs=None, actions=None, window=None):
    """Write a rescue file as `bobmimic rescue --save` does: real observations of Bob."""
    real = BobVecEnv(env, 4, seed=1).reset()
    obs = np.repeat(real, 3, axis=0) if obs is None else obs
    actions = np.full((len(obs), 26), 0.1, np.float32) if actions is None else actions
    window = (np.arange(len(obs)) % 2 == 0) if window is None else window
    np.savez_compressed(path, obs=obs, actions=actions, window=window, episode=np.zeros(len(obs)))
    return str(path)


def _learner(tmp_path, env, files, coef=1.0):
    config = LearnerConfig(
        run="demo",
        run_dir=str(tmp_path / "run"),
        env=env,
        init_from="policies/walk",
        ppo=replace(LearnerConfig().ppo, demo_coef=coef),
        demonstrations=tuple(files),
    )
    return LearnerService(InProcBus(), config)


def test_a_learner_clones_toward_the_window_steps_of_its_rescue_files(tmp_path):
    _walk, _version, env = load_policy("policies/walk")
    files = [_rescues(tmp_path / "a.npz", env), _rescues(tmp_path / "b.npz", env)]
    learner = _learner(tmp_path, env, files)
    learner.start()
    obs, actions = learner.ppo.demonstrations
    assert obs.shape == (12, learner.model.policy_dim)  # 2 files x 12 steps, every other one
    assert torch.equal(actions, torch.full((12, 26), 0.1))
    learner.close()


@pytest.mark.parametrize(
    "case, match",
    [
        ("corrupt", "cannot read"),
        ("missing", "cannot read"),
        ("narrow", "do not fit"),
        ("uneven", "do not fit"),
        ("nan", "non-finite"),
        ("no window", "no window step"),
        ("no weight", "go together"),
        ("no files", "go together"),
    ],
)
def test_bad_demonstrations_stop_the_learner_with_the_reason(tmp_path, case, match):
    _walk, _version, env = load_policy("policies/walk")
    path = tmp_path / "r.npz"
    real = BobVecEnv(env, 4, seed=1).reset()
    coef, files = 1.0, [str(path)]
    if case == "corrupt":
        path.write_bytes(b"PK\x03\x04 not a zip at all")
    elif case == "missing":
        files = [str(tmp_path / "nowhere.npz")]
    elif case == "narrow":
        _rescues(path, env, obs=real[:, :50])
    elif case == "uneven":
        _rescues(path, env, window=np.ones(5, bool))
    elif case == "nan":
        actions = np.full((12, 26), np.nan, np.float32)
        _rescues(path, env, actions=actions)
    elif case == "no window":
        _rescues(path, env, window=np.zeros(12, bool))
    elif case == "no weight":
        _rescues(path, env)
        coef = 0.0
    else:
        files = []
    learner = _learner(tmp_path, env, files, coef)
    with pytest.raises(BadDemonstrations, match=match):
        learner.start()
    learner.close()
