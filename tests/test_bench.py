"""`bobmimic bench` smoke test: figures come out, finite and in a sane range (not timed)."""

import math

import pytest

from services.bench import run_benchmarks


def test_physics_and_env_figures():
    results = run_benchmarks(["physics", "env"], quick=True)
    assert results["physics"]["mj_step_per_s"] > 100
    for n in (1, 8, 32):
        ratio = results["env"][f"env_to_physics_ratio_n{n}"]
        assert math.isfinite(ratio) and 0.0 < ratio <= 1.0  # a share of the wall time
    env = results["env"]  # the batch against the loop it replaced (it raises if they differ)
    for n in (32, 64):
        times = [env[f"env_{arm}_physics_us_n{n}"] for arm in ("batch", "loop")]
        ratio = env[f"env_batch_to_loop_ratio_n{n}"]
        assert all(math.isfinite(t) and t > 0.0 for t in times) and math.isfinite(ratio)


def test_the_batch_figure_is_refused_when_the_environment_steps_otherwise(monkeypatch):
    """The batch-against-loop figure steps the environment's own physics beside the loop and
    raises when they end apart: here an environment that steps one substep too many."""
    import mujoco

    from services.bench.env import bench_batch
    from shared.env.vec_env import BobVecEnv

    simulate = BobVecEnv._simulate

    def one_substep_more(env, targets):
        simulate(env, targets)
        env.batch.step(nstep=1, stage=mujoco.mjtStage.mjSTAGE_VEL)
        env._gather()

    assert bench_batch(4, steps=5, rounds=1)["env_batch_to_loop_ratio_n4"] > 0.0
    monkeypatch.setattr(BobVecEnv, "_simulate", one_substep_more)
    with pytest.raises(RuntimeError, match="went apart"):
        bench_batch(4, steps=5, rounds=1)


def test_the_actor_part_measures_a_fresh_policy_and_the_committed_walk():
    from services.bench.actor import bench_actor

    figures = bench_actor(quick=True, envs=8)
    for prefix in ("", "walking_"):
        assert 0.0 < figures[f"{prefix}actor_to_physics_ratio"] <= 1.0  # a share of the wall
        assert figures[f"{prefix}actor_steps_per_s"] > 0
        assert figures[f"{prefix}actor_waited_s"] == 0.0  # the learner never holds it back
    # the walk's episodes last up to 10 s, the fresh policy's a fraction of one
    assert figures["walking_episodes_per_s"] < figures["episodes_per_s"] / 3


def test_the_product_figure_times_one_layer_on_each_backend():
    from services.bench.learner import bench_products

    figures = bench_products(rows=64, width=32, seconds=0.05)
    assert set(figures) == {"product_gflops_onednn", "product_gflops_aten"}
    assert all(math.isfinite(v) and v > 0.0 for v in figures.values())


def test_unknown_part_is_a_clear_error():
    with pytest.raises(SystemExit, match="unknown part"):
        run_benchmarks(["warp-drive"])


@pytest.mark.parametrize(
    ("parts", "header"),
    [
        (["physics"], "bench: physics ..."),
        (["env"], "bench: env ..."),
        (None, "bench: physics and env ..."),
    ],
)
def test_the_header_names_only_the_parts_asked_for(monkeypatch, capsys, parts, header):
    import services.bench.env

    figures = {"mj_step_per_s": 1.0, "substeps": 4}
    monkeypatch.setattr(services.bench.env, "bench_env", lambda *_args, **_kw: figures)
    monkeypatch.setattr(services.bench.env, "bench_batch", lambda *_args, **_kw: {})
    if parts is None:  # every part: stop after physics and env
        monkeypatch.setattr("services.bench.PARTS", ("physics", "env"))
    run_benchmarks(parts, quick=True)
    assert capsys.readouterr().err.splitlines()[0] == header


