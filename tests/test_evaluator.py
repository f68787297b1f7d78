"""Evaluator figures: deterministic batched first episodes of a real policy in the real env."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from services.evaluator.evaluate import (
    Push,
    _Tally,
    _Travel,
    evaluate_policy,
    evaluate_weights,
    max_episode_steps,
)
from shared.env import BobVecEnv
from shared.env.config import CommandConfig, EnvConfig, PerturbationConfig, TerminationConfig
from shared.env.termination import FALL_CAUSES
from shared.rl import ActorCritic, weights_to_bytes

SHORT = EnvConfig(termination=TerminationConfig(episode_seconds=1.0))
FIGURES = {
    "episodes",
    "episode_length_s",
    "episode_fraction",
    "success_rate",
    "body_pos_error_mm",
    "body_pos_error_relative_mm",
    "joint_angle_error_rad",
    "return",
    "mass_scale",
}


def fresh_model(config: EnvConfig) -> ActorCritic:
    """Return a freshly initialised (seeded) ActorCritic with the env's dimensions."""
    env = BobVecEnv(config, 1, 0)
    torch.manual_seed(0)
    return ActorCritic(env.obs_dim, env.act_dim)


@pytest.fixture(scope="module")
def model() -> ActorCritic:
    return fresh_model(SHORT)


def test_figures_are_finite_in_range_and_reproducible(model: ActorCritic) -> None:
    figures = evaluate_policy(model, SHORT, "walk", 1.0, 3, seed=1)
    assert set(figures) == FIGURES
    assert all(math.isfinite(v) for v in figures.values())
    assert figures["episodes"] == 3 and figures["mass_scale"] == 1.0
    assert 0.0 < figures["episode_length_s"] <= 1.0
    assert 0.0 < figures["episode_fraction"] <= 1.0
    assert figures["episode_fraction"] == pytest.approx(figures["episode_length_s"] / 1.0)
    assert 0.0 <= figures["success_rate"] <= 1.0
    for name in ("body_pos_error_mm", "body_pos_error_relative_mm", "joint_angle_error_rad"):
        assert figures[name] > 0.0
    assert figures["body_pos_error_mm"] < 1000.0  # episodes end once the mean error passes 0.5 m
    assert figures["return"] > 0.0
    assert evaluate_policy(model, SHORT, "walk", 1.0, 3, seed=1) == figures
    assert evaluate_policy(model, SHORT, "walk", 1.0, 3, seed=2) != figures


def test_short_episodes_survive_to_the_time_limit(model: ActorCritic) -> None:
    three_steps = replace(
        SHORT, termination=TerminationConfig(episode_seconds=3 * SHORT.control_dt)
    )
    figures = evaluate_policy(model, three_steps, "walk", 0.5, 2, seed=0)
    assert figures["success_rate"] == 1.0 and figures["episode_fraction"] == 1.0
    assert figures["episode_length_s"] == pytest.approx(3 * SHORT.control_dt)
    assert figures["mass_scale"] == 0.5


def test_untrained_policy_fails_within_a_long_episode(model: ActorCritic) -> None:
    long = replace(SHORT, termination=TerminationConfig(episode_seconds=5.0))
    figures = evaluate_policy(model, long, "walk", 1.0, 2, seed=0)
    assert figures["success_rate"] == 0.0 and figures["episode_fraction"] < 1.0


def test_none_clips_count_the_steps_left_in_the_clip() -> None:
    config = EnvConfig(motions=("kick",), termination=TerminationConfig(episode_seconds=100.0))
    env = BobVecEnv(config, 4, seed=3)
    env.reset()
    full = max_episode_steps(env)
    left = (env.references[0].duration - env.state.start_time) / config.control_dt
    np.testing.assert_array_equal(full, np.ceil(left - 1e-9))
    assert (full < round(100.0 / config.control_dt)).all()


def test_commands_and_several_motions() -> None:
    config = EnvConfig(
        motions=("walk", "kick"),
        commands=CommandConfig(enabled=True),
        termination=TerminationConfig(episode_seconds=0.5),
    )
    model = fresh_model(config)
    for motion in config.motions:  # each evaluation is pinned to its motion (checked inside)
        figures = evaluate_policy(model, config, motion, 1.0, 2, seed=0)
        assert 0.0 <= figures["speed_error_mps"] < 10.0
        assert 0.0 <= figures["heading_error_rad"] <= math.pi
    with pytest.raises(ValueError):
        evaluate_policy(model, config, "run", 1.0, 2, seed=0)


