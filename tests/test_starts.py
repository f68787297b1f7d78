"""Failure-weighted random state initialisation and levelled feet (shared/env/starts.py)."""

import dataclasses

import numpy as np
import pytest

from shared.env.config import EnvConfig
from shared.env.starts import BINS, StartSampler
from shared.env.vec_env import BobVecEnv

WRAP_AND_NONE = np.array([True, False])  # motion 0 loops, motion 1 is a `none` clip


def test_starts_are_uniform_until_something_falls_then_follow_the_falls():
    sampler = StartSampler(WRAP_AND_NONE, weighting=0.8)
    a, b = np.random.default_rng(1), np.random.default_rng(1)
    assert sampler.draw(a, 0) == b.uniform(0.0, 1.0)  # no fall yet: the paper's draw
    for _ in range(50):
        sampler.record(0, 0.31, fell=True)  # bin 6 of motion 0 keeps falling
        sampler.record(0, 0.81, fell=False)
    rng = np.random.default_rng(2)
    starts = np.array([sampler.draw(rng, 0) for _ in range(2000)])
    in_bin = ((starts >= 6 / BINS) & (starts < 7 / BINS)).mean()
    assert 0.8 < in_bin < 0.86  # 0.8 weighted into the bin + 0.2 x 1/20 uniform
    other = np.array([sampler.draw(rng, 1) for _ in range(500)])  # never fell; half its clip
    assert other.max() < 0.5 and np.histogram(other, 5, (0, 0.5))[0].min() > 60


def test_a_none_clips_starts_are_binned_over_the_half_they_start_in():
    sampler = StartSampler(WRAP_AND_NONE, weighting=1.0)
    sampler.record(1, 0.49, fell=True)  # near the end of the first half: the last bin
    assert sampler.fall_rate[1, BINS - 1] > 0 and sampler.fall_rate[1, : BINS - 1].sum() == 0


def test_a_bin_that_stops_falling_loses_its_weight():
    sampler = StartSampler(WRAP_AND_NONE, weighting=1.0)
    sampler.record(0, 0.05, fell=True)
    before = sampler.fall_rate[0, 1]
    for _ in range(40):
        sampler.record(0, 0.05, fell=False)
    assert 0 < sampler.fall_rate[0, 1] < 0.2 * before


def test_uniform_starts_learn_nothing():
    sampler = StartSampler(WRAP_AND_NONE, weighting=0.0)
    sampler.record(0, 0.3, fell=True)
    assert sampler.fall_rate.sum() == 0


def test_a_weighting_outside_zero_to_one_is_refused():
    with pytest.raises(ValueError, match="start_weighting"):
        StartSampler(WRAP_AND_NONE, 1.5)


def test_the_environment_starts_its_episodes_where_they_have_been_falling():
    config = dataclasses.replace(EnvConfig(motions=("jump",)), start_weighting=1.0)
    env = BobVecEnv(config, num_envs=8, seed=3)
    env.reset()
    for _ in range(240):  # doing nothing, Bob falls from most starts within 4 s
        env.step(np.zeros((8, env.act_dim)))
    falling = env.starts.fall_rate[0] > 0
    assert 0 < falling.sum() < BINS
    env.reset()  # weighting 1: every start is drawn in a bin that has seen falls
    bins = (env.state.start_time / env.references[0].duration * BINS).astype(int)
    assert falling[bins].all()


def test_levelled_feet_start_on_the_floor_with_the_pelvis_where_the_clip_has_it():
    config = dataclasses.replace(EnvConfig(motions=("jump",)), level_feet=True)
    plain = BobVecEnv(EnvConfig(motions=("jump",)), num_envs=1, seed=3)
    level = BobVecEnv(config, num_envs=1, seed=3)
    for env in (plain, level):
        env.starts.draw = lambda rng, motion: 0.3  # the crouch: toes 5 cm into the floor
        env.reset()
    ref_qpos = level.reference_state()[0][0]
    lifted = plain.sim.qpos[0][2] - ref_qpos[2]
    assert lifted > 0.03  # without levelling all of Bob is lifted onto his toe tips
    assert abs(level.sim.qpos[0][2] - ref_qpos[2]) < 1e-3
    knees = [level.model.joint(n).qposadr[0] for n in ("lKnee", "rKnee")]
    bent = level.sim.qpos[0][knees] - ref_qpos[knees]
    assert np.all(bent > 0.05) and np.all(bent <= 0.3 + 1e-9)
    assert level._sink(level.snapshot(0)) == 0.0