def test_the_ceiling_is_two_cores_shared_between_acting_and_learning():
    from services.bench import ceiling

    results = {
        "actor": {"actor_steps_per_s": 9000.0},
        "learner": {"learner_1_thread_samples_per_s": 18000.0},
        "system": {"trained_steps_per_s_2_actors": 9000.0},
    }
    figures = ceiling(results)
    assert figures["ceiling_steps_per_s"] == pytest.approx(12000.0)  # 2 / (1/9000 + 1/18000)
    assert figures["trained_to_ceiling_ratio"] == pytest.approx(0.75)
    assert "ceiling_1_epoch_steps_per_s" not in figures  # not measured: not printed
    results["learner"]["learner_1_thread_1_epoch_samples_per_s"] = 72000.0
    figures = ceiling(results)
    assert figures["ceiling_1_epoch_steps_per_s"] == pytest.approx(16000.0)  # 2 / (1/9k + 1/72k)
    assert figures["trained_to_ceiling_1_epoch_ratio"] == pytest.approx(9000.0 / 16000.0)
    assert "ceiling_run_epochs_steps_per_s" not in figures  # the run's epochs not recorded
    # updates that ran 3 epochs: per sample 1/72k + (3 - 1)/4 (1/18k - 1/72k) = 1/28.8k
    results["system"]["epochs_run_2_actors"] = 3.0
    figures = ceiling(results)
    assert figures["ceiling_run_epochs_steps_per_s"] == pytest.approx(2 / (1 / 9000 + 1 / 28800))


def test_time_to_walk_stops_at_the_first_evaluation_that_walks(tmp_path):
    """The part reads the evaluator's history as it grows: the first entry at or above the
    target decides; without one it says so, with the last entry's figures."""
    import json
    import subprocess
    import sys
    import time

    from services.bench.walk import _follow

    history = tmp_path / "eval_history.jsonl"
    started = time.time()

    def entry(success: float, steps: float) -> str:
        figures = {"walk": {"success_rate": success}}
        return json.dumps(
            {
                "evaluated_version": 1,
                "generated_at": started + 60.0,
                "eval": figures,
                "env_steps": steps,
            }
        )

    history.write_text(entry(0.5, 1e6) + "\n" + entry(1.0, 2e6) + "\n" + entry(1.0, 3e6) + "\n")
    up = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        walked = _follow(history, started, 0.9, 10.0, up)
        assert walked == {
            "reached": 1.0,
            "time_to_walk_min": pytest.approx(1.0),
            "time_to_walk_env_steps": 2e6,
            "time_to_walk_success": 1.0,
        }
        history.write_text(entry(0.5, 1e6) + "\n")
        slow = _follow(history, started, 0.9, 1.0, up)
        assert slow["reached"] == 0.0 and slow["time_to_walk_success"] == 0.5
    finally:
        up.kill()
        up.wait()


def test_a_run_that_walked_is_judged_again_on_more_episodes(tmp_path):
    """The check loads the run directory's newest checkpoint and runs the evaluator's own
    episodes on it: a walking policy passes, the same network untrained fails, a run without
    checkpoints gives no figures."""
    import json
    import shutil
    from pathlib import Path

    import torch

    from services.bench.walk import check
    from shared.rl.checkpoint import save_checkpoint
    from shared.rl.serialize import model_from_metadata
    from shared.rundir import RunDir

    source = Path(__file__).resolve().parents[1] / "policies" / "walk-main"
    walked, untrained = RunDir(tmp_path / "walk"), RunDir(tmp_path / "fresh")
    for run in (walked, untrained):
        run.checkpoints.mkdir(parents=True)
        shutil.copy(source / "learner_config.json", run.root / "learner_config.json")
    assert check(walked) == {}
    stem = "ckpt-000000001956"
    for suffix in (".json", ".safetensors"):
        shutil.copy(source / f"{stem}{suffix}", walked.checkpoints / f"{stem}{suffix}")
    assert check(walked) == {
        "time_to_walk_check_success": 1.0,
        "time_to_walk_check_version": 1956.0,
    }
    fresh = model_from_metadata(json.loads((source / f"{stem}.json").read_text())["model"])
    save_checkpoint(untrained.checkpoints, fresh, torch.optim.Adam(fresh.parameters()), 7, {})
    assert check(untrained) == {
        "time_to_walk_check_success": 0.0,
        "time_to_walk_check_version": 7.0,
    }


