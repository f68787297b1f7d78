"""`bobmimic up`: the whole system on one machine, as local processes around one router.

Starts a Zenoh router in this process (or joins ``--connect``), then the learner, the curriculum
service, the evaluator and N actors as child processes with their logs in the run directory.
A child that dies is restarted (with a back-off); a live status line shows how training goes.
Ctrl-C or SIGTERM stops the children cleanly (the learner writes a resumable checkpoint).
"""

from __future__ import annotations

import argparse
import os
import queue
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from services.common import stop_on_signals
from shared.recipes import RECIPES
from shared.wire import keys
from shared.wire.bus import ZenohBus, start_router
from shared.wire.messages import validate

METRICS_BASE_PORT = 9100


@dataclass
class Child:
    """One service process that `up` keeps alive."""

    name: str
    argv: list[str]
    log: Path
    process: subprocess.Popen | None = None
    restarts: int = 0
    next_start: float = 0.0
    started: list[float] = field(default_factory=list)

    def start(self) -> None:
        """Start (or restart) the process, appending to its log."""
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log, "ab") as log:
            self.process = subprocess.Popen(
                self.argv,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env={**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"},
            )
        self.started.append(time.monotonic())

    def check(self) -> str | None:
        """Restart the process if it died (back-off up to a minute); return a note if it did."""
        if self.process is None or self.process.poll() is None:
            return None
        now = time.monotonic()
        if self.next_start == 0.0:
            self.restarts += 1
            self.next_start = now + min(60.0, 2.0**self.restarts)
            return f"{self.name} exited with {self.process.returncode}; restarting (see {self.log})"
        if now >= self.next_start:
            self.next_start = 0.0
            self.start()
        return None

    def stop(self, timeout: float = 30.0) -> None:
        """Send SIGTERM, wait, then SIGKILL."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


def children(args: argparse.Namespace, endpoint: str, run_dir: Path) -> list[Child]:
    """Describe the service processes of one local run."""
    base = [sys.executable, "-m", "shared.cli"]
    common = ["--connect", endpoint, "--run", args.run]
    recipe = RECIPES[args.recipe]
    logs = run_dir / "logs"
    motions = [x for m in args.motion for x in ("--motion", m)]
    port = args.metrics_port
    learner = [
        *base,
        "learner",
        *common,
        "--run-dir",
        str(run_dir),
        *motions,
        "--metrics-port",
        str(port),
        "--recipe",
        args.recipe,
        *args.learner_args,  # flags given win over the recipe's values
    ]
    if args.commands:
        learner.append("--commands")
    procs = [Child("learner", learner, logs / "learner.log")]
    if recipe.curriculum and not args.no_curriculum:
        procs.append(
            Child(
                "curriculum",
                [
                    *base,
                    "curriculum",
                    *common,
                    "--run-dir",
                    str(run_dir),
                    "--metrics-port",
                    str(port + 1),
                ],
                logs / "curriculum.log",
            )
        )
    procs.append(
        Child(
            "evaluator",
            [
                *base,
                "evaluator",
                *common,
                "--run-dir",
                str(run_dir),
                "--metrics-port",
                str(port + 2),
            ],
            logs / "evaluator.log",
        )
    )
    for i in range(args.actors):
        procs.append(
            Child(
                f"actor-{i}",
                [
                    *base,
                    "actor",
                    *common,
                    "--id",
                    f"actor-{i}",
                    "--envs",
                    str(args.envs),
                    "--seed",
                    str(1000 + i),
                    "--metrics-port",
                    str(port + 3 + i),
                ],
                logs / f"actor-{i}.log",
            )
        )
    return procs


class StatusLine:
    """Follow the learner's status and the evaluator's figures; print one line."""

    def __init__(self, bus: ZenohBus, run: str):
        self.bus, self.run = bus, run
        self.status = bus.subscribe(f"{keys.root(run)}/status/learner", maxsize=16)
        self.curriculum = bus.subscribe(keys.curriculum(run), maxsize=16)
        self.learner: dict = {}
        self.mass = (1.0, 0)
        self.success = ""
        self._last_steps: tuple[float, float] | None = None
        self.rate = 0.0
        self._last_eval = 0.0

    def refresh(self) -> str:
        """Read what arrived and return the status text."""
        self.learner = _newest(self.status, "metrics", self.learner, lambda p: p["body"])
        update = _newest(self.curriculum, "curriculum", None, lambda p: p)
        if update is not None:
            self.mass = (update["mass_scale"], update["stage"])
        steps = float(self.learner.get("env_steps", 0.0))
        now = time.monotonic()
        if self._last_steps is not None and now > self._last_steps[1]:
            rate = (steps - self._last_steps[0]) / (now - self._last_steps[1])
            self.rate = rate if self.rate == 0.0 else 0.7 * self.rate + 0.3 * rate
        if self.learner:  # from the learner's first status on: a resumed run starts at its count
            self._last_steps = (steps, now)
        if now - self._last_eval > 10.0:
            self._last_eval = now
            self.success = self._success()
        return (
            f"v{self.learner.get('weights_version', 0)} | {self.rate:,.0f} steps/s | "
            f"{steps / 1e6:.2f} M steps | lag {self.learner.get('policy_lag', 0.0):.1f} | "
            f"mass {self.mass[0]:.2f} (stage {self.mass[1]})"
            + (f" | {self.success}" if self.success else "")
        )

    def _success(self) -> str:
        """Ask the evaluator for the latest success rates."""
        for data in self.bus.get(keys.metrics(self.run, "latest"), timeout=0.5):
            message = validate("metrics", data)
            if message is not None:
                evals = message.payload["body"].get("eval", {})
                return " ".join(
                    f"{m} success {f.get('success_rate', 0):.2f}" for m, f in evals.items()
                )
        return ""


def _newest(sink: queue.Queue, kind: str, default, pick):
    """Drain a subscription; return pick(payload) of its newest valid message, or default."""
    result = default
    while True:
        try:
            message = validate(kind, sink.get_nowait().data)
        except queue.Empty:
            return result
        if message is not None:
            result = pick(message.payload)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of `bobmimic up`."""
    parser.add_argument(
        "--motion",
        action="append",
        help="clip to imitate; repeat for one policy over several (default walk)",
    )
    parser.add_argument(
        "--actors",
        type=int,
        default=os.cpu_count() or 1,
        help="actor processes (default: one per core)",
    )
    parser.add_argument("--envs", type=int, default=16, help="environments per actor")
    parser.add_argument("--run", default=None, help="run name (default: the motions' names)")
    parser.add_argument("--run-dir", type=Path, help="checkpoints, logs, history (runs/<run>)")
    parser.add_argument("--connect", help="join this router instead of starting one")
    parser.add_argument("--port", type=int, default=7447, help="port of the in-process router")
    parser.add_argument(
        "--metrics-port",
        type=int,
        default=METRICS_BASE_PORT,
        help="first Prometheus port (learner; the others follow)",
    )
    parser.add_argument("--duration", type=float, help="stop after this many seconds")
    parser.add_argument("--commands", action="store_true", help="velocity and heading commands")
    parser.add_argument("--no-curriculum", action="store_true", help="train at full mass")
    parser.add_argument(
        "--recipe",
        choices=sorted(RECIPES),
        default="paper",
        help="; ".join(f"{name}: {r.summary}" for name, r in RECIPES.items()),
    )
    parser.add_argument(
        "--learner-args",
        nargs=argparse.REMAINDER,
        default=[],
        help="everything after this goes to `bobmimic learner` verbatim",
    )


def main(args: argparse.Namespace) -> int:
    """Run the local system until Ctrl-C, SIGTERM or --duration."""
    args.motion = args.motion or ["walk"]
    args.run = args.run or "-".join(args.motion)
    run_dir = Path(args.run_dir or Path("runs") / args.run)
    stop = stop_on_signals()
    router = None
    if args.connect:
        endpoint = args.connect
    else:
        router = start_router([f"tcp/127.0.0.1:{args.port}"])
        endpoint = f"tcp/127.0.0.1:{args.port}"
    procs = children(args, endpoint, run_dir)
    print(
        f"bobmimic up: router {endpoint}, run '{args.run}' in {run_dir}, "
        f"{args.actors} actor(s) x {args.envs} envs; logs in {run_dir / 'logs'}",
        file=sys.stderr,
    )
    for child in procs:
        child.start()
    started = time.monotonic()
    tty = sys.stderr.isatty()
    try:
        with ZenohBus(connect=[endpoint]) as bus:
            status = StatusLine(bus, args.run)
            last_print = 0.0
            while not stop.wait(1.0):
                elapsed = time.monotonic() - started
                for child in procs:
                    note = child.check()
                    if note:
                        print(("\n" if tty else "") + f"bobmimic up: {note}", file=sys.stderr)
                line = f"[{elapsed:6.0f} s] {status.refresh()}"
                if tty:
                    print("\r" + line.ljust(110), end="", file=sys.stderr, flush=True)
                elif elapsed - last_print >= 10.0:
                    print(line, file=sys.stderr, flush=True)
                    last_print = elapsed
                if args.duration and elapsed >= args.duration:
                    break
    finally:
        print("\nbobmimic up: stopping (the learner writes a checkpoint)", file=sys.stderr)
        for child in reversed(procs):  # actors first, the learner last
            child.stop()
        if router is not None:
            router.close()
    return 0
