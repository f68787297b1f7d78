"""The learner: trajectory chunks in, PPO updates, weights out.

It answers the ``config`` and ``weights`` queryables (actors are stateless and fetch both),
consumes chunks from a bounded queue, drops those whose behaviour policy lags too far behind
(counted), trains with ``shared.rl.PPO`` once a batch is full, and broadcasts every new version
with congestion control BLOCK. It checkpoints every N updates and at shutdown, and resumes from
the newest valid checkpoint in the run directory.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import errno
import json
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import torch
from prometheus_client import Counter, Gauge, Histogram

from services.common import (
    RunDirLocked,
    add_bus_arguments,
    connect,
    instance_id,
    lock_run_dir,
    next_epoch,
    start_service,
    write_json_atomic,
)
from services.flags import (
    Flag,
    add_config_flags,
    add_layer_flags,
    from_file,
    given,
    with_settings,
)
from services.learner.guard import (
    BoundedTally,
    ChunkBounds,
    chunk_problem,
    finite_stats,
    weights_finite,
)
from services.statusline import TRANSITION_DROPS
from services.supervise import REFUSED
from shared.chunk import TrajectoryChunk
from shared.configs import replace_fields
from shared.env.config import JOINT_WEIGHTINGS, EnvConfig
from shared.env.mirror import MirrorUnsupported, PolicyMirror
from shared.recipes import RECIPES
from shared.rl import (
    PPO,
    ActorCritic,
    PPOConfig,
    RolloutStorage,
    UpdateLogger,
    load_latest,
    save_checkpoint,
    weights_to_bytes,
)
from shared.rl.checkpoint import list_checkpoints, remove_stale_temporaries
from shared.rl.config import ACTIVATIONS, MATMUL_BACKENDS
from shared.rl.imitate import load_rescues
from shared.rl.warmstart import warm_start
from shared.robot.actuation import MODES
from shared.robot.constants import NUM_DRIVEN
from shared.rundir import RunDir
from shared.wire import keys
from shared.wire.bus import Bus, drain
from shared.wire.messages import WireError, encode, reject, validate
from shared.wire.metrics import REGISTRY, registered, value

SERVICE = "learner"
_log = logging.getLogger(__name__)


class LearnerMetrics:
    """The learner's Prometheus metrics."""

    def __init__(self) -> None:
        r = REGISTRY
        self.samples = Counter(
            "bobmimic_learner_samples_consumed", "Transitions trained on.", registry=r
        )
        self.dropped = Counter(
            "bobmimic_samples_dropped", "Transitions dropped, by cause.", ["cause"], registry=r
        )
        self.updates = Counter("bobmimic_learner_updates", "PPO updates.", registry=r)
        self.version = Gauge(
            "bobmimic_learner_weights_version", "Newest weights version.", registry=r
        )
        self.env_steps = Gauge(
            "bobmimic_learner_env_steps", "Env steps reported by all actors.", registry=r
        )
        self.lag = Histogram(
            "bobmimic_policy_lag",
            "Versions between a chunk's policy and the learner's.",
            buckets=(0, 1, 2, 3, 4, 6, 8, 16),
            registry=r,
        )
        self.episode_length = Gauge(
            "bobmimic_train_episode_length", "Mean recent training episode length.", registry=r
        )
        self.episode_return = Gauge(
            "bobmimic_train_episode_return", "Mean recent training episode return.", registry=r
        )


