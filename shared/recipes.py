"""Named training recipes: documented settings of the environment and PPO, as config data.

A recipe overrides fields of `EnvConfig` (sub-configs as nested mappings) and `PPOConfig`, and
says whether the mass curriculum runs. ``paper`` is the paper's own method and stays runnable,
so every other recipe is compared with it at equal env steps (README, Results). Flags given on
the command line win over the recipe's values.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from shared.env.config import EnvConfig
from shared.rl.config import PPOConfig

_STRONG_ENV = {"action_mode": "residual", "torque_limits": "deepmimic"}
_STRONG_PPO = {"gamma": 0.99, "init_log_std": -2.3}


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


def replace_fields(config, overrides: Mapping[str, Any]):
    """Return a copy of a config dataclass with fields (and nested sub-config fields) set."""
    names = {f.name for f in dataclasses.fields(config)}
    changes = {}
    for name, value in overrides.items():
        if name not in names:
            raise ValueError(f"{type(config).__name__} has no field {name!r}")
        current = getattr(config, name)
        nested = dataclasses.is_dataclass(current) and isinstance(value, Mapping)
        changes[name] = replace_fields(current, value) if nested else value
    return dataclasses.replace(config, **changes)


def parse_setting(text: str) -> dict[str, Any]:
    """Parse ``a.b.c=VALUE`` (VALUE as JSON, else a string) into {"a": {"b": {"c": VALUE}}}."""
    path, sep, raw = text.partition("=")
    if not sep or not path:
        raise ValueError(f"a setting reads FIELD.PATH=VALUE, got {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    for name in reversed(path.split(".")):
        value = {name: value}
    return value


def merge(base: Mapping[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """Return base with extra merged in, nested mappings merged key by key."""
    out = dict(base)
    for key, value in extra.items():
        both = isinstance(value, Mapping) and isinstance(out.get(key), Mapping)
        out[key] = merge(out[key], value) if both else value
    return out


RECIPES: Mapping[str, Recipe] = MappingProxyType(
    {
        "paper": Recipe(
            "the paper's settings: actions over joint ranges, 50 N m servos, gamma 0.95, the "
            "mass curriculum",
        ),
        "strong": Recipe(
            "residual actions, gamma 0.99, policy std 0.1, DeepMimic's torque limits scaled to "
            "Bob's mass, full mass from the start (README, Results: what taught Bob to walk)",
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
