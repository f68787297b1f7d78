"""`bobmimic evaluate`: offline figures of a committed policy, with and without pushes."""

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from services.cli import main
from services.evaluate import success_interval
from services.evaluator.evaluate import Push

WALK = "policies/walk"


def test_pushes_cover_the_circle_inside_their_window():
    full = np.full(8, 600)
    start, end, force = Push(300.0).schedule(full, 1 / 60, np.random.default_rng(0))
    assert np.allclose(np.hypot(force[:, 0], force[:, 1]), 300.0)
    angles = np.sort(np.mod(np.arctan2(force[:, 1], force[:, 0]), 2 * np.pi))
    assert np.allclose(np.diff(angles), 2 * np.pi / 8)  # evenly spread directions
    assert (start >= 0.2 * 600).all() and (start < 0.6 * 600).all()
    assert (end - start == 12).all()  # 0.2 s at 60 Hz


def test_the_committed_walk_succeeds_and_a_hard_push_topples_it(capsys):
    assert main(["evaluate", WALK, "--episodes", "4", "--json"]) == 0
    calm = json.loads(capsys.readouterr().out)["eval"]["walk"]
    assert calm["success_rate"] == 1.0 and calm["episode_length_s"] == 10.0
    assert main(["evaluate", WALK, "--episodes", "4", "--push", "2000", "--json"]) == 0
    pushed = json.loads(capsys.readouterr().out)["eval"]["walk"]
    assert pushed["push_force_n"] == 2000.0
    assert pushed["success_rate"] < 1.0 and pushed["episode_length_s"] < 10.0


def test_falls_only_counts_the_falls_and_lets_bob_stray(capsys):
    """Under 300 N the pushed walk strays past 0.5 m in some episodes without falling: those
    fail the evaluator's rule and pass DeepMimic's; a 2000 N push still topples him."""
    argv = ["evaluate", "policies/walk-push", "--episodes", "8", "--push", "300", "--seed", "7"]
    assert main([*argv, "--json"]) == 0
    strict = json.loads(capsys.readouterr().out)["eval"]["walk"]
    assert main([*argv, "--falls-only", "--json"]) == 0
    falls = json.loads(capsys.readouterr().out)["eval"]["walk"]
    assert strict["failures"].get("far_from_reference", 0) > 0 and "falls_only" not in strict
    assert falls["falls_only"] and "far_from_reference" not in falls.get("failures", {})
    assert falls["success_rate"] > strict["success_rate"]
    assert falls["episode_length_s"] > strict["episode_length_s"]  # run on past 0.5 m
    assert main(["evaluate", WALK, "--episodes", "4", "--push", "2000", "--falls-only"]) == 0
    out = capsys.readouterr().out
    assert "falls only (no 0.5 m rule)" in out.splitlines()[0]
    assert "  walk     0.00" in out


def test_failed_episodes_say_where_the_push_took_the_pelvis(capsys):
    """Episode i is pushed toward 2 pi i / 4 in the world, and Bob walks along +x: the four
    pushes put his pelvis ahead of, left of, behind and right of the reference's."""
    assert main(["evaluate", WALK, "--episodes", "4", "--push", "2000", "--json"]) == 0
    at = json.loads(capsys.readouterr().out)["eval"]["walk"]["failed_at"]
    ahead, left = np.array(at["ahead_m"]), np.array(at["left_m"])
    assert at["episode"] == [0, 1, 2, 3] and len(ahead) == len(left) == len(at["phase"]) == 4
    assert ahead[0] > 0.3 and left[1] > 0.3 and ahead[2] < -0.3 and left[3] < -0.3
    assert (np.abs([left[0], ahead[1], left[2], ahead[3]]) < 0.3).all()
    assert all(0.0 <= phase < 1.0 for phase in at["phase"])
    # 2000 N for 0.2 s: 5.6 m/s, past 0.5 m within a fraction of a second of the push's start
    assert len(at["after_push_s"]) == 4 and all(0.0 < t < 0.6 for t in at["after_push_s"])
    assert main(["evaluate", WALK, "--episodes", "4", "--push", "2000"]) == 0
    lines = capsys.readouterr().out.splitlines()
    line = next(x for x in lines if "failed with" in x)
    assert line.startswith("walk failed with the pelvis ahead in 1 (median 0.")
    assert ", behind in 1 (median 0." in line and ", beside in 2 (median 0." in line
    assert line.endswith(")") and " s after the push's start (median 0." in line
    assert lines[-1] == "walk pushed episodes that succeeded: none"


