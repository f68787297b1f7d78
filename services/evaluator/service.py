"""The evaluator service: weights in, evaluation figures and system metrics out.

It fetches the run's env config from the learner's ``config`` queryable (retrying until it
answers), follows the newest ``weights`` and the ``curriculum`` (subscriptions plus one query at
start for late joining), the learner's status (``status/learner``) and the live actors'
liveliness tokens. Every ``every_versions`` new weight versions or ``every_seconds`` seconds,
whichever comes first, and only when a version newer than the last evaluated one exists, a
spawned worker process evaluates every motion at full mass and, while the curriculum scale is
below 1, at that scale too; with ``push_force``, also ``push_episodes`` episodes of every motion
at full mass under one push each (the figure of `bobmimic evaluate --push`). The latest metrics
document is the answer of ``metrics/latest``; the evaluations so far (bounded) answer
``metrics/history`` and are appended to the run directory's ``eval_history.jsonl``, reloaded on
restart. Prometheus: bobmimic_eval_*{motion}, bobmimic_eval_push_success_rate{motion},
bobmimic_weights_version, bobmimic_live_actors, bobmimic_env_steps, bobmimic_samples_consumed.
"""

from __future__ import annotations

import argparse
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from prometheus_client import Counter, Gauge

from services.common import (
    add_bus_arguments,
    connect,
    instance_id,
    join_run,
    start_service,
    write_json_atomic,
)
from services.evaluator.history import (
    append_history,
    entry_problem,
    fit_history,
    learner_figures,
    load_history,
    number,
)
from services.evaluator.worker import EvalWorker, Job, Outcome
from services.flags import Flag, add_config_flags, add_layer_flags, build_config
from services.supervise import REFUSED
from shared.env.config import EnvConfig
from shared.rl import model_from_bytes
from shared.rl.tblog import UpdateLogger
from shared.rundir import RunDir
from shared.wire import keys
from shared.wire.bus import Bus, Delivery, drain
from shared.wire.messages import Message, WireError, encode, reject, validate, weights_rank
from shared.wire.metrics import REGISTRY, registered

SERVICE = "evaluator"
SYSTEM_FIELDS = ("env_steps", "samples_consumed", "policy_lag", "updates")
GAUGED_FIGURES = ("success_rate", "episode_fraction", "body_pos_error_mm", "return")
EVAL_GROUPS = ("eval", "eval_at_curriculum_scale", "eval_under_push")
"""An evaluation's figure groups: {motion: figures} each (the first at full mass)."""


class EvaluatorMetrics:
    """The evaluator's Prometheus metrics."""

    def __init__(self) -> None:
        r = REGISTRY
        self.eval = {
            name: Gauge(
                f"bobmimic_eval_{name}",
                f"Evaluation {name.replace('_', ' ')} per motion at full mass (latest evaluation).",
                ["motion"],
                registry=r,
            )
            for name in GAUGED_FIGURES
        }
        self.push_success = Gauge(
            "bobmimic_eval_push_success_rate",
            "Evaluation success rate per motion under one push per episode (latest evaluation; "
            "only with the evaluator's push_force).",
            ["motion"],
            registry=r,
        )
        self.weights_version = Gauge(
            "bobmimic_weights_version", "Newest policy weights version seen.", registry=r
        )
        self.live_actors = Gauge(
            "bobmimic_live_actors", "Actors holding a liveliness token.", registry=r
        )
        self.env_steps = Gauge(
            "bobmimic_env_steps", "Env steps the learner reports (mirror of its total).", registry=r
        )
        self.samples_consumed = Gauge(
            "bobmimic_samples_consumed", "Samples the learner reports consumed.", registry=r
        )
        self.evaluations = Counter(
            "bobmimic_evaluations",
            "Evaluation jobs finished, by outcome (ok, error).",
            ["outcome"],
            registry=r,
        )