def test_the_seed_stack_part_trains_sb3_ppo_on_subprocess_workers():
    """SB3's PPO really trains BobMimic-v0 on SubprocVecEnv workers and reports its rate."""
    from services.bench.sb3 import sb3_steps_per_s

    figures = sb3_steps_per_s(seconds=3.0, envs=2)
    assert figures["envs"] == 2 and 50.0 < figures["sb3_steps_per_s"] < 1e5


def test_the_ingest_part_stores_every_chunk_it_times():
    """The learner's real consume path keeps each encoded chunk (a dropped one stops the part);
    the figure is transitions per second, with the chunk's size beside it."""
    from services.bench.learner import bench_ingest

    figures = bench_ingest(seconds=0.5, steps=8, envs=4)
    assert figures["chunk_steps"] == 32.0 and figures["chunk_bytes"] > 32 * 4 * 100
    assert 1e3 < figures["steps_per_s"] < 1e8


def test_the_device_part_times_each_update_size_and_refuses_a_missing_gpu():
    """The GPU learner's figures come from the same PPO path at each update size (run here on
    the CPU); asked for cuda on a machine without one, the part says why it cannot run."""
    import torch

    from services.bench.learner import bench_update_sizes

    figures = bench_update_sizes("cpu", sizes=(512, 2048), seconds=0.2)
    assert set(figures) == {"cpu_samples_per_s_512", "cpu_samples_per_s_2048"}
    assert all(v > 100.0 for v in figures.values())
    if not torch.cuda.is_available():
        with pytest.raises(SystemExit, match="cuda"):
            bench_update_sizes("cuda", sizes=(512,), seconds=0.1)


def test_the_system_part_collects_the_epochs_each_update_ran():
    """Learner statuses as the bus delivers them: one entry per update count, the newest
    status' samples returned."""
    import queue
    from types import SimpleNamespace

    from services.bench.system import _consumed_after
    from shared.wire.messages import encode

    sink = queue.Queue()
    for updates, epochs, consumed in ((1, 2.0, 8192.0), (1, 2.0, 8192.0), (2, 4.0, 16384.0)):
        body = {"samples_consumed": consumed, "updates": updates, "update": {"epochs_run": epochs}}
        data = encode("metrics", {"generated_at": 0.0, "body": body})
        sink.put(SimpleNamespace(data=data))
    seen = {}
    assert _consumed_after(sink, lambda body: True, epochs=seen) == 16384.0
    assert seen == {1: 2.0, 2: 4.0}


def test_a_candidate_runs_the_main_command_with_its_learner_flags_and_is_paired():
    """The candidate's flags go after the main command's --learner-args; the ratios compare
    its figures with the baseline's, and exist only where both runs walked."""
    from services.bench.walk import MAIN_COMMAND, paired, walk_flags

    assert walk_flags() == MAIN_COMMAND
    assert walk_flags(["--lr", "6e-4"]) == (*MAIN_COMMAND, "--learner-args", "--lr", "6e-4")
    mixed = ["--actor-set", "noise_correlation=0.5", "--lr", "6e-4", "--actor-set=chunk=32"]
    assert walk_flags(mixed) == (
        *MAIN_COMMAND,
        "--actor-set",
        "noise_correlation=0.5",
        "--actor-set=chunk=32",
        "--learner-args",
        "--lr",
        "6e-4",
    )
    evaluator = ["--lr", "6e-4", "--evaluator-set", "episodes=10"]
    assert walk_flags(evaluator) == (
        *MAIN_COMMAND,
        "--evaluator-set",
        "episodes=10",
        "--learner-args",
        "--lr",
        "6e-4",
    )
    curriculum = ["--curriculum", "--curriculum-set", "rules.start_scale=0.5"]
    assert walk_flags(curriculum) == (*MAIN_COMMAND, *curriculum)
    assert walk_flags(["--actor-set", "noise_correlation=0.5"]) == (
        *MAIN_COMMAND,
        "--actor-set",
        "noise_correlation=0.5",
    )

    def run(reached: float, minutes: float, steps: float) -> dict:
        return {
            "reached": reached,
            "time_to_walk_min": minutes,
            "time_to_walk_env_steps": steps,
            "time_to_walk_success": 1.0 if reached else 0.5,
        }

    both = paired(run(1.0, 10.0, 4e6), run(1.0, 5.0, 3e6), 2)
    assert both["candidate_2_to_baseline_min_ratio"] == pytest.approx(0.5)
    assert both["candidate_2_to_baseline_env_steps_ratio"] == pytest.approx(0.75)
    assert both["candidate_2_time_to_walk_min"] == 5.0 and "time_to_walk_min" not in both
    one = paired(run(1.0, 10.0, 4e6), run(0.0, 20.0, 8e6))
    assert one["candidate_1_reached"] == 0.0
    assert not any(key.endswith("_ratio") for key in one)


