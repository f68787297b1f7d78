"""`bobmimic rescue`: the replay of a failed pushed episode, the search, and the report."""

import json

import numpy as np
import pytest
import torch

from services.cli import main
from services.evaluator.evaluate import Push, evaluation_config
from services.rescue import (
    Search,
    failed_episodes,
    knot_basis,
    offsets,
    rescue,
    rollout,
    search,
)
from shared.policy import load_policy
from shared.robot.model import joint_table

POLICY = "policies/walk-push"
SEED = 123  # v409 fails episodes 5, 7 and 10 of 20 under 300 N here


@pytest.fixture(scope="module")
def failures():
    model, _, config = load_policy(POLICY)
    figures, plans = failed_episodes(model, config, "walk", Push(300.0), SEED, 20)
    return model, evaluation_config(config), figures, plans


def test_the_knots_interpolate_linearly_and_add_up_to_one():
    basis = knot_basis(60, 6)
    assert basis.shape == (60, 11)
    assert np.allclose(basis.sum(axis=1), 1.0)
    knots = np.arange(11.0)[:, None] * np.ones((1, 2))  # knot k holds k
    assert np.allclose(offsets(basis, knots)[:, 0], np.arange(60) / 6)
    assert knot_basis(1, 6).shape == (1, 1)


def test_the_policy_alone_fails_each_replayed_episode_as_the_evaluator_did(failures):
    """Copy 0 of a replay, with nothing added, fails on the evaluator's own step, and so does
    every copy: the replay is the evaluated episode, whatever the batch's size."""
    model, config, figures, plans = failures
    at = figures["failed_at"]
    assert len(at["episode"]) >= 2
    for e, after in list(zip(at["episode"], at["after_push_s"], strict=True))[:2]:
        plan = plans[e]
        lasted, _ = rollout(model, config, 0, plan, np.zeros((3, 60, model.act_dim)))
        failed_after = (lasted + 1 - plan.push_step) * config.control_dt
        assert np.allclose(failed_after, after), (e, failed_after, after)


def test_a_rescue_found_carries_the_episode_to_its_end_when_replayed(failures):
    model, config, figures, plans = failures
    episode = plans[10]  # pushed from the front-left at phase 0.47; rescued within 16 copies
    assert 10 in figures["failed_at"]["episode"]
    found = search(
        model, config, 0, episode, Search(samples=16, iterations=4), np.random.default_rng(0)
    )
    assert found["rescued"] and found["best_lasted_after_push_s"][-1] > 5.0
    basis = knot_basis(found["window_steps"], found["knot_steps"])
    added = offsets(basis, np.array(found["knots"]))
    lasted, error = rollout(model, config, 0, episode, np.stack([np.zeros_like(added), added]))
    assert lasted[0] < episode.steps and lasted[1] == episode.steps
    assert error[1] < 0.5


def test_refining_keeps_a_smaller_rescue_that_still_carries_the_episode(failures):
    """After the first rescue (the same as without refining: the same draws), three more
    iterations keep the smallest offsets that still rescue; a replay of them carries the
    episode to its end, and the steps saved are the policy's own actions plus them."""
    model, config, _, plans = failures
    episode, plan = plans[10], Search(samples=16, iterations=4)
    first = search(model, config, 0, episode, plan, np.random.default_rng(0))
    refined = search(
        model,
        config,
        0,
        episode,
        Search(samples=16, iterations=4, refine=3),
        np.random.default_rng(0),
    )
    assert first["rescued"] and refined["rescued"]
    assert first["offset_rms"] == first["offset_rms_first"] == refined["offset_rms_first"]
    assert refined["offset_rms"] < 0.8 * first["offset_rms"]
    assert refined["iterations"] == first["iterations"] + 3
    added = kept_offsets(refined)
    assert np.sqrt((added**2).mean()) == pytest.approx(refined["offset_rms"])
    lasted, _ = rollout(model, config, 0, episode, added[None])
    assert lasted[0] == episode.steps
    steps = refined["steps"]  # in the window: the policy's own action plus the kept offsets
    window = steps["window"]
    own = model.act(torch.as_tensor(steps["obs"][window]), deterministic=True)[0].numpy()
    assert np.allclose(steps["actions"][window], own + added, atol=1e-4)
    assert not np.allclose(steps["actions"][window], own + kept_offsets(first), atol=1e-2)


def kept_offsets(found: dict) -> np.ndarray:
    """Return a search's kept offsets at every step of its window."""
    basis = knot_basis(found["window_steps"], found["knot_steps"])
    return offsets(basis, np.array(found["knots"]))


@pytest.mark.parametrize(
    "fields",
    [
        {"samples": 1},
        {"elites": 0},
        {"elites": 32},
        {"iterations": 0},
        {"window_s": 0.0},
        {"refine": -1},
    ],
)
def test_a_search_that_cannot_run_is_refused(fields):
    with pytest.raises(ValueError):
        Search(**fields)


