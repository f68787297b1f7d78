"""PPO update against behaviour-policy log-probabilities, for lagging asynchronous actors."""

from __future__ import annotations

from collections import defaultdict
from typing import Protocol

import torch
from torch import Tensor, nn

from shared.rl.config import PPOConfig
from shared.rl.device import resolve_device
from shared.rl.linear import set_backend
from shared.rl.model import ActorCritic
from shared.rl.storage import Batch, RolloutStorage, iterate_minibatches


class Mirror(Protocol):
    """A left-right mirror of a policy's raw inputs [B, D] and of its actions [B, A]."""

    def observations(self, obs: Tensor) -> Tensor: ...

    def actions(self, actions: Tensor) -> Tensor: ...

    def on_reference(self, obs: Tensor) -> Tensor: ...


class PPO:
    """Clipped-surrogate PPO on an ActorCritic, with an Adam optimiser and a KL guard.

    Off-policy data from lagging actors is corrected with the behaviour log-probabilities mu
    carried in the batch. surrogate="behaviour" clips the ratio pi_theta / mu (standard PPO, the
    trust region is centred on the acting policy); surrogate="decoupled" clips pi_theta / pi_start
    around the policy at the start of the update and weights each sample by min(pi_start / mu, c)
    (Hilton et al. 2021, "Batch size-invariance for policy optimization"). The KL guard measures
    the drift from pi_start in both cases.
    """

    def __init__(self, model: ActorCritic, config: PPOConfig, seed: int = 0) -> None:
        if config.value_norm_rate > 0.0 and model.value_scale is None:
            raise ValueError(
                "value_norm_rate needs a model with a value scale (ActorCritic.from_config)"
            )
        self.config = config
        self.device = resolve_device(config.device)
        self.model = model.to(self.device)
        set_backend(model, config.matmul)
        self._networks = _split(model)
        self.optimizer = torch.optim.Adam(
            _parameter_groups(model, *self._networks, config),
            lr=config.learning_rate,
            eps=config.adam_eps,
        )
        self.generator = torch.Generator().manual_seed(seed)
        self.demonstrations: tuple[Tensor, Tensor] | None = None
        # the cloning term's weight in the next update (the learner sets it from the config's
        # schedule; 0: PPO alone, whatever the demonstrations), and the demonstrations' own
        # draws, so that PPO's minibatches stay those of a run without them
        self.demo_weight = 0.0
        self._demo_generator = torch.Generator().manual_seed(seed + 1)
        self.mirror: Mirror | None = None

    def set_demonstrations(self, obs: Tensor, actions: Tensor) -> None:
        """Hold demonstrated raw observations [N, D] and actions [N, A] for the cloning term
        (`PPOConfig.demo_coef`)."""
        if len(obs) != len(actions) or len(obs) == 0:
            raise ValueError(
                f"need as many demonstrated states as actions, got {len(obs)}, {len(actions)}"
            )
        self.demonstrations = (obs.to(self.device), actions.to(self.device))

    def set_mirror(self, mirror: Mirror) -> None:
        """Hold the mirror of the policy's inputs and actions for the symmetry term
        (`PPOConfig.mirror_coef`; `shared.env.mirror.PolicyMirror`)."""
        self.mirror = mirror

    def take_configured_rates(self) -> list[tuple[float, float]]:
        """Set each parameter group's rate to the config's and return (was, now) for each one
        that changed. An optimiser state loaded from a checkpoint carries the rates it was
        saved with: a resume with another `learning_rate` or `critic_learning_rate` takes the
        new ones, except the rate that kl_mode "adaptive_lr" adapts (the policy's), which goes
        on from where it had got to."""
        cfg = self.config
        rates = [cfg.learning_rate]
        if cfg.critic_learning_rate is not None:
            rates.append(cfg.critic_learning_rate)
        changed = []
        for index, (group, rate) in enumerate(zip(self.optimizer.param_groups, rates, strict=True)):
            if (index == 0 and cfg.kl_mode == "adaptive_lr") or group["lr"] == rate:
                continue
            changed.append((float(group["lr"]), rate))
            group["lr"] = rate
        return changed

    @property
    def learning_rate(self) -> float:
        """Return the optimiser's current learning rate (the policy's, under a critic's own)."""
        return float(self.optimizer.param_groups[0]["lr"])

    def learn(self, storage: RolloutStorage) -> dict[str, float]:
        """Update the normaliser on the stored observations, build the batch, update, clear."""
        self.model.normalizer.update(storage.observations())
        cfg = self.config
        batch = storage.compute_batch(self.model.value, cfg.gamma, cfg.gae_lambda, self.device)
        stats = self.update(batch)
        storage.clear()
        return stats

    def update(self, batch: Batch) -> dict[str, float]:
        """Run epochs x minibatches of PPO on a batch (keys in storage.Batch); return statistics."""
        cfg = self.config
        batch = {key: value.to(self.device) for key, value in batch.items()}
        if cfg.value_norm_rate > 0.0:  # the batch's values keep their scale: V is preserved
            self.model.update_value_scale(batch["returns"], cfg.value_norm_rate)
        batch["advantages"] = self._normalized(batch["advantages"])
        batch.update(self._ratio_anchor(batch))
        sums: dict[str, float] = defaultdict(float)
        steps = epochs_run = 0
        for _ in range(cfg.epochs):
            epoch_kl = []
            for minibatch in iterate_minibatches(batch, cfg.minibatch_size, self.generator):
                stats = self._step(minibatch)
                self._adapt_learning_rate(stats["approx_kl"])
                for key, value in stats.items():
                    sums[key] += value
                epoch_kl.append(stats["approx_kl"])
            steps += len(epoch_kl)
            epochs_run += 1
            if self._should_stop(sum(epoch_kl) / len(epoch_kl)):
                break
        return {
            **{key: value / steps for key, value in sums.items()},
            "explained_variance": explained_variance(batch["values"], batch["returns"]),
            "behaviour_kl": _approx_kl(batch["logp_start"] - batch["logp"]).item(),
            "learning_rate": self.learning_rate,
            "epochs_run": float(epochs_run),
            "samples": float(batch["obs"].shape[0]),
        }

    def _step(self, mb: Batch) -> dict[str, float]:
        cfg = self.config
        mean, log_std = self.model.policy(mb["obs"])  # the mean kept for the mirror term
        logp, entropy, value = self.model.evaluate(mb["obs"], mb["actions"], (mean, log_std))
        ratio = torch.exp(logp - mb["logp_anchor"])  # r = pi_theta(a|s) / anchor(a|s)
        adv = mb["advantages"]
        clipped = ratio.clamp(1.0 - cfg.clip_ratio, 1.0 + cfg.clip_ratio)
        # L = -E_mu[w min(r A, clip(r, 1 - eps, 1 + eps) A)]
        policy_loss = -(mb["weight"] * torch.min(ratio * adv, clipped * adv)).mean()
        value_loss = self._value_loss(*self.model.standardised(value, mb["values"], mb["returns"]))
        entropy_mean = entropy.mean()
        loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy_mean
        terms = {}
        if self.demonstrations is not None and self.demo_weight > 0.0:
            demo_error = self._demo_error()
            loss = loss + self.demo_weight * demo_error
            terms = {"demo_error": demo_error.item(), "demo_weight": self.demo_weight}
        if self.mirror is not None and cfg.mirror_coef > 0.0:
            mirror_error = self._mirror_error(mb["obs"], mean)
            loss = loss + cfg.mirror_coef * mirror_error
            terms["mirror_error"] = mirror_error.item()
        if self.model.std_head is not None:  # how far the states' noise has spread apart
            stds = torch.exp(log_std.detach()).mean(-1)
            terms.update(state_std_min=stds.min().item(), state_std_max=stds.max().item())
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norms = self._clip_gradients()
        self.optimizer.step()
        with torch.no_grad():
            approx_kl = _approx_kl(logp - mb["logp_start"])
            clip_fraction = ((ratio - 1.0).abs() > cfg.clip_ratio).float().mean()
        return {
            "loss": loss.item(),
            "policy_loss": policy_loss.item(),
            "value_loss": value_loss.item(),
            "entropy": entropy_mean.item(),
            "approx_kl": approx_kl.item(),
            "clip_fraction": clip_fraction.item(),
            **grad_norms,
            **terms,
        }

    def _demo_error(self) -> Tensor:
        """Return E ||mu(s) - a||^2 over a minibatch of the demonstrations (the cloning term)."""
        obs, actions = self.demonstrations
        size = min(self.config.demo_minibatch_size, len(obs))
        rows = torch.randint(len(obs), (size,), generator=self._demo_generator).to(self.device)
        return (self.model.mean_action(obs[rows]) - actions[rows]).square().sum(-1).mean()

    def _mirror_error(self, obs: Tensor, mean: Tensor) -> Tensor:
        """Return E ||f(s) - M_a f(M_s s)||^2 over a minibatch's states, given their mean
        actions mu(s) (the symmetry term): f = mu, or under mirror_feedback f(s) = mu(s) -
        mu(s on its reference)."""
        inputs = obs[:, : self.model.policy_dim]
        mirrored_inputs = self.mirror.observations(inputs)
        mirrored = self.model.mean_action(mirrored_inputs)
        if self.config.mirror_feedback:
            on_reference = self.mirror.on_reference
            mean = mean - self.model.mean_action(on_reference(inputs))
            mirrored = mirrored - self.model.mean_action(on_reference(mirrored_inputs))
        return (mean - self.mirror.actions(mirrored)).square().sum(-1).mean()

    def _clip_gradients(self) -> dict[str, float]:
        """Clip the gradients (clip_per_network or their global norm); return the norms before."""
        cfg, (policy, critic) = self.config, self._networks
        if cfg.clip_per_network:
            policy_norm = nn.utils.clip_grad_norm_(policy, cfg.max_grad_norm)
            critic_norm = nn.utils.clip_grad_norm_(critic, cfg.max_grad_norm)
            total = torch.hypot(policy_norm, critic_norm)
        else:  # each gradient's norm once; the networks' and the global one follow from them
            norms = {p: torch.linalg.vector_norm(p.grad) for p in self.model.parameters()}
            policy_norm, critic_norm, total = (
                torch.linalg.vector_norm(torch.stack([norms[p] for p in params]))
                for params in (policy, critic, norms)
            )
            nn.utils.clip_grads_with_norm_(self.model.parameters(), cfg.max_grad_norm, total)
        return {
            "grad_norm": total.item(),
            "policy_grad_norm": policy_norm.item(),
            "critic_grad_norm": critic_norm.item(),
        }

    @torch.no_grad()
    def _ratio_anchor(self, batch: Batch) -> Batch:
        """Return logp_start, and the ratio's anchor logp and sample weight for the surrogate."""
        logp_start = self.model.evaluate(batch["obs"], batch["actions"])[0]
        if self.config.surrogate == "behaviour":  # anchor mu, w = 1
            return {
                "logp_start": logp_start,
                "logp_anchor": batch["logp"],
                "weight": torch.ones_like(logp_start),
            }
        # decoupled (Hilton et al. 2021): anchor pi_start, w = min(pi_start / mu, c)
        weight = torch.exp(logp_start - batch["logp"]).clamp(max=self.config.max_behaviour_weight)
        return {"logp_start": logp_start, "logp_anchor": logp_start, "weight": weight}

    def _value_loss(self, value: Tensor, old_value: Tensor, returns: Tensor) -> Tensor:
        if self.config.value_clip is None:
            return 0.5 * (value - returns).square().mean()  # 1/2 E[(V - R)^2]
        c = self.config.value_clip
        clipped = old_value + (value - old_value).clamp(-c, c)
        # 1/2 E[max((V - R)^2, (V_old + clip(V - V_old, -c, c) - R)^2)]
        return 0.5 * torch.max((value - returns).square(), (clipped - returns).square()).mean()

    def _normalized(self, advantages: Tensor) -> Tensor:
        if not self.config.normalize_advantages or advantages.numel() < 2:
            return advantages
        return (advantages - advantages.mean()) / (advantages.std() + 1e-8)  # (A - mean) / std

    def _adapt_learning_rate(self, kl: float) -> None:
        cfg = self.config
        if cfg.kl_mode != "adaptive_lr" or cfg.target_kl is None:
            return
        lr = self.learning_rate
        if kl > 2.0 * cfg.target_kl:
            lr = max(cfg.min_learning_rate, lr / 1.5)
        elif kl < 0.5 * cfg.target_kl:
            lr = min(cfg.max_learning_rate, lr * 1.5)
        self.optimizer.param_groups[0]["lr"] = lr  # the policy's group (the only one by default)

    def _should_stop(self, epoch_kl: float) -> bool:
        cfg = self.config
        early_stop = cfg.kl_mode == "early_stop" and cfg.target_kl is not None
        return early_stop and epoch_kl > cfg.target_kl


