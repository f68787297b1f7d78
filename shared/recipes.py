"""Named training recipes: documented settings of the environment and PPO, as config data.

A recipe overrides fields of `EnvConfig` (sub-configs as nested mappings) and `PPOConfig`, and
says whether the mass curriculum runs. ``paper`` is the paper's own method and stays runnable,
so every other recipe is compared with it at equal env steps (README, Results). Flags given on
the command line win over the recipe's values.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from shared.configs import replace_fields
from shared.env.config import EnvConfig
from shared.rl.config import PPOConfig

_STRONG_ENV = {"action_mode": "residual", "torque_limits": "deepmimic"}
_STRONG_PPO = {"gamma": 0.99, "init_log_std": -2.3, "target_kl": 0.05}
# target_kl 0.05: at std 0.1 the KL guard of 0.02 ended nearly every update after its first
# epoch; at 0.05 updates run two epochs on average and the walk reached success 1.0 after 4.3 M
# steps instead of 6.0 M (README, Benchmarks: time to walk)


@dataclass(frozen=True)
class Recipe:
    """A named set of training settings."""

    summary: str
    """One line for --help."""
    env: Mapping[str, Any] = field(default_factory=dict)
    """EnvConfig fields to set; a sub-config (reward, termination, ...) as a nested mapping."""
    ppo: Mapping[str, Any] = field(default_factory=dict)
    """PPOConfig fields to set."""
    curriculum: bool = True
    """Whether `bobmimic up` runs the mass curriculum service."""

    def __post_init__(self) -> None:
        """Refuse a field that the configs do not have, naming it."""
        replace_fields(EnvConfig(), self.env)
        replace_fields(PPOConfig(), self.ppo)

    def apply(self, env: EnvConfig, ppo: PPOConfig) -> tuple[EnvConfig, PPOConfig]:
        """Return env and ppo with this recipe's values set."""
        return replace_fields(env, self.env), replace_fields(ppo, self.ppo)


RECIPES: Mapping[str, Recipe] = MappingProxyType(
    {
        "paper": Recipe(
            "the paper's settings: actions over joint ranges, 50 N m servos, gamma 0.95, the "
            "mass curriculum",
        ),
        "strong": Recipe(
            "residual actions, gamma 0.99, policy std 0.1, KL target 0.05, DeepMimic's torque "
            "limits scaled to Bob's mass, full mass from the start (README, Results: what taught "
            "Bob to walk)",
            env=_STRONG_ENV,
            ppo=_STRONG_PPO,
            curriculum=False,
        ),
        "dynamic": Recipe(
            "strong, plus servos that damp toward the reference's joint velocity instead of "
            "toward rest (fast skills: run, jump; README, Results)",
            env={**_STRONG_ENV, "velocity_feedforward": True},
            ppo=_STRONG_PPO,
            curriculum=False,
        ),
    }
)