_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvaluatorConfig:
    """How often and how much the evaluator evaluates, and its housekeeping periods."""

    run: str = ""
    """Run name (key prefix); empty: the one run on the router whose learner is up."""
    run_dir: str | None = None
    """The history, TensorBoard events and the resolved config go here (None: runs/<run>)."""
    episodes: int = 8
    """Evaluation episodes per motion and mass scale (one batched env)."""
    every_versions: int = 20
    """Evaluate after this many new weight versions (20: about every 160 k env steps; at 5 a
    run of 10 s episodes kept the evaluator busy on one of two cores) ..."""
    every_seconds: float = 60.0
    """... or after this many seconds, whichever comes first."""
    seed: int = 0
    """Seed of the evaluation environments (the same initial states for every version)."""
    push_force: float = 0.0
    """Also evaluate every motion under one 0.2 s push on the pelvis per episode of this force
    (N), directions spread over the circle (`bobmimic evaluate --push`); 0: no pushed episodes."""
    push_episodes: int = 20
    """Episodes per motion under the push (20: one every 18 degrees)."""
    alive_seconds: float = 3.0
    """Refresh the live-actor count this often."""
    config_retry_seconds: float = 1.0
    """Ask the learner for the run config again after this long without an answer."""
    history_limit: int = 1000
    """Most evaluations kept in memory and served as the history."""
    queue_size: int = 32
    """Bound of the subscription queue (weights, curriculum, learner status)."""