def _split(model: ActorCritic) -> tuple[list[Tensor], list[Tensor]]:
    """Return the policy's parameters (log std included) and the value network's."""
    critic = list(model.critic.parameters())
    in_critic = {id(p) for p in critic}
    return [p for p in model.parameters() if id(p) not in in_critic], critic


def _parameter_groups(
    model: ActorCritic, policy: list[Tensor], critic: list[Tensor], config: PPOConfig
) -> list[dict]:
    """Return Adam's parameter groups: all of the model's parameters in one, in its order, or
    under ``critic_learning_rate`` the policy's (`_split`) first and the value network's, at its
    own rate, second."""
    if config.critic_learning_rate is None:
        return [{"params": list(model.parameters())}]
    return [{"params": policy}, {"params": critic, "lr": config.critic_learning_rate}]


def _approx_kl(log_ratio: Tensor) -> Tensor:
    """Return the k3 estimate E[(r - 1) - log r] of KL, r = exp(log_ratio) under the sampler."""
    return (torch.expm1(log_ratio) - log_ratio).mean()


def explained_variance(values: Tensor, returns: Tensor) -> float:
    """Return 1 - Var[R - V] / Var[R] (nan when the returns are constant)."""
    var_returns = returns.var()
    if var_returns.item() == 0.0:
        return float("nan")
    return (1.0 - (returns - values).var() / var_returns).item()
