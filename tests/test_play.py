"""`bobmimic play` on the committed walk policy: the summary's figures are there and sane."""

from pathlib import Path

import pytest

from services.play import PlayPush, play, run_episode, start_env
from shared.env.config import EnvConfig, PerturbationConfig, TerminationConfig
from shared.policy import PolicyError

POLICY = Path(__file__).resolve().parents[1] / "policies" / "walk"


def test_play_reports_return_saturation_and_target_steps():
    summary = play(POLICY, "walk", seconds=0.5, out=None)
    assert summary["motion"] == "walk" and summary["steps"] == 30 and not summary["fell"]
    assert summary["return"] > 10.0  # the committed policy imitates: about 0.6 per step
    assert len(summary["saturated"]) == 5
    assert all(0.0 <= share <= 1.0 for share in summary["saturated"].values())
    assert all(0.0 <= step < 1.0 for step in summary["target_step_rad"].values())


def test_play_refuses_a_motion_the_policy_was_not_trained_on():
    with pytest.raises(PolicyError, match="trained on"):
        play(POLICY, "backflip", seconds=0.5, out=None)


def test_a_played_push_moves_bob_and_is_written_on_its_frames():
    """The push acts for its 0.2 s from its start and pushes Bob toward his left at 90 deg."""
    from services.play import frame_lines, load_actor

    act, version, config = load_actor(POLICY)
    calm = run_episode(act, version, config, "walk", 1.0)
    push = PlayPush(400.0, at_s=0.25, toward_deg=90.0)
    pushed = run_episode(act, version, config, "walk", 1.0, push=push)
    assert pushed.pushed.index(True) == 15 and sum(pushed.pushed) == 12
    assert calm.poses[15].tolist() == pushed.poses[15].tolist()  # the same until the push
    pelvis = calm.poses[15][3:7]  # the walk heads along +x (small z in the quaternion): left +y
    assert abs(pelvis[3]) < 0.3
    assert pushed.poses[-1][1] - calm.poses[-1][1] > 0.1
    assert pushed.summary["push"]["newtons"] == 400.0
    assert any(line.startswith("PUSH 400 N") for line in frame_lines(pushed, 20, 1 / 60))
    assert not any(line.startswith("PUSH") for line in frame_lines(pushed, 40, 1 / 60))
    with pytest.raises(PolicyError, match="newtons"):
        PlayPush(float("nan"))
    with pytest.raises(PolicyError, match="toward_deg"):
        PlayPush(300.0, toward_deg=float("inf"))


def test_play_runs_bob_as_the_evaluator_does():
    """Training's random pushes, noise, weighted starts and margin are off in play."""
    trained = EnvConfig(
        perturbations=PerturbationConfig(push_force=500.0, observation_noise=0.1),
        start_weighting=0.8,
        termination=TerminationConfig(max_body_error_m=0.3),
    )
    env, _ = start_env(trained, "walk")
    assert env.config.perturbations == PerturbationConfig() and env.config.start_weighting == 0
    assert env.config.termination.max_body_error_m == 0.5
