"""`bobmimic play` on the committed walk policy: the summary's figures are there and sane."""

from pathlib import Path

import pytest

from services.play import play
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