def test_the_command_reports_every_failed_episode_it_searched(capsys):
    argv = ["rescue", POLICY, "--seed", str(SEED), "--only", "5,10", "--samples", "8"]
    assert main([*argv, "--iterations", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [r["episode"] for r in report["rows"]] == [5, 10]
    assert report["searched"] == 2 and report["rescued"] == sum(
        r["rescued"] for r in report["rows"]
    )
    driven = set(joint_table().driven_names)
    for row in report["rows"]:
        assert row["replayed_failed_after_s"] == pytest.approx(row["failed_after_s"])
        assert 0.0 <= row["saved_by_chance"] <= 1.0
        assert len(row["moved_most_rad"]) == 3 and set(row["moved_most_rad"]) <= driven
    assert main(["rescue", POLICY, "--samples", "1"]) == 2
    assert "samples" in capsys.readouterr().err
    assert main(["rescue", "no/such/policy"]) == 2


def test_without_a_push_each_failed_episode_is_searched_from_its_start(capsys):
    """`--push 0`: the run's one failure at seed 1000 (episode 2, 0.3 s after starting at
    phase 0.47, the clip's seam), searched from its start; the replay fails on the
    evaluator's step, and the table says there was no push."""
    argv = ["rescue", "policies/run-stiff", "--motion", "run", "--push", "0", "--seed", "1000"]
    argv += ["--samples", "8", "--iterations", "1"]
    assert main([*argv, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    (row,) = report["rows"]
    assert report["push_n"] == 0 and row["episode"] == 2 and row["toward_deg"] is None
    assert row["failed_after_s"] == pytest.approx(0.3)
    assert row["replayed_failed_after_s"] == pytest.approx(row["failed_after_s"])
    assert 0.4 < row["phase"] < 0.5  # where it started
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "run without a push" in text and "from each episode's start" in text
    assert main([*argv[:6], "--push", "-1"]) == 2
    assert "--push must be a force >= 0" in capsys.readouterr().err


def test_rescues_are_saved_and_learnt_into_a_policy_folder_that_evaluate_reads(tmp_path, capsys):
    saved, learnt = tmp_path / "rescues.npz", tmp_path / "learnt"
    argv = ["rescue", POLICY, "--seed", str(SEED), "--only", "10", "--samples", "16"]
    argv += ["--iterations", "4", "--save", str(saved), "--learn", str(learnt), "--epochs", "2"]
    assert main([*argv, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["rescued"] == 1
    with np.load(saved) as data:
        assert data["obs"].shape[0] == data["actions"].shape[0] == 600  # the whole episode
        assert data["window"].sum() == 60  # 1 s from the push
    assert report["learnt"]["after"]["window_error"] < report["learnt"]["before"]["window_error"]
    model, version, _ = load_policy(learnt)
    assert version == 409
    config = json.loads((learnt / "learner_config.json").read_text())
    assert config["rescue"]["from"] == POLICY and "env" in config
    again = tmp_path / "again"
    argv = ["rescue", POLICY, "--rescues", str(saved), "--learn", str(again), "--epochs", "1"]
    assert main(argv) == 0 and (again / "learner_config.json").is_file()
    capsys.readouterr()
    assert main(["rescue", POLICY, "--rescues", str(saved)]) == 2  # nowhere to learn into
    (tmp_path / "torn.npz").write_bytes(b"PK\x03\x04 torn")
    argv = ["rescue", POLICY, "--rescues", str(tmp_path / "torn.npz"), "--learn", str(again)]
    assert main(argv) == 2
    assert "cannot read the rescues" in capsys.readouterr().err


class Stopped(Exception):
    """A search stopped from outside (a kill, a Ctrl-C) in the middle of a seed."""


def test_a_search_stopped_midway_keeps_every_finished_seeds_rescues(tmp_path):
    """The rescues are written after each seed, whole and renamed: stopped in the middle of
    the second seed, the file holds the first seed's."""
    saved, calls = tmp_path / "kept", []

    def progress(what: str) -> None:
        calls.append(what)
        if len(calls) == 2:  # the second seed's first search: stop here
            raise Stopped

    plan = Search(samples=16, iterations=4)
    with pytest.raises(Stopped):
        rescue(POLICY, None, 300.0, [SEED, SEED], 20, [10], plan, progress, save=saved)
    with np.load(tmp_path / "kept.npz") as data:  # numpy's suffix, as np.savez would add it
        assert data["obs"].shape[0] == 600 and data["window"].sum() == 60  # episode 10's
        assert set(data["episode"]) == {0}
    assert list(tmp_path.iterdir()) == [tmp_path / "kept.npz"]  # no temporary file left
