"""The distributed system for real: Zenoh on loopback, every service its own process."""

import json
import os
import re
import subprocess
import sys

import pytest

from shared.rundir import RunDir
from tests.cluster import (
    FAST_ACTOR,
    FAST_CURRICULUM,
    FAST_EVALUATOR,
    FAST_LEARNER,
    Cluster,
)
from tests.support import up_ports, wait_for

pytestmark = pytest.mark.slow


@pytest.fixture()
def cluster(tmp_path):
    c = Cluster(tmp_path / "run")
    yield c
    c.close()


def test_training_runs_and_survives_kills(cluster):
    cluster.start("learner", "learner", *FAST_LEARNER)
    cluster.start("curriculum", "curriculum", *FAST_CURRICULUM)
    cluster.start("actor-0", "actor", *FAST_ACTOR)
    cluster.start("actor-1", "actor", *FAST_ACTOR)

    # The weights version rises and both actors' chunks are consumed.
    wait_for(lambda: cluster.version() >= 3, 150, "three PPO updates")
    consumed = cluster.learner()["consumed_by_actor"]
    assert consumed.get("actor-0", 0) > 0 and consumed.get("actor-1", 0) > 0, consumed
    wait_for(lambda: len(cluster.live("actor")) == 2, 20, "two live actors")

    # A curriculum change reaches every actor: ask each which version it runs.
    state = wait_for(
        lambda: (s := cluster.curriculum()) and s["stage"] >= 1 and s,
        120,
        "a curriculum stage change",
    )

    def actors_applied():
        statuses = cluster.status("actor")
        versions = {a: s["curriculum_version"] for a, s in statuses.items()}
        return len(versions) == 2 and min(versions.values()) >= state["version"] and versions

    wait_for(actors_applied, 30, "every actor to apply the curriculum update")

    # A late-joining actor has config, weights and curriculum before its first step.
    cluster.start("actor-2", "actor", *FAST_ACTOR)
    late = wait_for(lambda: cluster.status("actor").get("actor-2"), 60, "the late actor")
    assert late["policy_version"] >= 0
    assert late["curriculum_version"] >= state["version"]
    assert late["mass_scale"] == pytest.approx(cluster.curriculum()["mass_scale"])

    # kill -9 an actor: the live count drops and training goes on.
    cluster.kill("actor-0")
    wait_for(lambda: len(cluster.live("actor")) == 2, 30, "the live count to drop to 2")
    before = cluster.version()
    wait_for(lambda: cluster.version() > before + 1, 90, "training to go on after the kill")

    # kill -9 the learner: a restart resumes and the version continues.
    checkpointed = cluster.version()
    cluster.kill("learner")
    cluster.start("learner-2", "learner", *FAST_LEARNER)
    resumed = wait_for(
        lambda: cluster.version() if cluster.version() >= 0 else None, 90, "the restarted learner"
    )
    assert resumed >= checkpointed - 1  # checkpoints every update; at most the last one lost
    assert "resumed from" in cluster.log("learner-2")
    wait_for(lambda: cluster.version() > resumed, 90, "updates after the restart")

    # kill -9 the curriculum service: the stage is kept.
    stage = cluster.curriculum()["stage"]
    cluster.kill("curriculum")
    cluster.start("curriculum-2", "curriculum", *FAST_CURRICULUM)
    kept = wait_for(lambda: cluster.curriculum(), 60, "the restarted curriculum service")
    assert kept["stage"] >= stage


def test_evaluator_answers_bobmimic_metrics(cluster):
    cluster.start("learner", "learner", *FAST_LEARNER)
    cluster.start("curriculum", "curriculum", *FAST_CURRICULUM)
    cluster.start("actor-0", "actor", *FAST_ACTOR)
    cluster.start("evaluator", "evaluator", *FAST_EVALUATOR)

    def metrics():
        result = subprocess.run(
            [
                sys.executable,
                "-m",
                "services.cli",
                "metrics",
                "--connect",
                cluster.endpoint,
                "--run",
                cluster.run,
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        if result.returncode != 0:
            return None
        document = json.loads(result.stdout)
        return document if document.get("eval") else None

    document = wait_for(metrics, 240, "an evaluation to be served", interval=3)
    for key in (
        "weights_version",
        "env_steps",
        "samples_consumed",
        "live_actors",
        "mass_scale",
        "curriculum_stage",
        "dropped",
        "eval",
    ):
        assert key in document, key
    walk = document["eval"]["walk"]
    for key in ("success_rate", "episode_fraction", "body_pos_error_mm", "return"):
        assert key in walk, key
    assert document["live_actors"] == 1
    assert document["env_steps"] > 0


def test_bobmimic_up_runs_everything_and_stops_cleanly(tmp_path):
    router, metrics = up_ports(4)  # learner, curriculum, evaluator, one actor

    run_dir = tmp_path / "up"
    argv = [
        sys.executable,
        "-m",
        "services.cli",
        "up",
        "--actors",
        "1",
        "--envs",
        "4",
        "--run",
        "uptest",
        "--run-dir",
        str(run_dir),
        "--port",
        str(router),
        "--metrics-port",
        str(metrics),
        "--duration",
        "60",
        "--learner-args",
        *FAST_LEARNER,
    ]
    result = subprocess.run(argv, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "stopping" in result.stderr
    for service in ("learner", "curriculum", "evaluator", "actor-0"):
        assert RunDir(run_dir).log(service).stat().st_size > 0, service
    # where the cores went: each service's share, the actor's well above nothing (it stepped
    # its environments most of the minute), and no more in all than the machine has
    (line,) = [x for x in result.stderr.splitlines() if "CPU over the run's " in x]
    cores = {
        name: float(value)
        for name, value in re.findall(r"(learner|curriculum|evaluator|actor-0) (\d+\.\d+)", line)
    }
    assert set(cores) == {"learner", "curriculum", "evaluator", "actor-0"}
    assert cores["actor-0"] > 0.1
    total = float(re.search(r"; (\d+\.\d+) in all of the machine's", line).group(1))
    # each figure rounded to 0.01: the four services' sum may pass the rounded total by 0.02
    assert sum(cores.values()) <= total + 0.02 and total <= os.cpu_count() + 0.1
    assert list(RunDir(run_dir).checkpoints.glob("ckpt-*.json")), "no checkpoint left behind"
    assert RunDir(run_dir).curriculum_state.exists()
