"""The actors' numpy sampler against the torch model it copies."""

import numpy as np
import pytest
import torch

from shared.rl.inference import NumpyPolicy
from shared.rl.model import ActorCritic


@pytest.mark.parametrize("activation", ["relu", "tanh", "elu"])
def test_numpy_policy_matches_the_torch_model(activation):
    torch.manual_seed(0)
    model = ActorCritic(12, 5, (32, 16), activation, init_log_std=-0.5)
    for layer in model.actor:  # a trained-looking network, not the near-zero output init
        if isinstance(layer, torch.nn.Linear):
            torch.nn.init.normal_(layer.weight, std=0.5)
    model.normalizer.update(torch.randn(200, 12) * 3.0 + 1.0)
    obs = np.random.default_rng(0).normal(0.0, 4.0, (64, 12)).astype(np.float32)
    policy = NumpyPolicy(model, seed=1)
    with torch.no_grad():
        expected = model.mean_action(torch.from_numpy(obs)).numpy()
    assert np.allclose(policy.mean_action(obs), expected, atol=1e-5)
    action, logp = policy.act(obs)
    assert action.dtype == np.float32 and logp.dtype == np.float32
    with torch.no_grad():
        torch_logp = model.log_prob(torch.from_numpy(expected), torch.from_numpy(action))
    assert np.allclose(logp, torch_logp.numpy(), atol=1e-4)
    assert not np.allclose(action, expected)  # sampled, not the mean
    deterministic, _ = policy.act(obs, deterministic=True)
    assert np.array_equal(deterministic, policy.mean_action(obs))


def test_load_follows_new_weights():
    model = ActorCritic(6, 2, (8,))
    policy = NumpyPolicy(model, seed=0)
    obs = np.ones((3, 6), dtype=np.float32)
    before = policy.mean_action(obs)
    with torch.no_grad():
        model.actor[-1].bias += 1.0
        model.log_std -= 1.0
    policy.load(model)
    assert np.allclose(policy.mean_action(obs), before + 1.0, atol=1e-6)
    assert np.allclose(policy.std_action, np.exp(model.log_std.detach().numpy()))


def _threads_after_a_matrix_product(prelude: str) -> int:
    """Return the threads of a fresh interpreter after ``prelude`` and one numpy product."""
    import os
    import subprocess
    import sys

    code = (
        f"{prelude}; import os, numpy; numpy.ones((400, 400)) @ numpy.ones((400, 400)); "
        "print(len(os.listdir('/proc/self/task')))"
    )
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    return int(done.stdout)


def test_bobmimic_processes_run_numpy_on_one_thread():
    """A process that imports the services (every `bobmimic` command does, before numpy) keeps
    numpy's BLAS on its own thread: spare BLAS threads busy-wait against MuJoCo on its core."""
    import os

    if (os.cpu_count() or 1) < 2:
        pytest.skip("one core: OpenBLAS starts no threads either way")
    assert _threads_after_a_matrix_product("import sys") > 1  # the default, for contrast
    assert _threads_after_a_matrix_product("import services.cli") == 1
