"""The learner's linear layers on oneDNN: the same products as ATen's, and really taken."""

import numpy as np
import pytest
import torch
from torch.nn import functional
from torch.nn.utils import parameters_to_vector
from torch.profiler import ProfilerActivity, profile

from shared.rl.config import MATMUL_BACKENDS, PPOConfig
from shared.rl.linear import Linear, backend_of, onednn_available, set_backend
from shared.rl.model import ActorCritic
from shared.rl.ppo import PPO
from shared.rl.storage import RolloutStorage
from shared.rl.synthetic import synthetic_chunk

pytestmark = pytest.mark.skipif(not onednn_available(), reason="no oneDNN linear op here")

ONEDNN_OP = "mkldnn::_linear_pointwise"


def _ops(fn) -> set[str]:
    """Return the names of the operators ``fn()`` ran."""
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    return {event.key for event in prof.key_averages()}


def _layer(bias: bool = True) -> Linear:
    torch.manual_seed(0)
    return Linear(37, 19, bias=bias)


@pytest.mark.parametrize("bias", [True, False])
@pytest.mark.parametrize("rows", [1, 64])
def test_forward_and_gradients_agree_with_aten(rows, bias):
    layer = _layer(bias)
    wide = torch.randn(rows, 50, requires_grad=True)
    x = wide[:, 3:40]  # a column slice, not contiguous: as the policy reads its inputs
    out = layer(x)
    expected = functional.linear(x, layer.weight, layer.bias)
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-6)
    upstream = torch.randn_like(out)
    found = torch.autograd.grad(out, [wide, *layer.parameters()], upstream)
    wanted = torch.autograd.grad(expected, [wide, *layer.parameters()], upstream)
    for a, b in zip(found, wanted, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def test_the_op_runs_on_onednn_and_not_on_aten():
    layer, x = _layer(), torch.randn(8, 37)
    assert backend_of(layer) == "onednn"
    assert ONEDNN_OP in _ops(lambda: layer(x).sum().backward())
    set_backend(layer, "aten")
    assert backend_of(layer) == "aten"
    assert ONEDNN_OP not in _ops(lambda: layer(x).sum().backward())
    set_backend(layer, "onednn")
    assert ONEDNN_OP not in _ops(lambda: layer(x[0]).sum())  # one vector: ATen's


def test_leading_dimensions_are_rows():
    layer, x = _layer(), torch.randn(3, 5, 37)
    assert ONEDNN_OP in _ops(lambda: layer(x))
    torch.testing.assert_close(layer(x), functional.linear(x, layer.weight, layer.bias))


def test_what_the_fast_path_does_not_take_goes_to_aten_exactly():
    layer = _layer().double()
    x = torch.randn(4, 37, dtype=torch.float64)
    assert torch.equal(layer(x), functional.linear(x, layer.weight, layer.bias))
    empty = torch.zeros(0, 37)  # float32, but no rows for oneDNN
    assert ONEDNN_OP not in _ops(lambda: _layer()(empty)) and _layer()(empty).shape == (0, 19)


def test_an_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="onednn"):
        set_backend(_layer(), "mkl")
    with pytest.raises(ValueError, match="matmul must be one of"):
        PPOConfig(matmul="mkl")


def test_a_ppo_update_on_either_backend_ends_at_the_same_weights():
    """Same seed, same data: the two paths part only by float32 rounding."""
    chunks = [synthetic_chunk(np.random.default_rng(i), 16, 16, 20, 4) for i in range(4)]
    start, trained = {}, {}
    for name in MATMUL_BACKENDS:
        config = PPOConfig(device="cpu", minibatch_size=256, epochs=2, target_kl=None, matmul=name)
        torch.manual_seed(0)
        model = ActorCritic.from_config(20, 4, config)
        start[name] = parameters_to_vector(model.parameters()).detach()
        storage = RolloutStorage(sum(c.num_transitions for c in chunks), 20, 4)
        for chunk in chunks:
            storage.add_chunk(chunk)
        ppo = PPO(model, config, seed=1)
        assert backend_of(model) == name
        ppo.learn(storage)
        trained[name] = parameters_to_vector(model.parameters()).detach()
    assert torch.equal(start["onednn"], start["aten"])
    moved = (trained["aten"] - start["aten"]).abs().max()
    assert moved > 1e-3  # the update did something for the two to agree on
    torch.testing.assert_close(trained["onednn"], trained["aten"], rtol=1e-4, atol=1e-5)
