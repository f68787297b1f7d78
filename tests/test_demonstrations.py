"""The learner's demonstrations (DAPG): rescue files read, fitted to the policy, refused when bad.

The cloning term itself is tested with PPO (tests/test_rl_ppo.py)."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from services.learner.service import BadDemonstrations, LearnerConfig, LearnerService
from shared.env.vec_env import BobVecEnv
from shared.policy import load_policy
from shared.wire.bus import InProcBus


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
