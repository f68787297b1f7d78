"""Refactors keep behaviour: every recorded case steps to the same numbers (tests/golden.py)."""

import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from shared.env.vec_env import BobVecEnv
from tests.golden import (
    CASES,
    FILE,
    NUM_ENVS,
    NUMPY_BASELINE,
    STEPS,
    case_config,
    run_learning,
)


@pytest.fixture(scope="module")
def recorded():
    """Return the recorded arrays, by case name and key."""
    with np.load(FILE) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="module")
def replayed(tmp_path_factory) -> dict[str, dict[str, np.ndarray]]:
    """Return every environment case stepped now, by case and key, in a process with numpy's
    code paths as the record's (NUMPY_BASELINE, tests/golden.py)."""
    out = tmp_path_factory.mktemp("golden") / "now.npz"
    code = (
        "import sys, numpy; from tests.golden import case_arrays; "
        "numpy.savez(sys.argv[1], **case_arrays())"
    )
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, **NUMPY_BASELINE}
    subprocess.run([sys.executable, "-c", code, str(out)], check=True, cwd=root, env=env)
    cases: dict[str, dict[str, np.ndarray]] = {name: {} for name in CASES}
    with np.load(out) as data:
        for key in data.files:
            name, field = key.split("/", 1)
            cases[name][field] = data[key]
    return cases


CONSTRAINTS = Path(__file__).parent.parent / "constraints.txt"
NUMERIC = ("mujoco", "numpy")
"""The packages whose versions move Bob's floats: a failure names them beside the record's
(torch is pinned in setup.sh itself)."""


def pinned_versions() -> dict[str, str]:
    """Return constraints.txt's pins (the versions the record was made with), by package."""
    pins = {}
    for line in CONSTRAINTS.read_text().splitlines():
        name, sep, version = line.partition("==")
        if sep and not line.startswith("#"):
            pins[name.strip().lower().replace("_", "-")] = version.strip()
    return pins


def versions_note() -> str:
    """Say which numeric packages differ from the record's pins (a drift, not a refactor)."""
    pins = pinned_versions()
    moved = [
        f"{p} {metadata.version(p)} (record: {pins[p]})"
        for p in NUMERIC
        if p in pins and metadata.version(p) != pins[p]
    ]
    return "; installed, against constraints.txt: " + ", ".join(moved) if moved else ""


def test_the_record_names_the_versions_it_was_made_with():
    """setup.sh installs under constraints.txt, which pins the packages that move floats."""
    pins = pinned_versions()
    assert {"mujoco", "numpy"} <= pins.keys()
    setup = (CONSTRAINTS.parent / "setup.sh").read_text()
    assert "-c constraints.txt" in setup and "torch==" in setup


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_same_seed_gives_the_recorded_trajectory(name, recorded, replayed):
    now = replayed[name]
    kept = {key.split("/", 1)[1]: v for key, v in recorded.items() if key.startswith(name + "/")}
    assert sorted(now) == sorted(kept), "the info keys the environment reports changed"
    note = versions_note()
    for key, value in kept.items():
        np.testing.assert_allclose(now[key], value, rtol=1e-9, atol=1e-9, err_msg=key + note)


def test_the_cases_see_falls_resets_pushes_and_their_optional_parts(recorded):
    """The record is worth replaying only if it crosses what a refactor could break."""
    ended = {n: recorded[f"{n}/terminated"].sum() + recorded[f"{n}/truncated"].sum() for n in CASES}
    assert ended["paper-walk"] > 0 and ended["skills"] > 0  # falls, and resets after them
    assert recorded["commands/obs"].shape[-1] != recorded["paper-walk/obs"].shape[-1]
    assert "info.reward_goal" in {k.split("/", 1)[1] for k in recorded if k.startswith("commands/")}
    assert "perturbed/info.reward_end_effector" in recorded
    env = BobVecEnv(case_config("perturbed"), num_envs=NUM_ENVS, seed=11)
    env.reset()
    pushed = 0
    for _ in range(STEPS):
        env.step(np.zeros((NUM_ENVS, env.act_dim)))
        pushed += int((env.state.push_left > 0).sum())
    assert pushed > 0


def test_acting_storing_and_two_ppo_updates_give_the_recorded_numbers(recorded):
    now = run_learning()
    kept = {key.split("/", 1)[1]: v for key, v in recorded.items() if key.startswith("learning/")}
    assert {"parameters", "normalizer", "stats.loss"} <= kept.keys()
    # every recorded statistic still reported (one reported since is no change of behaviour)
    assert kept.keys() <= now.keys(), "an update statistic the record holds is gone"
    for key, value in kept.items():
        np.testing.assert_allclose(
            now[key], value, rtol=1e-6, atol=1e-7, err_msg=key + versions_note()
        )