@dataclass(frozen=True)
class LearnerConfig:
    """Everything the learner service runs with; written resolved into the run directory."""

    run: str = ""
    """Run name (key prefix); empty: the motions' names joined by '-', as `bobmimic up` names
    its runs."""
    run_dir: str | None = None
    """Checkpoints, TensorBoard events and the resolved config go here (None: runs/<run>)."""
    recipe: str = "paper"
    """The named recipe (shared/recipes.py) that env and ppo started from."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The environment every actor and the evaluator run (served as the run config)."""
    ppo: PPOConfig = field(default_factory=lambda: PPOConfig(surrogate="decoupled", device="cpu"))
    """PPO settings; the decoupled surrogate copes best with lagging actors; on the CPU."""
    batch_samples: int = 8192
    """Transitions per PPO update."""
    max_policy_lag: int = 4
    """Chunks whose behaviour policy is more versions behind than this are dropped."""
    queue_chunks: int = 128
    """Bound of the incoming chunk queue; overflow is dropped and counted."""
    max_chunk_bytes: int = 16 << 20
    """Larger chunks are rejected before decoding (64 envs x 64 steps is about 2 MB)."""
    checkpoint_every: int = 10
    """Checkpoint every this many updates (and at shutdown)."""
    keep_every_versions: int = 0
    """Besides the newest three checkpoints, keep the first of every this many versions (a
    long run's history, for `bobmimic evaluate runs/R/checkpoints/ckpt-*.json`); 0: none."""
    status_every_s: float = 2.0
    """Publish the learner status this often."""
    resume: bool = True
    """Resume from the newest checkpoint in run_dir when there is one."""
    threads: int = 1
    """Torch threads for the update."""
    seed: int = 0
    """Seed of the initial weights and the minibatch order."""
    init_from: str | None = None
    """A fresh run starts from this policy's weights (policy folder or run directory), its
    observation a prefix of this run's (e.g. walk seeding walk under commands)."""
    init_from_log_std: float | None = None
    """With init_from: every action's log standard deviation after the copy (None keeps the
    source's): wider to explore where a trained policy fails, narrower to train nearer the
    deterministic actions that evaluation runs."""
    bounds: ChunkBounds = field(default_factory=ChunkBounds)
    """Largest magnitudes accepted in a chunk; chunks beyond them are dropped and counted."""
    queue_bytes: int = 256 << 20
    """Byte bound of the incoming chunk queue (besides queue_chunks)."""
    max_actors: int = 256
    """Most actor ids whose consumed samples are tallied (the stalest are forgotten)."""
    backpressure: bool = True
    """Serve the storage's size (4 batches) in the run config as the env steps that all actors
    together may send under one weights version (`steps_per_version`): each actor waits for
    newer weights past its share (`services.actor.ActorConfig.version_wait_s`) instead of
    simulating steps that arrive while the storage is full and are dropped (`storage_full`),
    which leaves the core to the learner where they share one (the pushed walk's updates:
    1.17 x the samples trained per second, README Benchmarks). Off: actors never wait."""
    demonstrations: tuple[str, ...] = ()
    """Saved rescues (`bobmimic rescue --save FILE.npz`) whose window steps, the searched
    actions that caught a push, the policy is cloned toward under ppo.demo_coef (DAPG); both
    or neither. Empty: PPO alone."""


SAME_PROBLEM = (
    "env.motions",
    "env.commands.enabled",
    "env.action_mode",
    "env.torque_limits",
    "env.velocity_feedforward",
    "env.control_dt",
    "ppo.hidden_sizes",
    "ppo.critic_hidden_sizes",
    "ppo.activation",
)
"""Settings that define what a run's checkpoints learnt: a resume may change the others
(reward weights, learning rate, start options, and so the recipe among those that agree on
these: `strong` then `walk-push`, `dynamic` then `run`), not these."""


class BadDemonstrations(ValueError):
    """The demonstrations cannot be read, or do not fit the policy."""


class RunMismatch(RuntimeError):
    """A run directory's checkpoints were learnt under other settings than the ones given."""


def check_same_problem(saved: Path, config: LearnerConfig) -> None:
    """Raise RunMismatch if the run config saved at ``saved`` differs from ``config`` in any
    SAME_PROBLEM setting (`up --motion walk --recipe strong` after a `--recipe paper` run of
    the same name would otherwise go on training the paper policy with residual actions)."""
    if not saved.is_file():
        return
    before, now = json.loads(saved.read_text()), dataclasses.asdict(config)
    differ = [
        f"{path} {_at(before, path)!r} -> {_at(now, path)!r}"
        for path in SAME_PROBLEM
        if _at(before, path) is not None and _at(before, path) != _at(now, path)
    ]
    if differ:
        raise RunMismatch(
            f"{saved.parent} holds checkpoints of another setup ({'; '.join(differ)}): pass "
            "--run NAME for a new run, or --no-resume to start this one over"
        )


