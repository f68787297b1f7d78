"""The curriculum service: episode summaries in, mass-scale updates out.

It subscribes to every actor's ``episodes`` key, validates each summary, feeds the lengths to the
rules of `services.curriculum.rules`, and announces the state as a ``curriculum`` message with a
rising version: published with BLOCK congestion control and kept as the answer of the
``curriculum`` queryable for actors that join later. The state is written atomically to the
run directory's ``curriculum.json`` before it is announced, and resumed on start, so a restarted
service never lowers the scale it had announced. An episode longer than the run's episode limit
(from the learner's run config, the default limit until it answers) or whose actor id is not its
key's is rejected; one actor alone cannot end a stage while others are live (`rules.Curriculum`).
Metrics: bobmimic_mass_scale, bobmimic_curriculum_stage,
bobmimic_curriculum_episodes_total{outcome}.
"""

from __future__ import annotations

import argparse
import json
import logging
import queue
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from prometheus_client import Counter, Gauge

from services.common import (
    add_bus_arguments,
    connect,
    instance_id,
    join_run,
    start_service,
    write_json_atomic,
)
from services.curriculum.rules import Curriculum, CurriculumConfig, CurriculumState
from services.flags import Flag, add_config_flags, add_layer_flags, build_config
from services.supervise import REFUSED
from shared.env.config import EnvConfig
from shared.rundir import RunDir
from shared.wire import keys
from shared.wire.bus import Bus, Delivery, drain
from shared.wire.messages import encode, reject, validate
from shared.wire.metrics import REGISTRY, registered

SERVICE = "curriculum"
REFRESH_S = 5.0
"""How often the service asks for the run config (until known) and counts live actors."""
REANNOUNCE_S = 5.0
"""How long the state goes unannounced at most: an actor that missed the last announcement
(it gave up waiting at start, or the message was lost) hears it again within this long, where
nothing else would tell it before the next stage (repeats of a version it has are ignored)."""


class CurriculumMetrics:
    """The curriculum service's Prometheus metrics."""

    def __init__(self) -> None:
        r = REGISTRY
        self.mass_scale = Gauge("bobmimic_mass_scale", "Announced body mass scale.", registry=r)
        self.stage = Gauge("bobmimic_curriculum_stage", "Announced curriculum stage.", registry=r)
        self.episodes = Counter(
            "bobmimic_curriculum_episodes",
            "Valid episode summaries received: used, or ignored for another mass scale.",
            ["outcome"],
            registry=r,
        )


_log = logging.getLogger(__name__)


def load_state(path: Path) -> CurriculumState | None:
    """Return the persisted state, None if there is none; raise ValueError if it is corrupt."""
    if not path.exists():
        return None
    try:
        return CurriculumState.from_dict(json.loads(path.read_text()))
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON; refusing to restart the curriculum") from err


@dataclass(frozen=True)
class CurriculumServiceConfig:
    """Everything the curriculum service runs with; written resolved into the run directory."""

    run: str = ""
    """Run name (key prefix); empty: the one run on the router whose learner is up."""
    run_dir: str | None = None
    """The state and the resolved config go here (None: runs/<run>)."""
    rules: CurriculumConfig = field(default_factory=CurriculumConfig)
    """The stages and the rule that ends them."""
    queue_size: int = 4096
    """Bound of the episode queue; overflow is dropped and counted."""