class EvaluatorService:
    """The I/O shell around evaluate_weights: bus, worker process, history, metrics."""

    def __init__(self, bus: Bus, config: EvaluatorConfig, instance: str | None = None) -> None:
        self.bus, self.config = bus, config
        self.instance = instance_id(instance)
        self.metrics = registered(EvaluatorMetrics)
        self.run_dir = RunDir.of(config.run, config.run_dir)
        run = config.run
        self.history = load_history(self.run_dir.eval_history)[-self.config.history_limit :]
        self.run_config: dict[str, Any] | None = None
        self.weights: tuple[int, bytes] | None = None
        self.weights_rank: tuple[int, int] | None = None
        self.curriculum: dict[str, Any] | None = None
        self.learner: dict[str, Any] = {}
        self.live_actors: int | None = None
        self.worker = EvalWorker()
        self._last_submitted = _evaluated_rank(self.history[-1]) if self.history else None
        self._last_eval_at = self.history[-1]["generated_at"] if self.history else 0.0
        self._pending: dict[str, Any] | None = None
        self._sink: queue.Queue[Delivery] | None = None
        self._config_asked_at = -math.inf
        self._alive_at = -math.inf
        self._dirty = True
        self._tb: UpdateLogger | None = None
        self._inputs: tuple[tuple[str, str, Callable[[bytes], None]], ...] = (
            # (subscribed key, key queried at start for the current value, handler)
            (keys.weights(run), keys.weights(run), self.on_weights),
            (keys.curriculum(run), keys.curriculum(run), self.on_curriculum),
            (keys.learner_status(run), keys.status_all(run, "learner"), self.on_learner_status),
        )
        self._handlers = {key: handler for key, _, handler in self._inputs}

    # ---- lifecycle ------------------------------------------------------------------------

    def start(self) -> None:
        """Subscribe, serve the metrics queryables, declare liveliness, catch up on state."""
        self.run_dir.root.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.run_dir.config(SERVICE), asdict(self.config))
        self._tb = UpdateLogger(self.run_dir.tb_eval, prefix="eval")
        self._sink = queue.Queue(self.config.queue_size)
        for key in self._handlers:
            self.bus.subscribe(key, sink=self._sink)
        self.bus.declare_queryable(keys.metrics(self.config.run, "latest"))
        self.bus.declare_queryable(keys.metrics(self.config.run, "history"))
        self.bus.declare_token(keys.alive(self.config.run, SERVICE, self.instance))
        if self.history:
            self._gauge_eval(self.history[-1])
        self._publish_history()
        self._config_asked_at = time.monotonic()
        self.fetch_config()
        for _, key, handler in self._inputs:  # late join: the current values
            for data in self.bus.get(key):
                handler(data)
        self._publish_latest()

    def poll(self, timeout: float) -> int:
        """Do one round of work: messages, config, actors, evaluation; return messages handled."""
        assert self._sink is not None, "start() first"
        handled = self._take_inputs(timeout)
        now = time.monotonic()
        retry = now - self._config_asked_at >= self.config.config_retry_seconds
        if self.run_config is None and retry:
            self._config_asked_at = now
            self.fetch_config()
        if now - self._alive_at >= self.config.alive_seconds:
            self._alive_at = now
            self.refresh_actors()
        self._collect(self.worker.result())
        if self.evaluation_due():
            self._submit()
        if self._dirty:
            self._publish_latest()
        return handled

    def run(self, stop: threading.Event, poll_s: float = 0.2) -> None:
        """Work until stop is set, then stop the worker (after `start`)."""
        try:
            while not stop.is_set():
                self.poll(poll_s)
        finally:
            self.close()

    def close(self) -> None:
        """Stop the evaluation worker and flush TensorBoard (the bus belongs to the caller)."""
        self.worker.close()
        if self._tb is not None:
            self._tb.close()

    # ---- inputs ---------------------------------------------------------------------------

    def _take_inputs(self, timeout: float) -> int:
        handled = 0
        for delivery in drain(self._sink, timeout):
            handler = self._handlers.get(delivery.key)
            if handler is None:  # a key the subscriptions match but no input is (e.g. a typo)
                reject("metrics", "unknown_key", f"nothing handles {delivery.key!r}")
            else:
                handler(delivery.data)
            handled += 1
        return handled

    def fetch_config(self) -> bool:
        """Ask the learner's queryable for the run config; return whether one was accepted."""
        for data in self.bus.get(keys.config(self.config.run), timeout=1.0):
            msg = validate("run_config", data)
            if msg is not None and self._accept_config(msg):
                return True
        return False

    def _accept_config(self, msg: Message) -> bool:
        try:
            EnvConfig.from_dict(msg.payload["env"])
        except Exception as err:  # unknown keys, wrong nesting: from_dict raises several types
            reject("run_config", "field", f"env is not an EnvConfig: {type(err).__name__}: {err}")
            return False
        self.run_config = msg.payload
        _log.info("run config: motions %s", msg.payload["env"].get("motions"))
        self._dirty = True
        return True

    def on_weights(self, data: bytes) -> None:
        """Keep the weights if they are newer than those held and load into a sane model."""
        msg = validate("weights", data)
        if msg is None or (self.weights_rank and weights_rank(msg.payload) <= self.weights_rank):
            return  # invalid, or not newer in (learner epoch, version) order
        blob = msg.payload["blob"]
        try:
            model, _ = model_from_bytes(blob)
        except Exception as err:  # WeightsError, or a check tripping on data it did not foresee
            reject("weights", "decode", f"{type(err).__name__}: {err}")
            return
        cfg = self.run_config
        if cfg and (model.obs_dim, model.act_dim) != (cfg["obs_dim"], cfg["act_dim"]):
            reject("weights", "shape", f"model {model.obs_dim}x{model.act_dim} misfits the run")
            return
        self.weights = (msg.payload["version"], blob)
        self.weights_rank = weights_rank(msg.payload)
        self.metrics.weights_version.set(self.weights[0])
        self._dirty = True

    def on_curriculum(self, data: bytes) -> None:
        """Keep the newest curriculum update."""
        msg = validate("curriculum", data)
        if msg is None or (self.curriculum and msg.payload["version"] < self.curriculum["version"]):
            return
        self.curriculum = msg.payload
        self._dirty = True

    def on_learner_status(self, data: bytes) -> None:
        """Keep the learner's latest figures (only known fields, bounded) and mirror counters."""
        msg = validate("metrics", data)
        if msg is None:
            return
        self.learner = learner_figures(msg.payload["body"])
        for gauge, name in (
            (self.metrics.env_steps, "env_steps"),
            (self.metrics.samples_consumed, "samples_consumed"),
        ):
            if (v := number(self.learner.get(name))) is not None:
                gauge.set(v)
        self._dirty = True

    def refresh_actors(self) -> None:
        """Count the actors holding a liveliness token."""
        count = len(self.bus.alive(keys.alive_all(self.config.run, "actor")))
        if count != self.live_actors:
            self.live_actors = count
            self.metrics.live_actors.set(count)
            self._dirty = True

    # ---- evaluation -----------------------------------------------------------------------

    def mass_scale(self) -> float | None:
        """Return the current curriculum scale (the env config's before any update)."""
        if self.curriculum is not None:
            return self.curriculum["mass_scale"]
        return number(self.run_config["env"].get("mass_scale")) if self.run_config else None

    def evaluation_due(self) -> bool:
        """Return whether a newer version waits and enough versions or seconds have passed."""
        if self.worker.busy or self.weights is None or self.run_config is None:
            return False
        rank, last = self.weights_rank, self._last_submitted
        if last is None:
            return True
        if rank <= last:
            return False
        elapsed = time.time() - self._last_eval_at
        versions = rank[1] - last[1] if rank[0] == last[0] else 0  # a new epoch: by time alone
        return versions >= self.config.every_versions or elapsed >= self.config.every_seconds

    def _submit(self) -> None:
        version, blob = self.weights
        scale = self.mass_scale()
        scales = (1.0, scale) if scale is not None and 0.0 < scale < 1.0 else (1.0,)
        cfg = self.config
        env = self.run_config["env"]
        job = Job(blob, env, scales, cfg.episodes, cfg.seed, cfg.push_force, cfg.push_episodes)
        self.worker.submit(job)
        self._pending = {
            **self.system(),
            "evaluated_version": version,
            "evaluated_epoch": self.weights_rank[0],
            "started_at": time.time(),
        }
        self._last_submitted, self._last_eval_at = self.weights_rank, time.time()
        _log.info("evaluating weights v%d at mass scales %s", version, scales)

    def _collect(self, outcome: Outcome | None) -> None:
        if outcome is None:
            return
        pending, self._pending = self._pending, None
        if outcome.figures is None:
            self.metrics.evaluations.labels(outcome="error").inc()
            _log.error("evaluation of v%s failed: %s", pending["evaluated_version"], outcome.error)
            return
        self.metrics.evaluations.labels(outcome="ok").inc()
        entry = {
            **pending,
            "eval": outcome.figures[0],
            "eval_at_curriculum_scale": outcome.figures[1] if len(outcome.figures) > 1 else {},
            "eval_under_push": outcome.pushed,
            "eval_seconds": outcome.seconds,
            "generated_at": time.time(),
        }
        problem = entry_problem(entry)
        if problem is not None:  # never persist what would fail every later start
            _log.warning("evaluation of v%d not kept: %s", entry["evaluated_version"], problem)
            return
        append_history(self.run_dir.eval_history, entry)
        self.history = [*self.history, entry][-self.config.history_limit :]
        self._gauge_eval(entry)
        self._log_tensorboard(entry)
        self._publish_history()
        self._dirty = True
        _log.info("evaluated v%d in %.1f s", entry["evaluated_version"], outcome.seconds)

    def _gauge_eval(self, entry: dict[str, Any]) -> None:
        """Set the gauges from a history entry (the figures at full mass, under the push)."""
        for motion, figs in entry["eval"].items():
            for name, gauge in self.metrics.eval.items():
                if (v := number(figs.get(name))) is not None:
                    gauge.labels(motion=motion).set(v)
        pushed = entry.get("eval_under_push")
        for motion, figs in (pushed if isinstance(pushed, dict) else {}).items():
            if isinstance(figs, dict) and (v := number(figs.get("success_rate"))) is not None:
                self.metrics.push_success.labels(motion=motion).set(v)

    def _log_tensorboard(self, entry: dict[str, Any]) -> None:
        step = number(entry.get("env_steps"))
        step = int(step) if step is not None else entry["evaluated_version"]
        values = {
            f"{group}/{motion}/{name}": v
            for group in EVAL_GROUPS
            for motion, figs in entry.get(group, {}).items()
            for name, v in figs.items()
        }
        self._tb.log(step, values)
        self._tb.flush()

    # ---- outputs --------------------------------------------------------------------------

    def system(self) -> dict[str, Any]:
        """Return the system figures: learner counters, versions, actors, curriculum."""
        body = self.learner
        return {
            "weights_version": self._newest_version(),
            **{name: body.get(name) for name in SYSTEM_FIELDS},
            "dropped": body.get("dropped", {}),
            "live_actors": self.live_actors,
            "mass_scale": self.mass_scale(),
            "curriculum_stage": self.curriculum["stage"] if self.curriculum else None,
        }

    def _newest_version(self) -> int | None:
        """Return the newest weights version, held or reported, in (epoch, version) order."""
        known = [rank for rank in (self.weights_rank, _reported_rank(self.learner)) if rank]
        return max(known)[1] if known else None

    def document(self) -> dict[str, Any]:
        """Return the latest metrics document: system figures and the last evaluation."""
        last = self.history[-1] if self.history else {}
        return {
            **self.system(),
            "eval": last.get("eval", {}),
            "eval_at_curriculum_scale": last.get("eval_at_curriculum_scale", {}),
            "eval_under_push": last.get("eval_under_push", {}),
            "evaluated_version": last.get("evaluated_version"),
            "eval_seconds": last.get("eval_seconds"),
            "evaluating": self._pending is not None,
            "generated_at": time.time(),
        }

    def _publish_latest(self) -> None:
        doc = self.document()
        try:
            data = encode("metrics", {"generated_at": doc["generated_at"], "body": doc})
        except WireError as err:  # a learner body we cannot re-serve: keep the previous answer
            _log.warning("metrics document not served: %s", err)
            return
        self.bus.set_latest(keys.metrics(self.config.run, "latest"), data)
        self._dirty = False

    def _publish_history(self) -> None:
        self.bus.set_latest(keys.metrics(self.config.run, "history"), fit_history(self.history))


