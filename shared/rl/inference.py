"""The policy half of an `ActorCritic` in numpy, for the actors' per-step sampling.

At an actor's batch sizes (8 to 32 rows) torch spends most of a forward pass in per-operator
dispatch; the same three matrix products in numpy cost a third of that, and an actor needs
neither the critic nor autograd. The torch model stays the one source of the weights: `load`
copies them after every update, and a test holds the two to the same means and log-probs.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from shared.rl.model import LOG_STD_BOUNDS, ActorCritic

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
_ACTIVATIONS = {
    "relu": lambda x: np.maximum(x, 0.0, out=x),
    "tanh": lambda x: np.tanh(x, out=x),
    "elu": lambda x: np.where(x > 0.0, x, np.expm1(np.minimum(x, 0.0))),
}


class NumpyPolicy:
    """Sample actions and their log-probabilities as `ActorCritic.act` does, in float32.

    With ``correlation`` rho > 0 the exploration noise of each row is an AR(1) process in time,
    eps_t = rho eps_(t-1) + sqrt(1 - rho^2) xi_t, restarted at a fresh episode: still N(0, I)
    at every step (the action's log-probability is the policy's own), but steps of noise that
    last about 1 / (1 - rho) control steps instead of one, so that exploring tries whole
    motions (a step aside) rather than jitter that the servos average out.
    """

    def __init__(self, model: ActorCritic, seed: int | None = None, correlation: float = 0.0):
        if not 0.0 <= correlation < 1.0:
            raise ValueError(f"the noise correlation must lie in [0, 1), got {correlation}")
        self.rng = np.random.default_rng(seed)
        self.correlation = correlation
        self._noise: np.ndarray | None = None  # each row's last noise (correlation > 0)
        self.load(model)

    @torch.no_grad()
    def load(self, model: ActorCritic) -> None:
        """Copy the normaliser, the actor MLP and the log std out of ``model``."""
        norm, width = model.normalizer, model.policy_dim  # the policy's inputs: a prefix
        self.width = width
        self.mean = norm.mean[:width].to(torch.float32).numpy().copy()
        self.std = (norm.var[:width] + norm.eps).sqrt().to(torch.float32).numpy().copy()
        self.clip = float(norm.clip)
        linears = [layer for layer in model.actor if isinstance(layer, nn.Linear)]
        self.layers = [_transposed(layer) for layer in linears]
        self.activation = _ACTIVATIONS[model.activation]
        self.log_std = model.log_std.float().numpy().copy()
        self.std_action = np.exp(self.log_std)
        self._logp_constant = float(self.log_std.sum() + len(self.log_std) * _LOG_SQRT_2PI)
        head = model.std_head
        self.std_head = None if head is None else _transposed(head)

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        """Return the Gaussian mean mu(obs) [N, act_dim] of raw observations [N, obs_dim] (or
        of their policy inputs alone)."""
        return self._forward(obs)[0]

    def _forward(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the mean [N, act_dim] and the last hidden layer [N, width] of ``obs``."""
        x = np.asarray(obs, dtype=np.float32)[:, : self.width]
        x = np.clip((x - self.mean) / self.std, -self.clip, self.clip)
        for weight, bias in self.layers[:-1]:
            x = self.activation(x @ weight + bias)
        weight, bias = self.layers[-1]
        return x @ weight + bias, x

    def act(
        self, obs: np.ndarray, deterministic: bool = False, fresh: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sample a = mu + sigma * N(0, I); return (action, log-prob of that action).

        ``fresh`` [N] bool: rows whose episode starts with this observation (their correlated
        noise starts anew; nothing to do without correlation)."""
        mean, hidden = self._forward(obs)
        if self.std_head is None:
            std, constant = self.std_action, self._logp_constant
        else:  # each state's own log std (`ActorCritic.policy`)
            weight, bias = self.std_head
            log_std = np.clip(self.log_std + hidden @ weight + bias, *LOG_STD_BOUNDS)
            std = np.exp(log_std)
            constant = log_std.sum(-1) + log_std.shape[-1] * _LOG_SQRT_2PI
        action = mean if deterministic else mean + std * self._draw(mean.shape, fresh)
        z = (action - mean) / std
        return action, -0.5 * np.einsum("ij,ij->i", z, z) - constant

    def _draw(self, shape: tuple[int, ...], fresh: np.ndarray | None) -> np.ndarray:
        """Return this step's standard-normal noise [N, act_dim]: independent draws, or the
        AR(1) process of ``correlation`` (one draw per step either way)."""
        xi = self.rng.standard_normal(shape, np.float32)
        if self.correlation == 0.0:
            return xi
        if self._noise is None or self._noise.shape != shape:
            self._noise = xi
            return xi
        rho = np.float32(self.correlation)
        noise = rho * self._noise + np.sqrt(np.float32(1.0) - rho * rho) * xi
        if fresh is not None:
            noise[fresh] = xi[fresh]
        self._noise = noise
        return noise


def _transposed(layer: nn.Linear) -> tuple[np.ndarray, np.ndarray]:
    """Return a linear layer's (weight.T, bias) as float32 numpy arrays, for x @ W + b."""
    return layer.weight.T.to(torch.float32).numpy().copy(), layer.bias.float().numpy().copy()
