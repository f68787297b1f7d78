"""The actor part: one actor process's steps/s with inference and publishing, against physics.

A real learner answers the actor's config and weights queries over a real Zenoh router on
loopback; the learner never trains (its queue overflows, counted), so the actor runs alone.
"""

from __future__ import annotations

import tempfile
import threading
import time

from services.bench.env import bench_env
from services.common import ENVS_PER_ACTOR, free_port
from shared.wire.bus import ZenohBus, start_router


def bench_actor(quick: bool = False, envs: int = ENVS_PER_ACTOR) -> dict:
    """Measure one actor's steps/s with inference and publishing, against its own physics.

    The ratio is the share of the actor's wall time spent inside ``mj_step`` (steps counted
    in published chunks; the physics clock runs per step, so a chunk in progress at either
    end of the window makes a small difference either way).
    """
    # the services register their Prometheus metrics on import: only when this part runs
    from services.actor.service import ActorConfig, ActorService
    from services.learner.service import LearnerConfig, LearnerService

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    seconds = 8.0 if quick else 30.0
    with (
        start_router([endpoint]),
        ZenohBus(connect=[endpoint]) as lbus,
        ZenohBus(connect=[endpoint]) as abus,
        tempfile.TemporaryDirectory() as tmp,
    ):
        learner = LearnerService(lbus, LearnerConfig(run="bench", run_dir=tmp, resume=False))
        learner.start()  # answers config and weights; its queue overflows (counted)
        actor = ActorService(
            abus, ActorConfig(run="bench", envs=envs, seed=0, curriculum_wait_s=0.1), "bench"
        )
        actor.start()
        stop = threading.Event()
        thread = threading.Thread(target=actor.run, args=(stop,))
        thread.start()
        time.sleep(2.0)  # warm-up
        steps, physics = actor.env_steps, actor.env.physics_seconds
        started = time.perf_counter()
        time.sleep(seconds)
        wall = time.perf_counter() - started
        stepped, physics = actor.env_steps - steps, actor.env.physics_seconds - physics
        stop.set()
        thread.join()
    free = bench_env((envs,), seconds=2.0, rounds=1)[f"free_physics_control_steps_per_s_n{envs}"]
    rate = stepped / wall
    return {
        "actor_steps_per_s": rate,
        "physics_control_steps_per_s": stepped / physics,
        "actor_to_physics_ratio": physics / wall,
        "free_physics_control_steps_per_s": free,
        "actor_to_free_physics_ratio": rate / free,
        "envs": envs,
    }
