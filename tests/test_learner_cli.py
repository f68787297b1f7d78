"""`bobmimic learner` flags and recipes reach the config the actors are built from."""

import argparse
import dataclasses

import pytest

from services.learner.service import add_arguments, config_from_args
from shared.env.config import EnvConfig
from shared.recipes import RECIPES, Recipe
from shared.rl.config import PPOConfig


def _config(tmp_path, *argv):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return config_from_args(parser.parse_args(["--run-dir", str(tmp_path), *argv]))


def test_defaults_are_the_papers(tmp_path):
    config = _config(tmp_path)
    assert config.env.action_mode == "range" and config.env.torque_limits == "paper"
    assert config.ppo.init_log_std == -1.0


def test_flags_reach_the_env_and_ppo_configs(tmp_path):
    config = _config(
        tmp_path,
        "--action-mode",
        "residual",
        "--torque-limits",
        "deepmimic",
        "--init-log-std",
        "-2.3",
    )
    assert config.env.action_mode == "residual" and config.env.torque_limits == "deepmimic"
    assert config.ppo.init_log_std == -2.3
    # what the actors receive: the env config survives the trip through a plain dict
    assert EnvConfig.from_dict(config.env.to_dict()) == config.env


def test_a_recipe_sets_its_fields_and_a_given_flag_wins(tmp_path):
    dynamic = _config(tmp_path, "--recipe", "dynamic")
    assert dynamic.recipe == "dynamic"
    assert dynamic.env.velocity_feedforward and dynamic.env.action_mode == "residual"
    assert dynamic.ppo.gamma == 0.99 and dynamic.ppo.init_log_std == -2.3
    assert _config(tmp_path, "--recipe", "dynamic", "--gamma", "0.95").ppo.gamma == 0.95
    # a recipe changes nothing it does not name
    strong, paper = _config(tmp_path, "--recipe", "strong"), _config(tmp_path)
    assert dataclasses.replace(strong.ppo, gamma=0.95, init_log_std=-1.0) == paper.ppo
    assert strong.env.commands == paper.env.commands and strong.env.reward == paper.env.reward


def test_every_recipe_builds_and_a_misspelt_field_is_refused():
    for recipe in RECIPES.values():
        recipe.apply(EnvConfig(), PPOConfig())
    with pytest.raises(ValueError, match="no field 'gama'"):
        Recipe("typo", ppo={"gama": 0.9})
    with pytest.raises(ValueError, match="no field 'weight'"):
        Recipe("typo", env={"reward": {"weight": 1.0}})
    nested = Recipe("nested", env={"reward": {"end_effector_weight": 0.15}})
    env = nested.apply(EnvConfig(), PPOConfig())[0]
    assert env.reward.end_effector_weight == 0.15 and env.reward.pose_weight == 0.72


def test_set_reaches_any_field_and_wins_over_recipe_and_flags(tmp_path):
    config = _config(
        tmp_path,
        "--recipe",
        "strong",
        "--gamma",
        "0.9",
        "--set",
        "env.reward.end_effector_weight=0.15",
        "--set",
        "env.reward.pose_weight=0.65",
        "--set",
        "ppo.gamma=0.97",
        "--set",
        "ppo.hidden_sizes=[512, 256]",
        "--set",
        "batch_samples=4096",
    )
    assert config.env.reward.end_effector_weight == 0.15 and config.env.reward.pose_weight == 0.65
    assert config.env.reward.com_weight == 0.11  # its neighbours stay
    assert config.ppo.gamma == 0.97 and config.ppo.hidden_sizes == (512, 256)
    assert config.batch_samples == 4096 and config.env.action_mode == "residual"
    with pytest.raises(ValueError, match="no field 'rewards'"):
        _config(tmp_path, "--set", "env.rewards.pose_weight=1")
    with pytest.raises(ValueError, match="FIELD.PATH=VALUE"):
        _config(tmp_path, "--set", "env.reward.pose_weight")
