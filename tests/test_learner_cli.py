"""`bobmimic learner` flags reach the config the actors are built from."""

import argparse

from services.learner.service import add_arguments, config_from_args
from shared.env.config import EnvConfig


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
