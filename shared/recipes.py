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
# steps instead of 6.0 M (docs/benchmarks.md)
_DYNAMIC_ENV = {**_STRONG_ENV, "velocity_feedforward": True}
_STIFF = 3000.0
"""N m/rad of the 18 held joints in the skill recipes: ten times the default; tighter walks,
runs and jumps (docs/results/stiff.md)."""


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
    motions: tuple[str, ...] = ()
    """The clips it is for: `up` and the learner train them when no --motion is given (empty:
    the default walk)."""
    eval_push: float = 0.0
    """Force (N) of the pushed evaluation episodes `up`'s evaluator adds (0: none), for the
    recipes whose figure is the one under a push."""

    def __post_init__(self) -> None:
        """Refuse a field that the configs do not have, naming it."""
        replace_fields(EnvConfig(), self.env)
        replace_fields(PPOConfig(), self.ppo)
        if "motions" in self.env:
            raise ValueError("a recipe names its clips in `motions`, not in env")

    def apply(self, env: EnvConfig, ppo: PPOConfig) -> tuple[EnvConfig, PPOConfig]:
        """Return env and ppo with this recipe's values set (its clips among them)."""
        clips = {"motions": self.motions} if self.motions else {}
        return replace_fields(env, {**self.env, **clips}), replace_fields(ppo, self.ppo)


RECIPES: Mapping[str, Recipe] = MappingProxyType(
    {
        "paper": Recipe(
            "the paper's settings: actions over joint ranges, 50 N m servos, gamma 0.95, the "
            "mass curriculum",
        ),
        "strong": Recipe(
            "residual actions, gamma 0.99, policy std 0.1, KL target 0.05, DeepMimic's torque "
            "limits scaled to Bob's mass, full mass from the start, exploration noise "
            "correlated at 0.5 from step to step, the value network at its own learning rate "
            "of 1e-3 (README, Results: what taught Bob to walk)",
            env=_STRONG_ENV,
            # rho 0.5: the walk sooner in three paired benches (0.90 of the minutes) and tighter
            # at equal steps (53 mm root-relative against 61); the critic at 1e-3 (the policy at
            # 3e-4): the walk after 0.56 and 0.80 of the baseline's env steps in two paired
            # benches (docs/benchmarks.md, sessions 23-24)
            ppo={**_STRONG_PPO, "noise_correlation": 0.5, "critic_learning_rate": 1e-3},
            curriculum=False,
        ),
        "dynamic": Recipe(
            "strong with independent exploration noise, plus servos that damp toward the "
            "reference's joint velocity instead of toward rest (fast skills: run, jump; README, "
            "Results)",
            env=_DYNAMIC_ENV,
            ppo=_STRONG_PPO,
            curriculum=False,
        ),
        # One recipe per skill where the settings differ: each holds the settings its shipped
        # policy folder trained under last (the folder's learner_config.json; checked by
        # tests/test_learner_cli.py), so `--recipe run` stands for the flags that run took.
        # Their policies came through several stages (each folder's train_command.md); a run
        # from scratch under one of these is untried unless the README says otherwise.
        "walk-push": Recipe(
            "strong with independent exploration noise, plus training pushes of up to 500 N "
            "every 2 s, the centre-of-mass term at 0.3 and GAE's lambda at 0.98 "
            "(policies/walk-push)",
            env={
                **_STRONG_ENV,
                "perturbations": {"push_force": 500.0},
                "reward": {"com_weight": 0.3},
            },
            ppo={**_STRONG_PPO, "gae_lambda": 0.98},
            curriculum=False,
            eval_push=300.0,  # the walk row's push (skills issue): 300 N for 0.2 s
        ),
        "run": Recipe(
            "dynamic, plus held joints at 3000 N m/rad, the centre-of-mass term at 0.2 and the "
            "clip's seam mended (policies/run)",
            env={
                **_DYNAMIC_ENV,
                "held_stiffness": _STIFF,
                "reward": {"com_weight": 0.2},
                "mend_seams": ("run",),
            },
            ppo=_STRONG_PPO,
            curriculum=False,
            motions=("run",),
        ),
        "jump": Recipe(
            "dynamic, plus the clip solved by IK past Bob's limits, held joints at 3000 N m/rad, "
            "start phases weighted toward the failing ones (0.8) and the centre-of-mass term at "
            "0.5 (policies/jump)",
            env={
                **_DYNAMIC_ENV,
                "limit_ik": ("jump",),
                "held_stiffness": _STIFF,
                "start_weighting": 0.8,
                "reward": {"com_weight": 0.5},
            },
            ppo=_STRONG_PPO,
            curriculum=False,
            motions=("jump",),
        ),
        "punch": Recipe(
            "dynamic, plus start phases weighted toward the failing ones (0.5) and a foot in the "
            "floor at a start brought up by the knees (policies/punch)",
            env={**_DYNAMIC_ENV, "start_weighting": 0.5, "level_feet": True},
            ppo={**_STRONG_PPO, "target_kl": 0.02},  # trained before the strong recipe's 0.05
            curriculum=False,
            motions=("punch",),
        ),
        "commands": Recipe(
            "dynamic, plus velocity and heading commands (eq. 6-13) and a centre-of-mass term "
            "toward the commanded path at 0.1 (policies/commands)",
            env={**_DYNAMIC_ENV, "commands": {"enabled": True}, "reward": {"path_weight": 0.1}},
            ppo=_STRONG_PPO,
            curriculum=False,
        ),
        "backflip": Recipe(
            "dynamic, plus the clip solved by IK past Bob's limits, held joints at 3000 N m/rad "
            "and start phases weighted toward the failing ones (0.5) (not learnt yet)",
            env={
                **_DYNAMIC_ENV,
                "limit_ik": ("backflip",),
                "held_stiffness": _STIFF,
                "start_weighting": 0.5,
            },
            ppo=_STRONG_PPO,
            curriculum=False,
            motions=("backflip",),
        ),
    }
)