def _evaluated_rank(entry: dict[str, Any]) -> tuple[int, int]:
    """Return the (epoch, version) an evaluation history entry evaluated."""
    epoch = entry.get("evaluated_epoch", 0)
    return (epoch if isinstance(epoch, int) else 0), entry["evaluated_version"]


def _reported_rank(body: dict[str, Any]) -> tuple[int, int] | None:
    """Return the (epoch, version) of the weights a learner status reports, if it has one."""
    version, epoch = number(body.get("weights_version")), number(body.get("epoch"))
    return None if version is None else (int(epoch or 0), int(version))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the evaluator's options: the bus's, --config and --set, and one per config field."""
    add_bus_arguments(parser, without=("run",))  # --run and --run-dir are config fields
    add_layer_flags(parser, "evaluator")
    flags = {"run_dir": Flag(parse=lambda text: str(Path(text)))}
    add_config_flags(parser, EvaluatorConfig(), flags, title="evaluator")


def config_from_args(args: argparse.Namespace) -> EvaluatorConfig:
    """Build the evaluator's config: defaults, --config FILE, the flags given, --set."""
    return build_config(args, EvaluatorConfig())


def main(args: argparse.Namespace) -> int:
    """Run the evaluator service until SIGINT or SIGTERM."""
    stop = start_service(args)
    with connect(args) as bus:
        config = join_run(config_from_args(args), bus, stop)
        if config is None:
            return REFUSED
        evaluator = EvaluatorService(bus, config, args.id)
        evaluator.start()
        evaluator.run(stop)
    return 0