def test_a_candidate_without_the_time_to_walk_part_is_refused():
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "services.cli", "bench", "physics", "--candidate", "--lr 6e-4"],
        capture_output=True,
        text=True,
    )
    assert done.returncode != 0 and "--candidate is for time-to-walk" in done.stderr


def test_kept_runs_go_to_named_folders_of_a_new_one(tmp_path):
    """Each run of time-to-walk is kept under its own name; a folder that exists is refused
    before anything runs (a run directory there would be resumed, not started fresh)."""
    import subprocess
    import sys

    from services.bench.walk import _kept, time_to_walk

    assert _kept(None, 0) is None
    assert _kept(tmp_path, 0) == tmp_path / "baseline"
    assert _kept(tmp_path, 2) == tmp_path / "candidate-2"
    with pytest.raises(ValueError, match="exists"):
        time_to_walk(keep=tmp_path)
    done = subprocess.run(
        [sys.executable, "-m", "services.cli", "bench", "time-to-walk", "--keep-runs", tmp_path],
        capture_output=True,
        text=True,
    )
    assert done.returncode != 0 and "exists" in done.stderr


def test_the_time_to_walk_options_reach_the_part(monkeypatch, tmp_path):
    """`run_benchmarks` hands the candidates, the limit and the folder to keep to the part
    (its runs themselves take minutes: the part is replaced by one that records its call)."""
    import services.bench.walk as walk
    from services.bench import run_benchmarks

    calls = []

    def recorded(**options):
        calls.append(options)
        return {"reached": 0.0}

    monkeypatch.setattr(walk, "time_to_walk", recorded)
    keep = tmp_path / "runs"
    run_benchmarks(
        ["time-to-walk"], candidates=[["--lr", "6e-4"]], walk_limit_s=60.0, keep_runs=keep
    )
    assert calls == [{"limit_s": 60.0, "candidates": [["--lr", "6e-4"]], "keep": keep}]


def test_the_actor_envs_option_reaches_the_actor_part(monkeypatch):
    """`bench --actor-envs N` runs the actor part's process with N environments (the part
    itself, at 8, is measured above: here it records its call)."""
    import services.bench.actor as actor
    from services.cli import build_parser

    calls = []

    def recorded(**options):
        calls.append(options)
        return {"actor_steps_per_s": 1.0}

    monkeypatch.setattr(actor, "bench_actor", recorded)
    args = build_parser().parse_args(["bench", "actor", "--quick", "--actor-envs", "96"])
    args.handler(args)
    args = build_parser().parse_args(["bench", "actor", "--quick"])
    args.handler(args)
    assert calls == [{"quick": True, "envs": 96}, {"quick": True, "envs": 32}]
    args = build_parser().parse_args(["bench", "actor", "--actor-envs", "0"])
    with pytest.raises(SystemExit, match="at least 1"):
        args.handler(args)
    assert len(calls) == 2


def test_a_time_to_walk_run_is_said_with_where_its_cores_went():
    from services.bench.walk import _said

    run = {
        "reached": 1.0,
        "time_to_walk_min": 5.25,
        "time_to_walk_env_steps": 2.9e6,
        "time_to_walk_cpu_cores_learner": 0.55,
        "time_to_walk_cpu_cores_actor-0": 0.6,
        "time_to_walk_cpu_cores_total": 1.97,
    }
    assert _said(run) == (
        "walked after 5.25 min, 2.90 M env steps; cores: learner 0.55, actor-0 0.60, total 1.97"
    )
    assert _said({**run, "reached": 0.0}).startswith("did not walk in 5.25 min")
