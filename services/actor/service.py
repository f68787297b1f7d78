"""The actor: a stateless process that runs Bob rollouts and publishes trajectory chunks.

On start it fetches the run config, the latest weights and the curriculum state from the bus
(queryables), then loops: act on a batch of environments for ``chunk`` steps with the CPU policy
(the torch model's actor, sampled in numpy: `shared.rl.inference`), publish the chunk with its
behaviour policy version and log-probabilities, publish a summary per finished episode, and
between chunks apply the newest weights and curriculum update. Under the learner's
back-pressure, once it has sent its share of the steps the learner takes per weights version it
waits for newer weights instead of simulating steps that would be dropped. It keeps nothing on
disk: kill it and start another.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time
from dataclasses import dataclass

import numpy as np
import torch
from prometheus_client import Counter, Gauge, Histogram

from services.common import (
    ENVS_PER_ACTOR,
    add_bus_arguments,
    connect,
    instance_id,
    join_run,
    start_service,
)
from services.flags import add_config_flags, add_layer_flags, build_config
from services.supervise import REFUSED
from shared.chunk import TrajectoryChunk
from shared.env.config import EnvConfig
from shared.env.vec_env import BobVecEnv
from shared.rl.chunk import ChunkBuilder
from shared.rl.inference import NumpyPolicy
from shared.rl.model import ActorCritic
from shared.rl.serialize import WeightsError, load_weights, model_from_bytes
from shared.wire import keys
from shared.wire.bus import Bus, drain
from shared.wire.messages import Message, encode, reject, validate, weights_rank
from shared.wire.metrics import REGISTRY, registered

SERVICE = "actor"
_log = logging.getLogger(__name__)


class ActorMetrics:
    """The actor's Prometheus metrics."""

    def __init__(self) -> None:
        r = REGISTRY
        self.env_steps = Counter(
            "bobmimic_actor_env_steps", "Environment steps simulated.", registry=r
        )
        self.episodes = Counter("bobmimic_actor_episodes", "Episodes finished.", registry=r)
        self.traj_bytes = Counter("bobmimic_traj_bytes", "Trajectory bytes published.", registry=r)
        self.steps_per_s = Gauge(
            "bobmimic_actor_steps_per_second", "Env steps/s, last chunk.", registry=r
        )
        self.policy_version = Gauge(
            "bobmimic_actor_policy_version", "Weights version in use.", registry=r
        )
        self.curriculum_version = Gauge(
            "bobmimic_actor_curriculum_version", "Curriculum version applied.", registry=r
        )
        self.broadcast_latency = Histogram(
            "bobmimic_weight_broadcast_latency_seconds",
            "From the learner's publish of a weights version to this actor's first use of it.",
            buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0),
            registry=r,
        )
        self.mass_scale = Gauge("bobmimic_actor_mass_scale", "Mass scale simulated.", registry=r)
        self.waiting = Counter(
            "bobmimic_actor_wait_seconds",
            "Seconds spent waiting for newer weights past this actor's share of a version.",
            registry=r,
        )


@dataclass(frozen=True)
class ActorConfig:
    """What one actor process runs."""

    run: str = ""
    """Run name (key prefix); empty: the one run on the router whose learner is up."""
    envs: int = ENVS_PER_ACTOR
    """Environments per process (one core's worth)."""
    chunk: int = 64
    """Steps per trajectory chunk."""
    seed: int | None = None
    """Environment seed (None: drawn from the OS)."""
    startup_timeout_s: float = 120.0
    """How long to wait for the learner's config and weights before giving up."""
    curriculum_wait_s: float = 5.0
    """How long to wait for a curriculum answer before using the config's mass scale (0: no
    wait, for a run without a curriculum service; updates that come later are applied)."""
    noise_correlation: float | None = None
    """Correlation rho in [0, 1) of the exploration noise from one control step to the next
    (an AR(1) process per environment, restarted with each episode; `shared.rl.inference`):
    0, independent noise at every step (PPO's own); 0.9, noise that lasts about 10 steps
    (0.17 s), as long as a step aside. None: the run's (the learner's ppo.noise_correlation,
    served in the run config). The learner needs nothing: each action's log-probability is the
    policy's own."""
    version_wait_s: float = 10.0
    """Back-pressure (a learner's `backpressure`): past this actor's share of the env steps the
    learner takes per weights version, wait this long at most for newer weights, then go on
    one chunk at a time (a learner that stopped must not stall its actors for good)."""
    alive_seconds: float = 5.0
    """Recount the live actors (who share a version's steps) this often."""


