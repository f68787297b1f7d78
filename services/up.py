"""`bobmimic up`: the whole system on one machine, as local processes around one router.

Starts a Zenoh router in this process (or joins ``--connect``), then the learner, the curriculum
service, the evaluator and N actors as child processes with their logs in the run directory.
Before anything starts, the router port and every metrics port it hands out must be free: a
second `up` on one machine needs its own ``--port`` and ``--metrics-port`` (exit status 2).
A child that dies is restarted (with a back-off, `services.supervise`); one that keeps failing
fast stops the whole run with a message and exit status 1. Children die with `up`, even when it
is killed with SIGKILL. A live status line (`services.statusline`) shows how training goes.
Ctrl-C or SIGTERM stops the children cleanly (the learner writes a resumable checkpoint)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
import threading
import time
from pathlib import Path

from services.common import ENVS_PER_ACTOR, port_in_use, stop_on_signals
from services.statusline import StatusLine
from services.supervise import Child, GaveUp, RestartPolicy, cpu_summary
from shared.env.config import EnvConfig
from shared.recipes import RECIPES
from shared.rundir import RunDir
from shared.wire.bus import ZenohBus, start_router
from shared.wire.metrics import RateLimitedLog

METRICS_BASE_PORT = 9100
_log = logging.getLogger(__name__)
_rate_log = RateLimitedLog(_log)


def children(args: argparse.Namespace, endpoint: str, run_dir: Path) -> list[Child]:
    """Describe the service processes of one local run."""
    base = [sys.executable, "-m", "services.cli"]
    common = ["--connect", endpoint, "--run", args.run]
    recipe = RECIPES[args.recipe]
    logs = RunDir(run_dir)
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
    push = recipe.eval_push if args.eval_push is None else args.eval_push
    procs = [Child("learner", learner, logs.log("learner"))]
    curriculum = (recipe.curriculum or args.curriculum) and not args.no_curriculum
    # without a curriculum service no actor waits for its answer at start-up (5 s)
    no_wait = [] if curriculum else ["--set", "curriculum_wait_s=0"]
    if curriculum:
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
                    *_sets(args.curriculum_set),
                ],
                logs.log("curriculum"),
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
                *(["--push-force", f"{push:g}"] if push > 0 else []),
                *_sets(args.evaluator_set),
            ],
            logs.log("evaluator"),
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
                    *no_wait,
                    *_sets(args.actor_set),
                ],
                logs.log(f"actor-{i}"),
            )
        )
    return procs


def _sets(settings: list[str]) -> list[str]:
    """Return FIELD=VALUE settings as a service's ``--set`` flags."""
    return [flag for setting in settings for flag in ("--set", setting)]


def metrics_ports(procs: list[Child]) -> list[int]:
    """Return the Prometheus ports handed to the children, in their order."""
    return [int(c.argv[c.argv.index("--metrics-port") + 1]) for c in procs]


def port_problem(args: argparse.Namespace, procs: list[Child]) -> str | None:
    """Return why the run cannot start on its ports (one line), or None when they are free."""
    hint = "(another `bobmimic up`?): pass"
    if not args.connect and port_in_use(args.port, "127.0.0.1"):
        return f"router port {args.port} is in use {hint} --port PORT (and --metrics-port PORT)"
    for port in metrics_ports(procs):
        if port_in_use(port):
            return f"metrics port {port} is in use {hint} --metrics-port PORT (and --port PORT)"
    return None


