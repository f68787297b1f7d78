"""Mass curriculum rules: the paper's schedule, the percentile rule, units, monotonicity."""

from __future__ import annotations

import numpy as np
import pytest

from services.curriculum.rules import (
    Curriculum,
    CurriculumConfig,
    CurriculumState,
    stage_scales,
    threshold_steps,
)

PAPER = CurriculumConfig(rule="longest")


def test_paper_schedule() -> None:
    assert stage_scales(PAPER) == (0.01, 0.26, 0.51, 0.76, 1.0)
    assert threshold_steps(PAPER) == (40, 50, 60, 70)


def test_longest_episode_rule_walks_the_paper_schedule() -> None:
    cur = Curriculum(PAPER)
    assert cur.state == CurriculumState(version=1, stage=0, mass_scale=0.01)
    assert cur.observe(39, 0.01) is None
    update = cur.observe(40, 0.01)
    assert update == CurriculumState(version=2, stage=1, mass_scale=0.26)
    assert cur.observe(49, 0.26) is None
    scales = [
        cur.observe(length, scale).mass_scale
        for length, scale in [(50, 0.26), (60, 0.51), (75, 0.76)]
    ]
    assert scales == [0.51, 0.76, 1.0]
    assert cur.state.version == 5 and cur.threshold is None
    assert cur.observe(1000, 1.0) is None


def test_episodes_at_an_older_scale_are_ignored() -> None:
    cur = Curriculum(PAPER)
    cur.observe(40, 0.01)
    assert cur.observe(100, 0.01) is None
    assert cur.state.stage == 1 and cur.state.best_length == 0


def test_one_lucky_episode_does_not_set_the_stage() -> None:
    cur = Curriculum(CurriculumConfig(rule="percentile", percentile=90, window=200))
    for _ in range(199):
        assert cur.observe(10, 0.01) is None
    assert cur.observe(500, 0.01) is None
    assert cur.state.best_length == 500 and cur.state.stage == 0
    assert Curriculum(PAPER).observe(500, 0.01) is not None  # the paper's rule would rise


def test_percentile_rule_rises_when_most_episodes_reach_it() -> None:
    cur = Curriculum(CurriculumConfig(rule="percentile", percentile=90, window=50, min_episodes=10))
    lengths = [10] * 40 + [45] * 10  # p90 of the last 50 reaches 40 only with the last few
    updates = [cur.observe(length, 0.01) for length in lengths]
    risen = [i for i, u in enumerate(updates) if u is not None]
    assert len(risen) == 1 and risen[0] >= 44
    assert cur.state.mass_scale == 0.26


def test_percentile_rule_waits_for_min_episodes() -> None:
    cur = Curriculum(CurriculumConfig(rule="percentile", min_episodes=5))
    assert [cur.observe(100, 0.01) for _ in range(4)] == [None] * 4
    assert cur.observe(100, 0.01) is not None


def test_seconds_are_converted_with_control_dt() -> None:
    seconds = CurriculumConfig(
        unit="seconds", first_threshold=1.2, threshold_step=0.3, control_dt=0.03
    )
    assert threshold_steps(seconds) == threshold_steps(PAPER) == (40, 50, 60, 70)
    assert threshold_steps(
        CurriculumConfig(unit="seconds", first_threshold=1.0, threshold_step=0.5, control_dt=0.02)
    ) == (
        50,
        75,
        100,
        125,
    )


def test_other_schedules_end_exactly_at_one() -> None:
    assert stage_scales(CurriculumConfig(start_scale=0.25)) == (0.25, 0.5, 0.75, 1.0)
    assert stage_scales(CurriculumConfig(start_scale=1.0)) == (1.0,)
    assert threshold_steps(CurriculumConfig(start_scale=1.0)) == ()


def test_never_lowers_under_random_episodes() -> None:
    rng = np.random.default_rng(1)
    cur = Curriculum(CurriculumConfig(min_episodes=3, window=10))
    scales = [cur.state.mass_scale]
    for _ in range(3000):
        scale = rng.choice(stage_scales(cur.config))
        cur.observe(int(rng.integers(0, 90)), float(scale))
        scales.append(cur.state.mass_scale)
    assert scales == sorted(scales) and scales[-1] == 1.0


def test_resume_keeps_state_and_never_lowers() -> None:
    saved = CurriculumState(version=3, stage=2, mass_scale=0.51, best_length=55)
    assert Curriculum(PAPER, saved).state == saved
    shifted = Curriculum(CurriculumConfig(start_scale=0.1), saved).state  # 0.1, 0.35, 0.6, ...
    assert shifted.mass_scale == 0.6 and shifted.version == 4
    beyond = Curriculum(PAPER, CurriculumState(version=9, stage=12, mass_scale=1.0)).state
    assert beyond.stage == 4 and beyond.mass_scale == 1.0


def test_state_round_trips_and_rejects_garbage() -> None:
    state = CurriculumState(version=2, stage=1, mass_scale=0.26, best_length=12)
    assert CurriculumState.from_dict(state.to_dict()) == state
    for bad in ({}, {"version": 1, "stage": 0, "mass_scale": 2.0, "best_length": 0}):
        with pytest.raises(ValueError):
            CurriculumState.from_dict(bad)


def test_invalid_config_is_refused() -> None:
    with pytest.raises(ValueError):
        CurriculumConfig(start_scale=0.0)
    with pytest.raises(ValueError):
        CurriculumConfig(rule="median")  # type: ignore[arg-type]
