"""Gaussian actor-critic with a running observation normaliser."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from shared.rl.config import PPOConfig
from shared.rl.linear import Linear

_ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
LOG_STD_BOUNDS = (-5.0, 0.0)
"""Where a state-dependent log std is clamped (std 0.007 to 1, in units of the actions' [-1, 1])."""


class RunningNormalizer(nn.Module):
    """Per-feature running mean, variance and count; its statistics are buffers saved with the
    weights.

    Each feature counts its own samples, so that an input appended to a trained policy's
    observation (`shared.rl.warmstart`) starts at count 0 and takes its statistics from the
    first batch, while the others keep theirs: under one shared count it would move at the
    rate of the source's tens of millions of samples. A blob with one count for all features
    (every checkpoint before session 34) loads as that count on each.
    """

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8) -> None:
        super().__init__()
        self.clip = clip
        self.eps = eps
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros(dim, dtype=torch.float64))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        """Load a single count (older blobs) as every feature's."""
        key = prefix + "count"
        if key in state_dict and state_dict[key].ndim == 0:
            state_dict[key] = state_dict[key].expand(self.count.shape).clone()
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        """Merge the statistics of a batch x [N, dim] (Chan et al. parallel variance)."""
        x = x.reshape(-1, self.mean.numel()).to(self.mean)
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(dim=0)
        batch_var = x.var(dim=0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        # M2 = M2_a + M2_b + delta^2 * n_a * n_b / (n_a + n_b), var = M2 / n
        m2 = self.var * self.count + batch_var * n + delta.square() * self.count * n / total
        self.mean += delta * n / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: Tensor) -> Tensor:
        """Return clip((x - mean) / sqrt(var + eps)) in x's dtype; x may hold a prefix of the
        features (the policy's inputs of an observation that ends in critic-only ones)."""
        width = x.shape[-1]
        mean = self.mean[:width].to(x.dtype)
        std = (self.var[:width] + self.eps).sqrt().to(x.dtype)
        return ((x - mean) / std).clamp(-self.clip, self.clip)


class ValueScale(nn.Module):
    """Running mean and standard deviation of the value network's targets (PopArt, van Hasselt
    et al. 2016): the network predicts (V - mean) / std, so that its targets stay near unit
    scale while the returns grow from a fraction of a second's reward to tens of seconds'.

    The statistics start at mean 0 and std 1 (V is the network's output, exactly) and follow
    each batch with weight max(rate, 1 / batches seen): the first batch sets them, later ones
    move them by ``rate``."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean_square", torch.ones((), dtype=torch.float64))
        self.register_buffer("batches", torch.zeros((), dtype=torch.float64))

    @property
    def std(self) -> Tensor:
        """Return the standard deviation (float64; at least 1e-4)."""
        return (self.mean_square - self.mean.square()).clamp(min=1e-8).sqrt()

    @torch.no_grad()
    def update(self, targets: Tensor, rate: float) -> None:
        """Move the statistics toward those of a batch of targets."""
        x = targets.detach().reshape(-1).to(self.mean)
        if x.numel() == 0:
            return
        self.batches += 1
        weight = max(rate, 1.0 / float(self.batches))
        self.mean.lerp_(x.mean(), weight)
        self.mean_square.lerp_(x.square().mean(), weight)

    def standardise(self, values: Tensor) -> Tensor:
        """Return (values - mean) / std in the values' dtype."""
        return (values - self.mean.to(values.dtype)) / self.std.to(values.dtype)

    def restore(self, standardised: Tensor) -> Tensor:
        """Return standardised values back in the targets' scale: x std + mean."""
        dtype = standardised.dtype
        return standardised * self.std.to(dtype) + self.mean.to(dtype)