class ActorService:
    """Run one actor on a bus until stopped."""

    def __init__(self, bus: Bus, config: ActorConfig, instance: str | None = None) -> None:
        self.bus, self.config = bus, config
        self.instance = instance_id(instance)
        self.metrics = registered(ActorMetrics)
        self.policy_version = -1
        self.policy_epoch = -1
        self.curriculum_version = -1
        self.env_steps = 0
        self.episodes = 0
        self.steps_per_s = 0.0
        self.waited_s = 0.0
        self.steps_per_version: int | None = None  # all actors' together; None: never wait
        self._steps_on_version = 0  # published under the weights in use
        self._live_actors = 1
        self._alive_at = -float("inf")
        self.env: BobVecEnv | None = None
        self.model: ActorCritic | None = None
        self.policy: NumpyPolicy | None = None  # the model's actor, for sampling
        self._fresh: np.ndarray | None = None  # rows whose episode began at the last step
        self._weights = bus.subscribe(keys.weights(config.run), maxsize=4)
        self._curriculum = bus.subscribe(keys.curriculum(config.run), maxsize=64)

    # ---- start-up: everything an actor needs comes from the bus ---------------------------

    def start(self, stop: threading.Event | None = None) -> None:
        """Fetch config, weights and curriculum; build the environments; announce liveliness."""
        run, timeout = self.config.run, self.config.startup_timeout_s
        config_msg = self._fetch("run_config", keys.config(run), timeout, stop)
        weights_msg = self._fetch("weights", keys.weights(run), timeout, stop)
        env_config = EnvConfig.from_dict(config_msg.payload["env"])
        seed = (
            self.config.seed
            if self.config.seed is not None
            else int.from_bytes(np.random.bytes(4), "little")
        )
        self.env = BobVecEnv(env_config, self.config.envs, seed=seed, diagnostics=False)
        self.model, self.policy_version = model_from_bytes(weights_msg.payload["blob"])
        self.policy_epoch = weights_rank(weights_msg.payload)[0]
        self._follow_training(weights_msg)
        self.steps_per_version = config_msg.payload.get("steps_per_version")
        self.model.eval()
        self.policy = NumpyPolicy(self.model, seed=seed, correlation=self._correlation(config_msg))
        wait = self.config.curriculum_wait_s
        curriculum = self._fetch("curriculum", keys.curriculum(run), wait, stop, required=False)
        if curriculum is not None:
            self._apply_curriculum(curriculum)
        elif wait > 0:
            _log.warning(
                "no curriculum answered within %g s: running at the config's mass scale %.2f "
                "until the curriculum service announces its state (it does every few seconds)",
                self.config.curriculum_wait_s,
                self.env.mass_scale,
            )
        self.metrics.mass_scale.set(self.env.mass_scale)
        self.bus.declare_queryable(keys.status(run, SERVICE, self.instance))
        self.bus.declare_token(keys.alive(run, SERVICE, self.instance))
        self._publish_status()
        _log.info(
            "actor %s ready: %d envs, weights v%d, mass scale %.2f, noise correlation %.2f",
            self.instance,
            self.config.envs,
            self.policy_version,
            self.env.mass_scale,
            self.policy.correlation,
        )

    def _correlation(self, config_msg) -> float:
        """Return the exploration noise correlation: this actor's own if set, else the run's."""
        if self.config.noise_correlation is not None:
            return self.config.noise_correlation
        return float(config_msg.payload.get("noise_correlation", 0.0))

    def _fetch(self, kind: str, key: str, timeout: float, stop, required: bool = True):
        """Query ``key`` until a valid ``kind`` message answers (or time runs out)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not (stop and stop.is_set()):
            answers = [validate(kind, data) for data in self.bus.get(key, timeout=1.0)]
            valid = [m for m in answers if m is not None]
            if valid:
                return max(valid, key=lambda m: _rank(kind, m.payload))
            time.sleep(0.2)
        if required:
            raise TimeoutError(
                f"no valid {kind} answered on {key} within {timeout:.0f} s: "
                "is the learner running and reachable?"
            )
        return None

    # ---- the loop ---------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Collect and publish chunks until ``stop`` is set."""
        torch.set_num_threads(1)
        env, cfg = self.env, self.config
        builder = ChunkBuilder(cfg.chunk, cfg.envs, env.obs_dim, env.act_dim)
        obs = env.reset()
        while not stop.is_set():
            started = time.perf_counter()
            for _ in range(cfg.chunk):
                obs = self._step(builder, obs)
            chunk = builder.build(obs)
            self.steps_per_s = cfg.chunk * cfg.envs / (time.perf_counter() - started)
            self._publish_chunk(chunk)
            self._apply_updates()
            self._hold_back(stop)
            self._publish_status()

    def _step(self, builder: ChunkBuilder, obs: np.ndarray) -> np.ndarray:
        """Act once on every environment and record the transition."""
        action, logp = self.policy.act(obs, fresh=self._fresh)
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        builder.add(obs, action, logp, reward, terminated, truncated, info.get("final_obs"))
        done = terminated | truncated
        self._fresh = done  # those rows' next observations begin new episodes
        for i in np.flatnonzero(done):
            self._publish_episode(info, i, bool(terminated[i]))
        return next_obs

    def _publish_chunk(self, chunk: TrajectoryChunk) -> None:
        """Send a chunk with its behaviour version (BLOCK: trajectories are never dropped)."""
        self.env_steps += chunk.num_transitions
        self._steps_on_version += chunk.num_transitions
        payload = {
            **chunk.as_dict(),
            "actor_id": self.instance,
            "policy_version": self.policy_version,
            "policy_epoch": self.policy_epoch,
        }
        data = encode("traj_chunk", payload)
        self.bus.publish(keys.traj(self.config.run, self.instance), data, block=True)
        self.metrics.env_steps.inc(chunk.num_transitions)
        self.metrics.traj_bytes.inc(len(data))
        self.metrics.steps_per_s.set(self.steps_per_s)

    def _publish_episode(self, info: dict, i: int, terminated: bool) -> None:
        """Send one finished episode's summary (to the curriculum service and the evaluator)."""
        self.episodes += 1
        self.metrics.episodes.inc()
        payload = {
            "actor_id": self.instance,
            "length": int(info["episode_length"][i]),
            "return": float(info["episode_return"][i]),
            "motion": self.env.config.motions[int(info["motion"][i])],
            "mass_scale": self.env.mass_scale,
            "terminated": terminated,
            "policy_version": self.policy_version,
        }
        self.bus.publish(
            keys.episodes(self.config.run, self.instance), encode("episode", payload), block=True
        )

    # ---- updates between chunks -------------------------------------------------------------

    def _apply_updates(self, timeout: float = 0.0) -> None:
        """Apply the newest valid weights (waited for up to ``timeout`` s) and every newer
        curriculum update received."""
        current = (self.policy_epoch, self.policy_version)
        newest = _newest(self._weights, "weights", current, timeout)
        if newest is not None:
            try:
                self.policy_version = load_weights(self.model, newest.payload["blob"])
                self.policy_epoch = weights_rank(newest.payload)[0]
                self.policy.load(self.model)
                self._steps_on_version = 0
                self._follow_training(newest)
                latency = time.time() - newest.payload["published_at"]
                self.metrics.broadcast_latency.observe(max(0.0, latency))
            except WeightsError as error:
                reject("weights", "decode", f"v{newest.payload['version']}: {error}")
        update = _newest(self._curriculum, "curriculum", (0, self.curriculum_version))
        if update is not None:
            self._apply_curriculum(update)
        self.metrics.policy_version.set(self.policy_version)

    def _hold_back(self, stop: threading.Event) -> None:
        """Back-pressure: past this actor's share of the steps the learner takes under the
        weights in use, wait for newer ones (`version_wait_s` at most) instead of simulating
        steps that would reach a full storage and be dropped."""
        share = self._share()
        if share is None or self._steps_on_version < share:
            return
        deadline = time.monotonic() + self.config.version_wait_s
        while self._steps_on_version >= share and not stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                _log.warning(
                    "no weights newer than v%d within %g s: going on, one chunk at a time",
                    self.policy_version,
                    self.config.version_wait_s,
                )
                break
            started = time.monotonic()
            self._apply_updates(timeout=min(left, 0.5))
            waited = time.monotonic() - started  # counted as it goes: the status tells it
            self.waited_s += waited
            self.metrics.waiting.inc(waited)
            self._publish_status()

    def _share(self) -> int | None:
        """Return this actor's share of the steps the learner takes per weights version (the
        run config's steps_per_version over the live actors); None: no limit."""
        if self.steps_per_version is None:
            return None
        now = time.monotonic()
        if now - self._alive_at >= self.config.alive_seconds:
            self._alive_at = now
            alive = self.bus.alive(keys.alive_all(self.config.run, SERVICE))
            self._live_actors = max(1, len(alive))
        return max(1, self.steps_per_version // self._live_actors)

    def _follow_training(self, weights: Message) -> None:
        """Set the episodes' time limit to the learner's env steps (the episode-length
        curriculum), where its weights carry them."""
        if "env_steps" in weights.payload:
            self.env.set_training_steps(weights.payload["env_steps"])

    def _apply_curriculum(self, message: Message) -> None:
        """Set the mass scale of every environment at once."""
        self.env.set_mass_scale(float(message.payload["mass_scale"]))
        self.curriculum_version = int(message.payload["version"])
        self.metrics.curriculum_version.set(self.curriculum_version)
        self.metrics.mass_scale.set(self.env.mass_scale)

    def _publish_status(self) -> None:
        """Keep this actor's status as its queryable's answer (what it runs, how fast)."""
        body = {
            "instance": self.instance,
            "policy_version": self.policy_version,
            "policy_epoch": self.policy_epoch,
            "curriculum_version": self.curriculum_version,
            "mass_scale": self.env.mass_scale,
            "env_steps": self.env_steps,
            "episodes": self.episodes,
            "steps_per_s": self.steps_per_s,
            "waited_s": self.waited_s,
            "envs": self.config.envs,
        }
        data = encode("metrics", {"generated_at": time.time(), "body": body})
        self.bus.set_latest(keys.status(self.config.run, SERVICE, self.instance), data)


def _rank(kind: str, payload: dict) -> tuple[int, int]:
    """Return the order of a weights (epoch, version) or curriculum (0, version) payload."""
    return weights_rank(payload) if kind == "weights" else (0, int(payload.get("version", 0)))


def _newest(
    sink: queue.Queue, kind: str, current: tuple[int, int], timeout: float = 0.0
) -> Message | None:
    """Drain a subscription queue (its first delivery waited for up to ``timeout`` s); return
    its newest valid message ranked above ``current``.

    Weights rank by (learner epoch, version): a restarted learner's weights win over those of
    an older incarnation even when their version is lower (it resumed from an older checkpoint).
    """
    newest = None
    for delivery in drain(sink, timeout):
        message = validate(kind, delivery.data)
        if message is None or _rank(kind, message.payload) <= current:
            continue  # invalid (counted by validate) or already applied (a repeat: fine)
        if newest is None or _rank(kind, message.payload) > _rank(kind, newest.payload):
            newest = message
    return newest


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the actor's options: the bus's (--id too), --config and --set, one per config field."""
    add_bus_arguments(parser, without=("run",))
    add_layer_flags(parser, SERVICE)
    add_config_flags(parser, ActorConfig(), title=SERVICE)


def config_from_args(args: argparse.Namespace) -> ActorConfig:
    """Build the actor's config: defaults, --config FILE, the flags given, --set."""
    return build_config(args, ActorConfig())


def main(args: argparse.Namespace) -> int:
    """Run one actor until SIGINT or SIGTERM."""
    torch.set_num_threads(1)
    stop = start_service(args)
    with connect(args) as bus:
        config = config_from_args(args)
        config = join_run(config, bus, stop, timeout=config.startup_timeout_s)
        if config is None:
            return REFUSED
        actor = ActorService(bus, config, args.id)
        actor.start(stop)
        actor.run(stop)
    return 0