def test_every_pushed_episode_is_drawn_where_its_push_came(tmp_path, capsys):
    """Each episode's push: its direction from Bob's heading (episode i of 4 toward 90 i
    degrees in the world, Bob walking along +x), the phase it came at and its outcome; --plot
    draws them and is refused without a push."""
    out = tmp_path / "pushes.png"
    argv = ["evaluate", WALK, "--episodes", "4", "--push", "2000", "--seed", "1", "--seed", "2"]
    assert main([*argv, "--json", "--plot", str(out)]) == 0
    report = json.loads(capsys.readouterr().out)
    for seed in report["reports"]:
        walk = seed["eval"]["walk"]
        pushes = walk["pushes"]
        toward = np.array(pushes["toward_deg"])
        assert (np.abs((toward - [0, 90, 180, 270] + 180) % 360 - 180) < 25).all()
        assert all(0.0 <= p < 1.0 for p in pushes["phase"])
        assert sum(pushes["succeeded"]) == round(walk["success_rate"] * 4)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    assert main(["evaluate", WALK, "--episodes", "2", "--plot", str(out)]) == 2
    assert "add --push" in capsys.readouterr().err


def test_each_pushed_episode_says_how_near_the_rule_it_came(capsys):
    """Every pushed episode's largest mean body distance: past 0.5 m where it failed, within
    it where it succeeded; the totals count the close calls (within 0.1 m) over the seeds, as
    the text says."""
    argv = ["evaluate", "policies/walk-push", "--episodes", "6", "--push", "300"]
    assert main([*argv, "--seed", "3", "--seed", "4", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    succeeded, peaks = [], []
    for seed in report["reports"]:
        pushes = seed["eval"]["walk"]["pushes"]
        succeeded += pushes["succeeded"]
        peaks += pushes["peak_m"]
    succeeded, peaks = np.array(succeeded), np.array(peaks)
    assert (peaks > 0.05).all() and (peaks[~succeeded] > 0.5).all()
    assert (peaks[succeeded] <= 0.5).all() and 0 < succeeded.sum() < len(succeeded)
    near = report["total"]["walk"]["margin"]
    assert near["succeeded"] == succeeded.sum()
    assert near["close_calls"] == int((peaks[succeeded] > 0.4).sum())
    assert near["peak_median_m"] == pytest.approx(np.median(peaks[succeeded]))
    assert main([*argv, "--seed", "3", "--seed", "4"]) == 0
    totals = capsys.readouterr().out.rstrip().split("\n\n")[-1].splitlines()
    assert totals[0].startswith("successes over seeds 3 / 4: ")
    # where the failures of both seeds were, counted together
    counts = re.findall(r"(?:ahead|behind|beside) in (\d+) ", totals[1])
    assert totals[1].startswith("walk failed with the pelvis ")
    assert sum(map(int, counts)) == (~succeeded).sum()
    assert totals[2].startswith(f"walk pushed episodes that succeeded: {succeeded.sum()}, ")
    assert totals[2].endswith(f", {near['close_calls']} within 0.1 m of the 0.5 m rule")


def _side(toward_deg: float) -> int:
    """Return the quarter of the circle a push direction is nearest: 0 ahead, 1 left, 2 behind,
    3 right (an independent reading of `by_push`'s rows)."""
    gaps = [abs((toward_deg - centre + 180.0) % 360.0 - 180.0) for centre in (0, 90, 180, 270)]
    return int(np.argmin(gaps))


def _recount(pushes: dict) -> tuple[np.ndarray, np.ndarray]:
    """Count one seed's pushed episodes and successes by side and half of the clip."""
    runs, wins = np.zeros((4, 2), int), np.zeros((4, 2), int)
    for toward, phase, ok in zip(
        pushes["toward_deg"], pushes["phase"], pushes["succeeded"], strict=True
    ):
        if toward is not None:
            runs[_side(toward), int(phase >= 0.5)] += 1
            wins[_side(toward), int(phase >= 0.5)] += ok
    return runs, wins


def test_pushed_successes_by_direction_and_phase_count_every_pushed_episode(capsys):
    """Each pushed episode counts once, in the row of its push's direction from Bob's heading
    (quarters centred on ahead, left, behind, right) and the column of the clip phase it came
    at; over several seeds the grid is theirs added up; the text prints it."""
    argv = ["evaluate", "policies/walk-push", "--episodes", "6", "--push", "300", "--by-push", "2"]
    assert main([*argv, "--seed", "3", "--json"]) == 0
    walk = json.loads(capsys.readouterr().out)["eval"]["walk"]
    runs, wins = _recount(walk["pushes"])
    grid = walk["by_push"]
    assert grid["sides"] == ["ahead", "left", "behind", "right"] and grid["bins"] == 2
    assert grid["episodes"] == runs.tolist() and grid["successes"] == wins.tolist()
    assert runs.sum() == sum(t is not None for t in walk["pushes"]["toward_deg"])
    assert main([*argv, "--seed", "3", "--seed", "4", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    counts = [_recount(seed["eval"]["walk"]["pushes"]) for seed in report["reports"]]
    runs, wins = sum(c[0] for c in counts), sum(c[1] for c in counts)
    total = report["total"]["walk"]["by_push"]
    assert total["episodes"] == runs.tolist() and total["successes"] == wins.tolist()
    assert 0 < wins.sum() < runs.sum()  # some of both, or the grid says little
    assert main([*argv, "--seed", "3"]) == 0
    lines = capsys.readouterr().out.splitlines()
    title = "walk pushed successes by the push's direction (rows) and clip phase (columns):"
    first = lines.index(title) + 1
    assert lines[first].split() == ["0.00-0.50", "0.50-1.00"]
    sides = [line.split()[0] for line in lines[first + 1 : first + 5]]
    assert sides == ["ahead", "left", "behind", "right"]
    assert main(["evaluate", WALK, "--episodes", "2", "--by-push", "2"]) == 2
    assert "add --push" in capsys.readouterr().err


def test_the_table_names_the_policy_and_its_motion(capsys):
    assert main(["evaluate", WALK, "--episodes", "2", "--motion", "walk"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{WALK} v") and "\n  walk " in out and "success" in out


def test_a_missing_policy_or_motion_is_a_clear_error(tmp_path, capsys):
    assert main(["evaluate", str(tmp_path), "--episodes", "2"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert main(["evaluate", WALK, "--motion", "backflip"]) == 2
    assert "not ['backflip']" in capsys.readouterr().err


def test_a_named_checkpoint_is_the_one_evaluated_and_it_needs_its_config(tmp_path, capsys):
    """A ``ckpt-*.json`` path evaluates that checkpoint, not the folder's newest; without the
    run's learner_config.json beside it, or corrupt, it is a clear error, not a policy run in
    the default environment."""
    folder = tmp_path / "snaps"
    folder.mkdir()
    (ckpt,) = Path(WALK).glob("ckpt-*.json")
    version = int(ckpt.stem.split("-")[1])
    for v in (version, version + 5):  # a newer copy beside it
        doc = {**json.loads(ckpt.read_text()), "version": v}
        (folder / f"ckpt-{v:012d}.json").write_text(json.dumps(doc))
        shutil.copy(ckpt.with_suffix(".safetensors"), folder / f"ckpt-{v:012d}.safetensors")
    older = folder / f"ckpt-{version:012d}.json"
    assert main(["evaluate", str(older), "--episodes", "1"]) == 2
    assert "no learner_config.json" in capsys.readouterr().err
    shutil.copy(Path(WALK) / "learner_config.json", folder)
    assert main(["evaluate", str(folder), "--episodes", "1"]) == 0
    assert capsys.readouterr().out.startswith(f"{folder} v{version + 5}:")  # the newest
    assert main(["evaluate", str(older), "--episodes", "1"]) == 0
    assert capsys.readouterr().out.startswith(f"{older} v{version}:")
    newer = folder / f"ckpt-{version + 5:012d}.json"
    newer.write_text('{"torn')  # a torn newest: the folder falls back to the one before it
    assert main(["evaluate", str(folder), "--episodes", "1"]) == 0
    assert capsys.readouterr().out.startswith(f"{folder} v{version}:")
    older.with_suffix(".safetensors").write_bytes(b"torn")
    assert main(["evaluate", str(older), "--episodes", "1"]) == 2
    assert "no usable checkpoint" in capsys.readouterr().err


def test_successes_by_start_phase_add_up_to_the_success_rate(capsys):
    argv = ["evaluate", WALK, "--episodes", "6", "--push", "2000", "--by-start", "4", "--json"]
    assert main(argv) == 0
    figures = json.loads(capsys.readouterr().out)["eval"]["walk"]
    by_start = figures["by_start_phase"]
    assert by_start["bins"] == 4 and sum(by_start["episodes"]) == 6
    assert sum(by_start["successes"]) == round(figures["success_rate"] * 6) < 6
    assert all(k <= n for k, n in zip(by_start["successes"], by_start["episodes"], strict=True))
    assert main(["evaluate", WALK, "--episodes", "2", "--by-start", "5"]) == 0
    assert "walk successes by start phase: " in capsys.readouterr().out


def test_several_seeds_give_each_seeds_figures_and_the_successes_over_all(capsys):
    argv = ["evaluate", WALK, "--episodes", "3", "--push", "300", "--json"]
    assert main([*argv, "--seed", "4", "--seed", "5"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["seeds"] == [4, 5] and [r["seed"] for r in report["reports"]] == [4, 5]
    assert main([*argv, "--seed", "5"]) == 0  # each seed's figures as that seed alone gives them
    assert report["reports"][1]["eval"] == json.loads(capsys.readouterr().out)["eval"]
    rates = [r["eval"]["walk"]["success_rate"] for r in report["reports"]]
    total = report["total"]["walk"]
    assert total["episodes"] == 6 and total["successes"] == round(3 * sum(rates))
    assert total["success_rate"] == total["successes"] / 6
    assert main([*argv[:-1], "--seed", "4", "--seed", "5"]) == 0
    out = capsys.readouterr().out
    assert out.count("episodes per motion") == 2 and ", seed 5\n" in out
    low, high = success_interval(total["successes"], 6)
    assert total["success_interval"] == [low, high]
    rate = f"{total['success_rate']:.2f}, 95 % interval {low:.2f}-{high:.2f}"
    totals = f"successes over seeds 4 / 5: walk {total['successes']} of 6 ({rate})"
    assert out.rstrip().split("\n\n")[-1].splitlines()[0] == totals  # then where they failed


@pytest.mark.parametrize(
    ("successes", "episodes", "low", "high"),
    [
        (5, 10, 0.2366, 0.7634),
        (0, 10, 0.0, 0.2775),
        (10, 10, 0.7225, 1.0),
        (371, 400, 0.8978, 0.9490),
    ],
)
def test_the_success_interval_is_wilsons(successes, episodes, low, high):
    """Wilson's 95 % score interval: the textbook values at 10 episodes, and at every case the
    two rates p whose score (rate - p) / sqrt(p (1 - p) / n) is +-1.96 (the definition, solved
    here by bisection instead of the closed form), 0 or 1 where the rate is."""
    interval = success_interval(successes, episodes)
    assert interval == pytest.approx([low, high], abs=1e-4)
    rate = successes / episodes

    def score(p: float) -> float:
        return (rate - p) / math.sqrt(p * (1 - p) / episodes)

    def root(lo: float, hi: float, target: float) -> float:  # score falls as p rises
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if score(mid) > target else (lo, mid)
        return 0.5 * (lo + hi)

    eps = 1e-12
    below = root(eps, rate, 1.96) if rate > 0 else 0.0
    above = root(rate, 1 - eps, -1.96) if rate < 1 else 1.0
    assert interval == pytest.approx([below, above], abs=1e-9)


def test_a_seed_range_in_two_processes_gives_the_figures_of_the_seeds_one_by_one(capsys):
    argv = ["evaluate", WALK, "--episodes", "2", "--push", "300", "--json"]
    assert main([*argv, "--seed", "4", "--seed", "5", "--seed", "6", "--seed", "9"]) == 0
    one_by_one = json.loads(capsys.readouterr().out)
    assert main([*argv, "--seed", "4-6", "--seed", "9", "--jobs", "2"]) == 0
    parallel = json.loads(capsys.readouterr().out)
    assert parallel["seeds"] == [4, 5, 6, 9]
    assert parallel == one_by_one


def test_a_backward_range_or_no_jobs_is_a_clear_error(capsys):
    with pytest.raises(SystemExit):
        main(["evaluate", WALK, "--seed", "6-4"])
    assert "FIRST must not exceed LAST" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["evaluate", WALK, "--seed", "four"])
    assert "not a seed or FIRST-LAST range" in capsys.readouterr().err
    assert main(["evaluate", WALK, "--seed", "1-2", "--jobs", "0"]) == 2
    assert "--jobs must be at least 1" in capsys.readouterr().err
