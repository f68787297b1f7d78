"""The actor part: one actor process's steps/s with inference and publishing, against physics.

A real learner answers the actor's config and weights queries over a real Zenoh router on
loopback; the learner never trains (its queue overflows, counted; no back-pressure), so the
actor runs alone and never waits for it (``*_waited_s``: 0).
It runs twice: with a fresh policy (the paper's settings, episodes of a fraction of a second:
a reset and an episode message every few steps, as at the start of training) and with the
committed walk (`policies/walk` under its own settings, 10 s episodes: most of a training run).
"""

from __future__ import annotations

import dataclasses
import tempfile
import threading
import time

from services.bench.env import bench_env
from services.common import ENVS_PER_ACTOR, free_port
from services.flags import from_file
from shared.rundir import RunDir
from shared.wire.bus import ZenohBus, start_router

WALK = "policies/walk"


def bench_actor(quick: bool = False, envs: int = ENVS_PER_ACTOR) -> dict:
    """Measure one actor's steps/s with inference and publishing, against its own physics,
    with a fresh policy and then with the committed walk (figures ``walking_*``).

    The ratio is the share of the actor's wall time spent inside ``mj_step`` (steps counted
    in published chunks; the physics clock runs per step, so a chunk in progress at either
    end of the window makes a small difference either way).
    """
    seconds = 8.0 if quick else 30.0
    fresh = _actor_window(envs, seconds, None)
    walking = _actor_window(envs, seconds, WALK)
    free = bench_env((envs,), seconds=2.0, rounds=1)[f"free_physics_control_steps_per_s_n{envs}"]
    rate = fresh["steps_per_s"]
    return {
        "actor_steps_per_s": rate,
        "physics_control_steps_per_s": fresh["physics_steps_per_s"],
        "actor_to_physics_ratio": fresh["physics_share"],
        "episodes_per_s": fresh["episodes_per_s"],
        "actor_waited_s": fresh["waited_s"],
        "free_physics_control_steps_per_s": free,
        "actor_to_free_physics_ratio": rate / free,
        "walking_actor_steps_per_s": walking["steps_per_s"],
        "walking_actor_to_physics_ratio": walking["physics_share"],
        "walking_episodes_per_s": walking["episodes_per_s"],
        "walking_actor_waited_s": walking["waited_s"],
        "walking_actor_to_free_physics_ratio": walking["steps_per_s"] / free,
        "envs": envs,
    }


def _actor_window(envs: int, seconds: float, policy: str | None) -> dict[str, float]:
    """Run one actor against a learner (fresh, or started from ``policy`` under its own
    settings) for ``seconds`` after a warm-up; return its rates and physics share."""
    # the services register their Prometheus metrics on import: only when this part runs
    from services.actor.service import ActorConfig, ActorService
    from services.learner.service import LearnerConfig, LearnerService

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        start_router([endpoint]),
        ZenohBus(connect=[endpoint]) as lbus,
        ZenohBus(connect=[endpoint]) as abus,
        tempfile.TemporaryDirectory() as tmp,
    ):
        settings = None if policy is None else RunDir(policy).config("learner")
        config = dataclasses.replace(
            from_file(LearnerConfig(), settings),
            run="bench",
            run_dir=tmp,
            resume=False,
            init_from=policy,
            backpressure=False,  # it never trains: a share of its storage would stall the actor
        )
        learner = LearnerService(lbus, config)
        learner.start()  # answers config and weights; its queue overflows (counted)
        actor = ActorService(
            abus, ActorConfig(run="bench", envs=envs, seed=0, curriculum_wait_s=0.1), "bench"
        )
        actor.start()
        stop = threading.Event()
        thread = threading.Thread(target=actor.run, args=(stop,))
        thread.start()
        time.sleep(2.0)  # warm-up
        steps, physics, episodes = actor.env_steps, actor.env.physics_seconds, actor.episodes
        waited = actor.waited_s
        started = time.perf_counter()
        time.sleep(seconds)
        wall = time.perf_counter() - started
        stepped, physics = actor.env_steps - steps, actor.env.physics_seconds - physics
        episodes, waited = actor.episodes - episodes, actor.waited_s - waited
        stop.set()
        thread.join()
    return {
        "steps_per_s": stepped / wall,
        "physics_steps_per_s": stepped / physics,
        "physics_share": physics / wall,
        "episodes_per_s": episodes / wall,
        "waited_s": waited,
    }