def test_evaluate_weights_runs_every_motion_at_every_scale(model: ActorCritic) -> None:
    config = replace(SHORT, termination=TerminationConfig(episode_seconds=0.2))
    out, pushed = evaluate_weights(
        weights_to_bytes(model, 4), config.to_dict(), (1.0, 0.3), 2, seed=0
    )
    assert [list(by_motion) for by_motion in out] == [["walk"], ["walk"]]
    assert [by_motion["walk"]["mass_scale"] for by_motion in out] == [1.0, 0.3]
    assert out[0]["walk"] == evaluate_policy(model, config, "walk", 1.0, 2, seed=0)
    assert pushed == {}  # no push asked for: no pushed episodes


def test_evaluate_weights_adds_the_pushed_episodes_at_full_mass(model: ActorCritic) -> None:
    config = replace(SHORT, termination=TerminationConfig(episode_seconds=0.6))
    blob, push = weights_to_bytes(model, 4), Push(3000.0, window=(0.1, 0.2))
    out, pushed = evaluate_weights(blob, config.to_dict(), (0.5,), 2, 0, push, push_episodes=3)
    alone = evaluate_policy(model, config, "walk", 1.0, 3, seed=0, push=push)
    assert pushed == {"walk": alone} and alone["episodes"] == 3 and alone["mass_scale"] == 1.0
    assert alone["push_force_n"] == 3000.0 and out[0]["walk"]["mass_scale"] == 0.5
    calm = evaluate_policy(model, config, "walk", 1.0, 3, seed=0)
    assert alone["episode_fraction"] < calm["episode_fraction"]  # it threw Bob


def test_travel_is_measured_over_whole_gait_cycles() -> None:
    config = EnvConfig(motions=("walk",), commands=CommandConfig(enabled=True))
    env = BobVecEnv(config, 2, seed=0)
    env.reset()
    goal_speed, goal_heading = np.array([1.0, 1.5]), np.array([0.0, np.pi / 2])
    travel = _Travel(env, goal_speed, goal_heading)
    tally = _Tally(2)
    dt, cycle = config.control_dt, travel.window[0]
    position = env.sim.qpos[:, :2].copy()
    # env 0 travels at 1.2 m/s toward +x (0.2 m/s too fast, on heading), surging within the
    # stride; env 1 at 1.5 m/s, 10 degrees off its heading, swaying sideways
    angle = np.array([0.0, np.pi / 2 + np.radians(10)])
    speed = np.array([1.2, 1.5])
    for step in range(3 * cycle):
        surge = 1.0 + 0.5 * np.sin(2 * np.pi * step / cycle)  # averages out over a cycle
        before = position.copy()
        position += (speed * surge * dt)[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
        tally.steps += 1
        travel.record(tally, before, position, np.zeros(2, dtype=bool))
    assert (tally.windows == 3).all()
    speed_error = tally.sums["speed"] / tally.windows
    heading_error = tally.sums["heading"] / tally.windows
    np.testing.assert_allclose(speed_error, [0.2, 0.0], atol=0.02)
    np.testing.assert_allclose(np.degrees(heading_error), [0.0, 10.0], atol=0.5)


def test_a_training_distance_limit_tighter_than_the_evaluators_does_not_fail_episodes(
    model: ActorCritic,
) -> None:
    """Success is the evaluator's 0.5 m whatever margin training ended its episodes at."""
    figures = evaluate_policy(model, SHORT, "walk", 1.0, 4, seed=1, causes=True)
    for margin in (0.01, 0.3):
        tight = replace(SHORT, termination=replace(SHORT.termination, max_body_error_m=margin))
        assert evaluate_policy(model, tight, "walk", 1.0, 4, seed=1, causes=True) == figures


def test_evaluation_runs_bobs_real_masses_whatever_training_randomised(
    model: ActorCritic,
) -> None:
    spread = replace(SHORT, perturbations=PerturbationConfig(body_mass_spread=0.3))
    figures = evaluate_policy(model, SHORT, "walk", 1.0, 3, seed=1)
    assert evaluate_policy(model, spread, "walk", 1.0, 3, seed=1) == figures


def test_failures_are_counted_by_their_first_cause(model: ActorCritic) -> None:
    """Every failed episode has one cause; a pelvis limit above Bob makes it the cause of all."""
    figures = evaluate_policy(model, SHORT, "walk", 1.0, 4, seed=1, causes=True)
    failed = round((1.0 - figures["success_rate"]) * 4)
    assert sum(figures["failures"].values()) == failed > 0
    assert set(figures["failures"]) <= set(FALL_CAUSES)
    low = replace(SHORT, termination=replace(SHORT.termination, min_root_height=5.0))
    figures = evaluate_policy(model, low, "walk", 1.0, 4, seed=1, causes=True)
    assert figures["failures"] == {"pelvis_low": 4}
    assert "failures" not in evaluate_policy(model, SHORT, "walk", 1.0, 2, seed=1)