def _at(tree: dict, path: str) -> Any:
    """Return the value at a dotted path of nested dicts (lists as tuples), None if absent."""
    for part in path.split("."):
        if not isinstance(tree, dict) or part not in tree:
            return None
        tree = tree[part]
    return tuple(tree) if isinstance(tree, list) else tree


class LearnerService:
    """The learner's loop around ``shared.rl.PPO``."""

    def __init__(self, bus: Bus, config: LearnerConfig, instance: str | None = None) -> None:
        self.bus, self.config = bus, config
        self.instance = instance_id(instance)
        self.metrics = registered(LearnerMetrics)
        self.run_dir = RunDir.of(config.run, config.run_dir)
        env = config.env
        self.obs_dim = env.obs_dim
        self.act_dim = NUM_DRIVEN
        torch.manual_seed(config.seed)
        self.model = ActorCritic.from_config(
            self.obs_dim, self.act_dim, config.ppo, env.critic_inputs
        )
        self.ppo = PPO(self.model, config.ppo, seed=config.seed)
        self.storage = RolloutStorage(4 * config.batch_samples, self.obs_dim, self.act_dim)
        self.version = 0
        self.epoch = 0
        self.counters = {"samples_consumed": 0.0, "updates": 0.0, "env_steps_base": 0.0}
        self.steps_received = 0
        self.consumed_by_actor = BoundedTally(config.max_actors)
        self.dropped_by_cause = dict.fromkeys(TRANSITION_DROPS, 0)
        self._lock: IO[str] | None = None
        self.episodes: deque[tuple[int, float]] = deque(maxlen=200)
        self.last_stats: dict[str, float] = {}
        self.tb = UpdateLogger(self.run_dir.tb)
        self._traj = bus.subscribe(
            keys.traj_all(config.run), maxsize=config.queue_chunks, max_bytes=config.queue_bytes
        )
        self._episodes = bus.subscribe(keys.episodes_all(config.run), maxsize=4096)
        self._last_status = 0.0

    # ---- start-up ---------------------------------------------------------------------------

    def start(self) -> None:
        """Lock the run directory, resume if asked, then serve the run config and the weights.

        Raise RunDirLocked if another learner holds the run directory, RunMismatch if its
        checkpoints learnt another problem (`check_same_problem`). Each start is a new epoch:
        its weights supersede all that earlier learners published (`weights_rank`).
        """
        self.run_dir.root.mkdir(parents=True, exist_ok=True)
        self._lock = lock_run_dir(self.run_dir.lock(SERVICE))
        self.epoch = next_epoch(self.run_dir.epoch(SERVICE))
        if removed := remove_stale_temporaries(self.run_dir.checkpoints):
            _log.warning("removed %d temporary file(s) of interrupted checkpoint saves", removed)
        if self.config.resume and list_checkpoints(self.run_dir.checkpoints):
            check_same_problem(self.run_dir.config(SERVICE), self.config)
        write_json_atomic(self.run_dir.config(SERVICE), dataclasses.asdict(self.config))
        checkpoint = None
        if self.config.resume:
            checkpoint = load_latest(self.run_dir.checkpoints, self.model, self.ppo.optimizer)
            if checkpoint is not None:
                self.version = checkpoint.version
                self.counters.update(checkpoint.counters)
                _log.info("resumed from %s: version %d", checkpoint.path.name, self.version)
                for was, now in self.ppo.take_configured_rates():
                    _log.info("learning rate %g -> %g (the config's)", was, now)
        if checkpoint is None and self.config.init_from:
            self._warm_start(self.config.init_from)
        if self.config.demonstrations or self.config.ppo.demo_coef > 0.0:
            self._load_demonstrations(self.config.demonstrations)
        if self.config.ppo.mirror_coef > 0.0:  # MirrorUnsupported where the setup has none
            mirror = PolicyMirror(self.config.env)
            self.ppo.set_mirror(mirror)
            _log.info("mirror-symmetry term at weight %g: %s", self.config.ppo.mirror_coef, mirror)
        _log.info("learner epoch %d", self.epoch)
        run = self.config.run
        run_config = {
            "env": self.config.env.to_dict(),
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "run": run,
            "noise_correlation": self.config.ppo.noise_correlation,
        }
        if self.config.backpressure:
            run_config["steps_per_version"] = self.storage.capacity
        self.bus.declare_queryable(keys.config(run))
        self.bus.set_latest(keys.config(run), encode("run_config", run_config))
        self.bus.declare_queryable(keys.weights(run))
        self.bus.declare_queryable(keys.status(run, SERVICE, self.instance))
        self.bus.declare_token(keys.alive(run, SERVICE, self.instance))
        self._publish_weights()
        self._publish_status()

    def _warm_start(self, policy: str) -> None:
        """Seed a fresh run's weights from a trained policy (its observation a prefix of ours)."""
        from shared.policy import load_policy  # a policy folder or run directory

        source, version, _env = load_policy(policy)
        warm_start(self.model, source)
        _log.info("warm start from %s (version %d)", policy, version)
        widened = self.config.init_from_log_std
        if widened is not None:
            with torch.no_grad():
                self.model.log_std.fill_(widened)
            _log.info("policy log std set to %.2f (std %.3f)", widened, np.exp(widened))

    def _load_demonstrations(self, paths: tuple[str, ...]) -> None:
        """Hand the rescues' window steps to PPO's cloning term; raise BadDemonstrations if
        the files cannot be read or their states or actions do not fit this policy, or if
        only one of them and ppo.demo_coef > 0 is given."""
        if not paths or self.config.ppo.demo_coef <= 0.0:
            raise BadDemonstrations(
                "demonstrations and ppo.demo_coef > 0 go together: got "
                f"{len(paths)} file(s), demo_coef {self.config.ppo.demo_coef}"
            )
        try:
            rescues = load_rescues([Path(path) for path in paths])
        except ValueError as err:
            raise BadDemonstrations(str(err)) from None
        obs, actions, window = rescues["obs"], rescues["actions"], rescues["window"]
        fits = obs.ndim == actions.ndim == 2 and window.shape == obs.shape[:1] == actions.shape[:1]
        if not fits or obs.shape[1] < self.model.policy_dim or actions.shape[1] != self.act_dim:
            raise BadDemonstrations(
                f"demonstrations of states {obs.shape}, actions {actions.shape} and window "
                f"flags {window.shape} do not fit this policy ({self.model.policy_dim} inputs, "
                f"{self.act_dim} actions)"
            )
        window = window.astype(bool)
        obs, actions = obs[window], actions[window]
        if len(obs) == 0 or not (np.isfinite(obs).all() and np.isfinite(actions).all()):
            raise BadDemonstrations("the demonstrations hold no window step, or a non-finite one")
        policy_inputs = torch.as_tensor(obs[:, : self.model.policy_dim], dtype=torch.float32)
        self.ppo.set_demonstrations(policy_inputs, torch.as_tensor(actions, dtype=torch.float32))
        _log.info("cloning toward %d demonstrated steps of %d file(s)", len(obs), len(paths))

    # ---- the loop ---------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Consume chunks and train until ``stop`` is set, then checkpoint."""
        torch.set_num_threads(self.config.threads)
        try:
            while not stop.is_set():
                self.poll(timeout=0.2)
        finally:
            self.checkpoint()
            self.close()

    def close(self) -> None:
        """Release the run directory for the next learner (the bus belongs to the caller)."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def poll(self, timeout: float) -> None:
        """Take what arrived (one queue's worth at most), train when a batch is full, report."""
        for delivery in drain(self._traj, timeout):  # bounded: a flood cannot starve updates
            self.consume(delivery.data, delivery.key)
        self._read_episodes()
        if len(self.storage) >= self.config.batch_samples:
            self.update()
        if time.monotonic() - self._last_status > self.config.status_every_s:
            self._publish_status()

    def consume(self, data: bytes, key: str | None = None) -> bool:
        """Validate one chunk and store it, or drop it (counted); return whether it was kept.

        ``key``: the key it arrived on, whose last chunk must be the payload's actor id (the
        router's access control applies to keys, so an id is only as good as its key).
        """
        message = validate(
            "traj_chunk",
            data,
            obs_dim=self.obs_dim,
            act_dim=self.act_dim,
            max_bytes=self.config.max_chunk_bytes,
        )
        if message is None:
            return False
        p = message.payload
        transitions = int(np.prod(p["rewards"].shape))
        problem = chunk_problem(p, self.config.bounds)
        if problem is not None:
            reject("traj_chunk", "range", problem)
            return self._drop("out_of_bounds", transitions)
        self.steps_received += transitions  # counted here, never taken from the payload
        if key is not None and p["actor_id"] != keys.last_chunk(key):
            reject("traj_chunk", "unknown_actor", f"actor {p['actor_id']!r} sent on {key!r}")
            return self._drop("wrong_sender", transitions)
        if p.get("policy_epoch", 0) != self.epoch:
            detail = f"policy epoch {p.get('policy_epoch', 0)}, the learner's is {self.epoch}"
            reject("traj_chunk", "stale", detail)
            return self._drop("old_epoch", transitions)
        lag = self.version - p["policy_version"]
        self.metrics.lag.observe(max(lag, 0))
        if lag > self.config.max_policy_lag or lag < 0:
            reject("traj_chunk", "stale", f"policy lag {lag} beyond {self.config.max_policy_lag}")
            return self._drop("policy_lag", transitions)
        chunk = TrajectoryChunk.from_arrays(p)
        if transitions > self.storage.free:  # more arrived during an update than 4 batches
            return self._drop("storage_full", transitions)
        self.storage.add_chunk(chunk)
        self.consumed_by_actor.add(p["actor_id"], transitions)
        return True

    def _drop(self, cause: str, transitions: int) -> bool:
        """Count a valid chunk's transitions as dropped for cause; return False."""
        self.metrics.dropped.labels(cause).inc(transitions)
        self.dropped_by_cause[cause] += transitions
        return False

    def update(self) -> dict[str, float]:
        """Run one PPO update on the stored chunks and broadcast the new weights."""
        started = time.perf_counter()
        samples = len(self.storage)
        saved = self._snapshot()
        if self.ppo.demonstrations is not None:
            self.ppo.demo_weight = self.config.ppo.demo_weight(self.version)
        stats = self.ppo.learn(self.storage)
        if not weights_finite(self.model):  # never publish or checkpoint non-finite weights
            self._restore(saved)
            self.metrics.dropped.labels("nonfinite_update").inc(samples)
            _log.error("update gave non-finite weights: %d samples discarded, rolled back", samples)
            return {}
        self.version += 1
        self.counters["samples_consumed"] += samples
        self.counters["updates"] += 1
        self.metrics.samples.inc(samples)
        self.metrics.updates.inc()
        stats["update_seconds"] = time.perf_counter() - started
        stats.update(self._episode_means())
        self.last_stats = stats
        self.tb.log(int(self.env_steps()), stats)
        self._publish_weights()
        if self.counters["updates"] % self.config.checkpoint_every == 0:
            self.checkpoint()
        _log.info(
            "update v%d: %d samples, kl %.4f, ev %.2f, episode %.0f steps, %.2f s",
            self.version,
            samples,
            stats.get("approx_kl", 0),
            stats.get("explained_variance", 0),
            stats.get("train_episode_length", 0),
            stats["update_seconds"],
        )
        return stats

    def _snapshot(self) -> tuple[dict, dict]:
        """Return copies of the model's and the optimiser's state, to roll an update back."""
        model = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
        return model, copy.deepcopy(self.ppo.optimizer.state_dict())

    def _restore(self, saved: tuple[dict, dict]) -> None:
        """Put back a snapshot taken by _snapshot."""
        self.model.load_state_dict(saved[0])
        self.ppo.optimizer.load_state_dict(saved[1])

    def checkpoint(self) -> bool:
        """Write a checkpoint of everything needed to resume; return whether one was written.

        Non-finite weights are never saved; a full disk (or any OS error) is logged and the
        learner trains on, keeping the older checkpoints.
        """
        if not weights_finite(self.model):
            _log.error("weights v%d are not finite: no checkpoint written", self.version)
            return False
        counters = {**self.counters, "env_steps_base": self.env_steps()}
        try:
            save_checkpoint(
                self.run_dir.checkpoints,
                self.model,
                self.ppo.optimizer,
                self.version,
                counters,
                keep_every=self.config.keep_every_versions,
            )
        except OSError as err:
            level = "disk full" if err.errno == errno.ENOSPC else "OS error"
            _log.error("checkpoint v%d not written (%s): %s", self.version, level, err)
            return False
        return True

    # ---- figures ----------------------------------------------------------------------------

    def env_steps(self) -> float:
        """Return env steps received from all actors: before the last resume plus since."""
        return self.counters["env_steps_base"] + self.steps_received

    def _read_episodes(self) -> None:
        """Collect training episode summaries for the learning curves."""
        for delivery in drain(self._episodes):
            message = validate("episode", delivery.data)
            if message is not None:
                self.episodes.append((message.payload["length"], message.payload["return"]))

    def _episode_means(self) -> dict[str, float]:
        """Return mean length and return of the recent training episodes."""
        if not self.episodes:
            return {}
        lengths, returns = zip(*self.episodes, strict=True)
        self.metrics.episode_length.set(float(np.mean(lengths)))
        self.metrics.episode_return.set(float(np.mean(returns)))
        return {
            "train_episode_length": float(np.mean(lengths)),
            "train_episode_return": float(np.mean(returns)),
        }

    def dropped(self) -> dict[str, float]:
        """Return dropped transitions (lag) and dropped or rejected chunks, by cause."""
        expr = keys.traj_all(self.config.run)
        return {
            **{cause: float(n) for cause, n in self.dropped_by_cause.items()},
            "queue_overflow_chunks": value("bobmimic_bus_dropped_total", key=expr),
            "invalid_chunks": sum(
                value("bobmimic_messages_rejected_total", kind="traj_chunk", cause=c)
                for c in (
                    "decode",
                    "schema",
                    "kind",
                    "field",
                    "range",
                    "dtype",
                    "shape",
                    "nonfinite",
                    "too_large",
                )
            ),
        }

    def _publish_weights(self) -> None:
        """Broadcast the current weights (BLOCK) and keep them as the queryable's answer."""
        payload = {
            "version": self.version,
            "epoch": self.epoch,
            "blob": weights_to_bytes(self.model, self.version),
            "published_at": time.time(),
            "env_steps": int(self.env_steps()),
        }
        data = encode("weights", payload)
        key = keys.weights(self.config.run)
        self.bus.set_latest(key, data)
        self.bus.publish(key, data, block=True)
        self.metrics.version.set(self.version)

    def _publish_status(self) -> None:
        """Publish the learner's figures for the evaluator and `bobmimic up`'s status line."""
        self._last_status = time.monotonic()
        self.metrics.env_steps.set(self.env_steps())
        body = {
            "instance": self.instance,
            "consumed_by_actor": self.consumed_by_actor.as_dict(),
            "weights_version": self.version,
            "epoch": self.epoch,
            "env_steps": self.env_steps(),
            "samples_consumed": self.counters["samples_consumed"],
            "updates": self.counters["updates"],
            "dropped": self.dropped(),
            "policy_lag": _histogram_mean(self.metrics.lag),
            "stored": len(self.storage),
            "update": finite_stats(self.last_stats),
        }
        try:
            data = encode("metrics", {"generated_at": time.time(), "body": body})
        except WireError as err:  # a figure we did not foresee: skip this status, train on
            _log.error("learner status not published: %s", err)
            return
        key = keys.status(self.config.run, SERVICE, self.instance)
        self.bus.set_latest(key, data)
        self.bus.publish(keys.learner_status(self.config.run), data, block=False)


def _histogram_mean(histogram: Histogram) -> float:
    """Return the mean of a prometheus histogram's observations (0 when empty)."""
    total = count = 0.0
    for metric in histogram.collect():
        for sample in metric.samples:
            if sample.name.endswith("_sum"):
                total = sample.value
            elif sample.name.endswith("_count"):
                count = sample.value
    return total / count if count else 0.0


# The learner's flags are its config's fields (services.flags); these short names, and the
# choices of fields that the configs spell as plain strings, are the only flags written by hand.
FLAGS = {
    "run_dir": Flag(
        parse=lambda text: str(Path(text)), note="With --run and no --run-dir: runs/<run>."
    ),
    "recipe": Flag(
        choices=tuple(sorted(RECIPES)),
        note="Given, its settings go over the defaults or the --config file, and the flags "
        "given go over them: " + "; ".join(f"{n}: {r.summary}" for n, r in RECIPES.items()) + ".",
    ),
    "batch_samples": Flag(("--batch",)),
    "max_policy_lag": Flag(("--max-lag",)),
    "env.motions": Flag(("--motion",), note="Repeat --motion for the skill selector."),
    "env.action_mode": Flag(("--action-mode",), choices=("range", "residual")),
    "env.torque_limits": Flag(("--torque-limits",), choices=MODES),
    "env.reward.joint_weights": Flag(choices=JOINT_WEIGHTINGS),
    "env.balance_motions": Flag(("--balance-motions",)),
    "env.velocity_feedforward": Flag(("--velocity-feedforward",)),
    "env.commands.enabled": Flag(("--commands",)),
    "env.termination.episode_seconds": Flag(("--episode-seconds",)),
    "ppo.gamma": Flag(("--gamma",)),
    "ppo.target_kl": Flag(("--target-kl",)),
    "ppo.kl_mode": Flag(("--kl-mode",)),
    "ppo.epochs": Flag(("--epochs",)),
    "ppo.minibatch_size": Flag(("--minibatch",)),
    "ppo.learning_rate": Flag(("--lr",)),
    "ppo.init_log_std": Flag(("--init-log-std",)),
    "ppo.activation": Flag(choices=ACTIVATIONS),
    "ppo.device": Flag(("--device",), choices=("auto", "cpu", "cuda")),
    "ppo.matmul": Flag(("--matmul",), choices=MATMUL_BACKENDS),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the learner's options: the bus's, --config and --set, and one per config field."""
    add_bus_arguments(parser, without=("run",))
    add_layer_flags(
        parser,
        SERVICE,
        layers="the defaults < --config FILE < --recipe NAME < the flags given < --set "
        "FIELD.PATH=VALUE",
        files=" (a run directory's or a policies/* folder's learner_config.json is one)",
        example="env.reward.end_effector_weight=0.15 or ppo.hidden_sizes=[512,512]",
    )
    add_config_flags(parser, LearnerConfig(), FLAGS, title="learner")


def config_from_args(args: argparse.Namespace) -> LearnerConfig:
    """Build the learner's config: defaults, --config FILE, --recipe, the flags given, --set."""
    config = from_file(LearnerConfig(), args.config)
    flags = given(args)
    recipe = flags.get("recipe", None if args.config else config.recipe)
    if recipe is not None:  # a file holds its recipe's values already: again only when named
        env, ppo = RECIPES[recipe].apply(config.env, config.ppo)
        config = dataclasses.replace(config, env=env, ppo=ppo)
    if "run" in flags and "run_dir" not in flags:  # a run of another name keeps its own files
        flags["run_dir"] = str(RunDir.of(flags["run"]).root)
    config = with_settings(replace_fields(config, flags), args)  # --set wins over every flag
    if not config.run:
        config = dataclasses.replace(config, run="-".join(config.env.motions))
    return config


def main(args: argparse.Namespace) -> int:
    """Run the learner until SIGINT or SIGTERM; checkpoint on the way out."""
    stop = start_service(args)
    with connect(args) as bus:
        learner = LearnerService(bus, config_from_args(args), args.id)
        try:
            learner.start()
        except RunMismatch as err:
            _log.error("not resuming: %s", err)
            return REFUSED
        except RunDirLocked as err:
            _log.error("not starting: %s", err)
            return 3
        except (BadDemonstrations, MirrorUnsupported) as err:
            _log.error("not starting: %s", err)
            return REFUSED
        learner.run(stop)
    return 0