def banner(args: argparse.Namespace, endpoint: str, run_dir: RunDir) -> str:
    """Return the start banner: what runs where, and how to ask it for its metrics."""
    return (
        f"bobmimic up: router {endpoint}, run '{args.run}' in {run_dir.root}, "
        f"{args.actors} actor(s) x {args.envs} envs; logs in {run_dir.logs}\n"
        f"bobmimic up: metrics: bobmimic metrics --connect {endpoint} --run {args.run}"
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of `bobmimic up`."""
    parser.add_argument(
        "--motion",
        action="append",
        help="clip to imitate; repeat for one policy over several (default: the recipe's "
        "clip: run, jump, punch, backflip; else walk)",
    )
    parser.add_argument(
        "--actors",
        type=int,
        default=os.cpu_count() or 1,
        help="actor processes (default: one per core)",
    )
    parser.add_argument("--envs", type=int, default=ENVS_PER_ACTOR, help="environments per actor")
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
    curriculum = parser.add_mutually_exclusive_group()
    curriculum.add_argument("--no-curriculum", action="store_true", help="train at full mass")
    curriculum.add_argument(
        "--curriculum",
        action="store_true",
        help="run the mass curriculum also under a recipe that trains at full mass (strong, "
        "dynamic, the skill recipes)",
    )
    parser.add_argument(
        "--curriculum-set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="set a curriculum config field (repeatable), e.g. rules.start_scale=0.5 (the "
        "paper starts at 0.01; `bobmimic curriculum --help`)",
    )
    parser.add_argument(
        "--recipe",
        choices=sorted(RECIPES),
        default="paper",
        help="; ".join(f"{name}: {r.summary}" for name, r in RECIPES.items()),
    )
    parser.add_argument(
        "--eval-push",
        type=float,
        metavar="NEWTONS",
        help="the evaluator also runs episodes under one push of this force each and reports "
        "their success (`metrics`, the plot's success panel; default: the recipe's, 300 for "
        "walk-push, else 0: none)",
    )
    parser.add_argument(
        "--actor-set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="set an actor config field on every actor (repeatable), e.g. noise_correlation=0.9 "
        "(exploration noise that lasts about 10 control steps; `bobmimic actor --help`)",
    )
    parser.add_argument(
        "--evaluator-set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="set an evaluator config field (repeatable), e.g. episodes=20 (calm episodes per "
        "evaluation; `bobmimic evaluator --help`)",
    )
    parser.add_argument(
        "--give-up-after",
        type=int,
        default=RestartPolicy.max_fast_failures,
        help="stop the run (exit 1) once a service failed this many times in a row, each "
        f"within {RestartPolicy.healthy_s:.0f} s of its start",
    )
    parser.add_argument(
        "--learner-args",
        nargs=argparse.REMAINDER,
        default=[],
        help="everything after this goes to `bobmimic learner` verbatim",
    )


def with_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """Fill in the motions (the recipe's clips, else walk) and the run name (the motions')."""
    args.motion = args.motion or list(RECIPES[args.recipe].motions or EnvConfig().motions)
    args.run = args.run or "-".join(args.motion)
    return args


def main(args: argparse.Namespace) -> int:
    """Run the local system until Ctrl-C, SIGTERM or --duration; return 1 if a service gave out.

    Return 2, starting nothing, when a port it needs is in use.
    """
    with_defaults(args)
    run_dir = RunDir.of(args.run, args.run_dir)
    endpoint = args.connect or f"tcp/127.0.0.1:{args.port}"
    policy = RestartPolicy(max_fast_failures=args.give_up_after)
    procs = [dataclasses.replace(c, policy=policy) for c in children(args, endpoint, run_dir.root)]
    problem = port_problem(args, procs)
    if problem:
        print(f"bobmimic up: {problem}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    router = None if args.connect else start_router([endpoint])
    print(banner(args, endpoint, run_dir), file=sys.stderr)
    started, own = time.monotonic(), _own_cpu_seconds()
    for child in procs:
        child.start()
    try:
        with ZenohBus(connect=[endpoint]) as bus:
            line = StatusLine(bus, args.run, any(c.name == "curriculum" for c in procs))
            supervise(procs, line, stop, args.duration)
    except GaveUp as err:
        print(f"\nbobmimic up: {err}", file=sys.stderr)
        return 1
    finally:
        for child in procs:
            child.sample_cpu()
        own, wall = _own_cpu_seconds() - own, time.monotonic() - started
        print(f"\nbobmimic up: {cpu_summary(procs, own, wall)}", file=sys.stderr)
        print("bobmimic up: stopping (the learner writes a checkpoint)", file=sys.stderr)
        for child in reversed(procs):  # actors first, the learner last
            child.stop()
        if router is not None:
            router.close()
    return 0


def _own_cpu_seconds() -> float:
    """Return this process' user + system CPU seconds (the router and the status line)."""
    times = os.times()
    return times.user + times.system


def supervise(
    procs: list[Child], status: StatusLine, stop: threading.Event, duration: float | None
) -> None:
    """Keep the children alive and print the status line until stop or the duration."""
    started = time.monotonic()
    tty = sys.stderr.isatty()
    last_print = 0.0
    while not stop.wait(1.0):
        elapsed = time.monotonic() - started
        for child in procs:
            child.sample_cpu()  # before check: a process that died keeps its last reading
            note = child.check()  # raises GaveUp
            if note:
                print(("\n" if tty else "") + f"bobmimic up: {note}", file=sys.stderr)
        line = f"[{elapsed:6.0f} s] {_status_text(status)}"
        if tty:
            print("\r" + line.ljust(140), end="", file=sys.stderr, flush=True)
        elif elapsed - last_print >= 10.0:
            print(line, file=sys.stderr, flush=True)
            last_print = elapsed
        if duration and elapsed >= duration:
            return


def _status_text(status: StatusLine) -> str:
    """Return the status line; whatever arrived over the bus, never raise."""
    try:
        return status.refresh()
    except Exception as err:  # a case the status line did not foresee must not stop `up`
        _rate_log.warning("status", "status line failed: %r", err)
        return f"status unavailable ({type(err).__name__})"
