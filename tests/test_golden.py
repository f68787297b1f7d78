"""Refactors keep behaviour: every recorded case steps to the same numbers (tests/golden.py)."""

import numpy as np
import pytest

from tests.golden import CASES, FILE, run_case, run_learning


@pytest.fixture(scope="module")
def recorded():
    """Return the recorded arrays, by case name and key."""
    with np.load(FILE) as data:
        return {key: data[key] for key in data.files}


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_same_seed_gives_the_recorded_trajectory(name, recorded):
    now = run_case(name)
    kept = {key.split("/", 1)[1]: v for key, v in recorded.items() if key.startswith(name + "/")}
    assert sorted(now) == sorted(kept), "the info keys the environment reports changed"
    for key, value in kept.items():
        np.testing.assert_allclose(now[key], value, rtol=1e-9, atol=1e-9, err_msg=key)


def test_the_cases_see_falls_resets_and_pushes(recorded):
    """The record is worth replaying only if it crosses episode ends and pushes."""
    ended = sum(recorded[f"{n}/terminated"].sum() + recorded[f"{n}/truncated"].sum() for n in CASES)
    assert ended > 0
    assert recorded["commands/obs"].shape[-1] != recorded["paper-walk/obs"].shape[-1]


def test_acting_storing_and_two_ppo_updates_give_the_recorded_numbers(recorded):
    now = run_learning()
    for key, value in now.items():
        np.testing.assert_allclose(
            value, recorded[f"learning/{key}"], rtol=1e-6, atol=1e-7, err_msg=key
        )