@torch.no_grad()
def rescale_output(layer: nn.Linear, old: tuple[Tensor, Tensor], new: tuple[Tensor, Tensor]):
    """Rescale a one-output layer y = W h + b read as y old_std + old_mean so that y new_std +
    new_mean is the same value: W <- W old_std / new_std, b <- (b old_std + old_mean -
    new_mean) / new_std (in float64)."""
    (old_mean, old_std), (new_mean, new_std) = old, new
    weight, bias = layer.weight, layer.bias
    weight.copy_((weight.double() * (old_std / new_std)).to(weight.dtype))
    bias.copy_(((bias.double() * old_std + old_mean - new_mean) / new_std).to(bias.dtype))


def mlp(
    in_dim: int, hidden: tuple[int, ...], out_dim: int, activation: str, out_gain: float
) -> nn.Sequential:
    """Build an MLP with orthogonal weights (gain sqrt 2 inside, out_gain on the last layer)."""
    sizes = (in_dim, *hidden)
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [_orthogonal(Linear(a, b), math.sqrt(2.0)), _ACTIVATIONS[activation]()]
    layers.append(_orthogonal(Linear(sizes[-1], out_dim), out_gain))
    return nn.Sequential(*layers)


def _zeroed(layer: nn.Linear) -> nn.Linear:
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def _orthogonal(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class ActorCritic(nn.Module):
    """Gaussian MLP policy with a learnt log std and a separate MLP critic.

    The log std is one learnt vector (state independent, PPO's own), or with ``state_std`` that
    vector plus a linear head on the policy's last hidden layer, clamped to LOG_STD_BOUNDS: PPO
    can then widen the noise where wide actions pay and narrow it where they cost (the calm
    walk's tracking). The head starts at zero weights, so a fresh or warm-started model acts as
    one without it; its input is detached, so the std's gradient leaves the mean's features
    alone.

    Every method takes raw observations and normalises them with `normalizer`; the normaliser is
    only changed by an explicit `normalizer.update(raw_obs)`. Actions are unbounded Gaussian
    samples (the environment clips them to [-1, 1]); log-probabilities are of the unclipped sample.

    The last ``critic_inputs`` of the ``obs_dim`` inputs are the critic's alone (privileged
    inputs: what training knows and Bob could not sense, such as a push under way): the policy
    reads the first ``policy_dim``, and takes observations of either width.

    With ``value_scale`` the critic predicts standardised values (`ValueScale`); `value`
    returns them in the returns' scale either way.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: tuple[int, ...] = (256, 256),
        activation: str = "relu",
        init_log_std: float = -1.0,
        obs_clip: float = 10.0,
        critic_hidden_sizes: tuple[int, ...] = (),
        critic_inputs: int = 0,
        value_scale: bool = False,
        state_std: bool = False,
    ) -> None:
        super().__init__()
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {list(_ACTIVATIONS)}, got {activation!r}")
        if not 0 <= critic_inputs < obs_dim:
            raise ValueError(f"critic_inputs must lie in [0, {obs_dim}), got {critic_inputs}")
        self.obs_dim = obs_dim
        self.critic_inputs = critic_inputs
        self.policy_dim = obs_dim - critic_inputs
        self.act_dim = act_dim
        self.hidden_sizes = tuple(hidden_sizes)
        self.critic_hidden_sizes = tuple(critic_hidden_sizes) or self.hidden_sizes
        self.activation = activation
        self.normalizer = RunningNormalizer(obs_dim, clip=obs_clip)
        self.actor = mlp(self.policy_dim, self.hidden_sizes, act_dim, activation, out_gain=0.01)
        self.critic = mlp(obs_dim, self.critic_hidden_sizes, 1, activation, out_gain=1.0)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))
        self.std_head = _zeroed(Linear(self.hidden_sizes[-1], act_dim)) if state_std else None
        self.value_scale = ValueScale() if value_scale else None

    @classmethod
    def from_config(
        cls, obs_dim: int, act_dim: int, config: PPOConfig, critic_inputs: int = 0
    ) -> ActorCritic:
        """Build the network that `config` describes (``critic_inputs``: the class's)."""
        return cls(
            obs_dim,
            act_dim,
            config.hidden_sizes,
            config.activation,
            config.init_log_std,
            config.obs_clip,
            config.critic_hidden_sizes,
            critic_inputs,
            value_scale=config.value_norm_rate > 0.0,
            state_std=config.state_std,
        )

    @property
    def obs_clip(self) -> float:
        """Return the normalised-observation clip."""
        return self.normalizer.clip

    def value(self, obs: Tensor) -> Tensor:
        """Return V(obs) with shape obs.shape[:-1]."""
        value = self.critic(self.normalizer(obs)).squeeze(-1)
        return value if self.value_scale is None else self.value_scale.restore(value)

    def standardised(self, *values: Tensor) -> tuple[Tensor, ...]:
        """Return values in the scale the critic predicts (unchanged without a value scale)."""
        if self.value_scale is None:
            return values
        return tuple(self.value_scale.standardise(v) for v in values)

    @torch.no_grad()
    def update_value_scale(self, targets: Tensor, rate: float) -> None:
        """Move the value scale toward a batch of targets and rescale the critic's last layer
        so that V(obs) stays as it was (PopArt's output-preserving update)."""
        scale, last = self.value_scale, self.critic[-1]
        if scale is None:
            raise ValueError("this model has no value scale (build it with value_scale=True)")
        old_mean, old_std = scale.mean.clone(), scale.std
        scale.update(targets, rate)
        rescale_output(last, (old_mean, old_std), (scale.mean, scale.std))

    def mean_action(self, obs: Tensor) -> Tensor:
        """Return the Gaussian mean mu(obs) [..., act_dim] of observations [..., obs_dim] or
        of their policy inputs alone [..., policy_dim]."""
        return self.actor(self._policy_inputs(obs))

    def _policy_inputs(self, obs: Tensor) -> Tensor:
        """Return the normalised inputs the policy reads (the first ``policy_dim``)."""
        return self.normalizer(obs[..., : self.policy_dim])

    def policy(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Return the Gaussian's mean [..., act_dim] and log std: the learnt vector [act_dim],
        or with a state std head each state's own [..., act_dim]."""
        if self.std_head is None:
            return self.mean_action(obs), self.log_std
        hidden = self.actor[:-1](self._policy_inputs(obs))
        log_std = self.log_std + self.std_head(hidden.detach())
        return self.actor[-1](hidden), log_std.clamp(*LOG_STD_BOUNDS)

    def log_prob(self, mean: Tensor, actions: Tensor, log_std: Tensor | None = None) -> Tensor:
        """Return sum_i log N(a_i; mu_i, sigma_i) over the action dimension (``log_std``: from
        `policy`; None: the learnt vector)."""
        log_std = self.log_std if log_std is None else log_std
        z = (actions - mean) * torch.exp(-log_std)
        return (-0.5 * z.square() - log_std - _LOG_SQRT_2PI).sum(-1)

    def entropy(self, log_std: Tensor | None = None) -> Tensor:
        """Return the Gaussian entropy sum_i (1/2 + log sqrt(2 pi) + log sigma_i): a scalar for
        the learnt vector, one per state for a state's own log std."""
        log_std = self.log_std if log_std is None else log_std
        return (0.5 + _LOG_SQRT_2PI + log_std).sum(-1)

    @torch.no_grad()
    def act(self, obs: Tensor, deterministic: bool = False) -> tuple[Tensor, Tensor, Tensor]:
        """Sample an action and return (action, log-prob of that action, value)."""
        mean, log_std = self.policy(obs)
        noise = 0.0 if deterministic else torch.exp(log_std) * torch.randn_like(mean)
        action = mean + noise  # a = mu + sigma * N(0, I)
        return action, self.log_prob(mean, action, log_std), self.value(obs)

    def evaluate(
        self,
        obs: Tensor,
        actions: Tensor,
        policy: tuple[Tensor, Tensor] | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Return (log-prob of actions, entropy per sample, value), differentiably; ``policy``:
        `policy(obs)`, where the caller has it already."""
        mean, log_std = self.policy(obs) if policy is None else policy
        logp = self.log_prob(mean, actions, log_std)
        return logp, self.entropy(log_std).expand_as(logp), self.value(obs)