class CurriculumService:
    """The I/O shell around Curriculum: bus, persistence, metrics."""

    def __init__(
        self, bus: Bus, config: CurriculumServiceConfig, instance: str | None = None
    ) -> None:
        self.bus, self.config = bus, config
        self.instance = instance_id(instance)
        self.metrics = registered(CurriculumMetrics)
        self.run_dir = RunDir.of(config.run, config.run_dir)
        self.curriculum = Curriculum(config.rules, load_state(self.run_dir.curriculum_state))
        self._saved: CurriculumState | None = None
        self._episodes: queue.Queue[Delivery] | None = None
        self.episode_limit = episode_limit(EnvConfig())
        self._limit_known = False
        self._refreshed_at = -REFRESH_S
        self._published_at = 0.0

    def start(self) -> None:
        """Subscribe, serve the queryable, announce the current state, declare liveliness."""
        self.run_dir.root.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.run_dir.config(SERVICE), asdict(self.config))
        self._episodes = self.bus.subscribe(
            keys.episodes_all(self.config.run), maxsize=self.config.queue_size
        )
        self.bus.declare_queryable(keys.curriculum(self.config.run))
        self._announce()
        self.bus.declare_token(keys.alive(self.config.run, SERVICE, self.instance))

    def handle(self, delivery: Delivery) -> CurriculumState | None:
        """Process one episode message; return the new state if the stage rose."""
        msg = validate("episode", delivery.data)
        if msg is None:
            return None
        length, scale, actor = (
            msg.payload["length"],
            msg.payload["mass_scale"],
            msg.payload["actor_id"],
        )
        if actor != keys.last_chunk(delivery.key):
            reject("episode", "unknown_actor", f"actor {actor!r} sent on {delivery.key!r}")
            return None
        if length > self.episode_limit:
            reject("episode", "range", f"length {length} beyond the limit {self.episode_limit}")
            return None
        if not self.curriculum.is_current(scale):
            self.metrics.episodes.labels(outcome="other_scale").inc()
            return None
        self.metrics.episodes.labels(outcome="used").inc()
        update = self.curriculum.observe(length, scale, actor)
        if update is not None:
            self._announce()
        else:
            self._persist()
        return update

    def poll(self, timeout: float) -> int:
        """Handle the episodes waiting or arriving within timeout s (one queue's worth at most)."""
        assert self._episodes is not None, "start() first"
        now = time.monotonic()
        if now - self._refreshed_at >= REFRESH_S:
            self.refresh()
        if now - self._published_at >= REANNOUNCE_S:
            self._publish()
        handled = 0
        for delivery in drain(self._episodes, timeout):
            self.handle(delivery)
            handled += 1
        return handled

    def refresh(self) -> None:
        """Learn the episode limit from the run config (once) and count the live actors."""
        self._refreshed_at = time.monotonic()
        if not self._limit_known:
            for data in self.bus.get(keys.config(self.config.run), timeout=1.0):
                msg = validate("run_config", data)
                try:
                    limit = episode_limit(EnvConfig.from_dict(msg.payload["env"])) if msg else None
                except Exception as err:  # from_dict raises several types on a foreign config
                    reject("run_config", "field", f"env is not an EnvConfig: {err!r}")
                    limit = None
                if limit is not None:
                    self.episode_limit, self._limit_known = limit, True
        live = len(self.bus.alive(keys.alive_all(self.config.run, "actor")))
        self.curriculum.required_senders = max(1, min(self.config.rules.min_senders, live))

    def run(self, stop: threading.Event, poll_s: float = 0.2) -> None:
        """Handle episodes until stop is set (after `start`)."""
        while not stop.is_set():
            self.poll(poll_s)

    def _publish(self) -> None:
        """Publish the current state and keep it as the queryable's answer."""
        state = self.curriculum.state
        data = encode(
            "curriculum",
            {"version": state.version, "stage": state.stage, "mass_scale": state.mass_scale},
        )
        key = keys.curriculum(self.config.run)
        self.bus.set_latest(key, data)
        self.bus.publish(key, data, block=True)
        self._published_at = time.monotonic()

    def _persist(self) -> None:
        state = self.curriculum.state
        if state != self._saved:
            write_json_atomic(self.run_dir.curriculum_state, state.to_dict())
            self._saved = state

    def _announce(self) -> None:
        """Persist, then publish the state and keep it as the queryable's answer."""
        self._persist()
        self._publish()
        state = self.curriculum.state
        self.metrics.mass_scale.set(state.mass_scale)
        self.metrics.stage.set(state.stage)
        _log.info(
            "curriculum v%d: stage %d, mass scale %.2f (next at %s steps)",
            state.version,
            state.stage,
            state.mass_scale,
            self.curriculum.threshold,
        )


def episode_limit(env: EnvConfig) -> int:
    """Return the longest episode (control steps) an actor of this env config can report."""
    return int(round(env.termination.episode_seconds / env.control_dt))


# The curriculum's flags are its config's fields (services.flags): --run, --run-dir, --queue-size
# and --rules.FIELD; the rules' short names from before CurriculumServiceConfig still work.
FLAGS = {
    "run_dir": Flag(parse=lambda text: str(Path(text))),
    "rules.rule": Flag(("--rule",)),
    "rules.first_threshold": Flag(("--first-threshold",)),
    "rules.threshold_step": Flag(("--threshold-step",)),
    "rules.unit": Flag(("--unit",)),
    "rules.min_episodes": Flag(("--min-episodes",)),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the curriculum's options: the bus's, --config and --set, and one per config field."""
    add_bus_arguments(parser, without=("run",))
    add_layer_flags(parser, SERVICE)
    add_config_flags(parser, CurriculumServiceConfig(), FLAGS, title=SERVICE)


def config_from_args(args: argparse.Namespace) -> CurriculumServiceConfig:
    """Build the curriculum's config: defaults, --config FILE, the flags given, --set."""
    return build_config(args, CurriculumServiceConfig())


def main(args: argparse.Namespace) -> int:
    """Run the curriculum service until SIGINT or SIGTERM."""
    stop = start_service(args)
    with connect(args) as bus:
        config = join_run(config_from_args(args), bus, stop)
        if config is None:
            return REFUSED
        curriculum = CurriculumService(bus, config, args.id)
        curriculum.start()
        curriculum.run(stop)
    return 0
