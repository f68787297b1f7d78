"""Fit a policy's mean action to labelled states: the rescues of `bobmimic rescue --learn`.

A rescue is a failed pushed episode that a search carried to its end by adding offsets to the
policy's actions over a window after the push (`services/rescue.py`). Regressing the policy on
the rescued episodes teaches it the corrected actions inside the windows, while the steps
outside them, where the labels are the policy's own actions, hold it where it was (anchors).
This is one round of expert iteration: search improves on the policy, the policy imitates the
search. Only the actor moves: the critic, the exploration noise and the observation
normaliser stay as they were, so PPO can go on from the result. The saved rescues
(`bobmimic rescue --save`, read by `load_rescues`) are also the learner's demonstrations, the
states and actions of PPO's cloning term (`PPOConfig.demo_coef`).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from shared.rl.model import ActorCritic


@dataclass(frozen=True)
class ImitateConfig:
    """How the policy is fitted to the rescues."""

    epochs: int = 10
    """Passes over the labelled steps (10: the lightest fit measured that moved the pushed
    walk most; closer fits learn the rescues' noise, README: Walk)."""
    minibatch_size: int = 512
    """Steps per gradient step."""
    learning_rate: float = 1e-4
    """Adam learning rate."""
    anchor_weight: float = 1.0
    """Weight of a step outside the windows (labelled with the policy's own action) against
    one inside them."""

    def __post_init__(self) -> None:
        """Refuse settings that cannot train, naming them."""
        if self.epochs < 1 or self.minibatch_size < 1:
            raise ValueError(f"epochs and minibatch_size must be >= 1, got {self}")
        if not self.learning_rate > 0 or not self.anchor_weight >= 0:
            raise ValueError(f"learning_rate must be > 0 and anchor_weight >= 0, got {self}")


def imitate(
    model: ActorCritic,
    obs: np.ndarray,
    actions: np.ndarray,
    window: np.ndarray,
    config: ImitateConfig,
    seed: int = 0,
) -> list[dict[str, float]]:
    """Fit ``model``'s mean action (in place) to ``actions`` [N, A] at raw ``obs`` [N, D],
    steps inside ``window`` [N] weighing 1 and the others ``config.anchor_weight``; return the
    mean squared action error inside and outside the windows before the first epoch and after
    each."""
    if not (len(obs) == len(actions) == len(window)) or not window.any():
        raise ValueError("need as many observations, actions and window flags, some in a window")
    if not (np.isfinite(obs).all() and np.isfinite(actions).all()):
        raise ValueError("the rescues hold a non-finite observation or action")
    generator = torch.Generator().manual_seed(seed)
    x = torch.as_tensor(obs, dtype=torch.float32)
    y = torch.as_tensor(actions, dtype=torch.float32)
    inside = torch.as_tensor(window, dtype=torch.bool)
    weight = torch.where(inside, 1.0, config.anchor_weight)
    params = [p for name, p in model.named_parameters() if name.startswith("actor.")]
    optimizer = torch.optim.Adam(params, lr=config.learning_rate)

    def errors() -> dict[str, float]:
        with torch.no_grad():
            error = (model.mean_action(x) - y).square().sum(-1)
        outside = error[~inside].mean() if (~inside).any() else torch.tensor(0.0)
        return {"window_error": float(error[inside].mean()), "anchor_error": float(outside)}

    history = [errors()]  # before any step
    for _ in range(config.epochs):
        for rows in torch.randperm(len(x), generator=generator).split(config.minibatch_size):
            error = (model.mean_action(x[rows]) - y[rows]).square().sum(-1)
            loss = (weight[rows] * error).sum() / weight[rows].sum().clamp(min=1e-9)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        history.append(errors())
    return history


def stack_rescues(rescued: list[dict]) -> dict[str, np.ndarray]:
    """Return the rescued episodes' steps end to end, with each episode's number."""
    return {
        "obs": np.concatenate([r["obs"] for r in rescued]),
        "actions": np.concatenate([r["actions"] for r in rescued]),
        "window": np.concatenate([r["window"] for r in rescued]),
        "episode": np.concatenate([np.full(len(r["obs"]), i) for i, r in enumerate(rescued)]),
    }


def load_rescues(paths: list[Path]) -> dict[str, np.ndarray]:
    """Return saved rescues (`bobmimic rescue --save`) end to end; raise ValueError naming a
    file that cannot be read as one."""
    if not paths:
        raise ValueError("no rescue files given")
    parts = []
    try:
        for path in paths:
            with np.load(path) as data:
                parts.append({name: data[name] for name in ("obs", "actions", "window")})
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise ValueError(f"cannot read the rescues {path}: {error}") from None
    return stack_rescues(parts)
