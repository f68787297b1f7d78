"""Chaos soak: `bobmimic up` training while a random service is killed with SIGKILL every minute.

Run it with ``deploy/chaos-soak.sh`` (or ``python -m services.chaos --help``). It starts
``bobmimic up --motion walk --recipe strong`` on its own router port, follows the learner's status
over Zenoh, and every ``--interval`` seconds sends SIGKILL to one of up's children drawn at random
(learner, curriculum, evaluator or an actor). At the end it stops `up` and prints one JSON report:
kills per service, the longest time the weights (epoch, version) stood still, the versions, the
evaluator's last success rate, and whether every checkpoint left on disk is intact. It exits 1
when `up` stopped before the end (it gave up on a service, or crashed), the weights stood still
for longer than ``--max-stall`` or a checkpoint is corrupt.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from services.common import free_port
from services.statusline import num
from shared.rl.checkpoint import list_checkpoints
from shared.rundir import RunDir
from shared.wire import keys
from shared.wire.bus import ZenohBus, drain
from shared.wire.messages import validate

SERVICES = ("learner", "curriculum", "evaluator", "actor")


def service_of(pid: int) -> str | None:
    """Return which bobmimic service a process runs (from its command line), or None."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    names = [a.decode(errors="replace") for a in argv]
    return next((s for s in SERVICES if s in names[:5]), None)


def services_under(parent: int) -> dict[int, str]:
    """Return {pid: service} of the live bobmimic children of parent."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == parent and fields[0] != "Z" and (s := service_of(int(entry.name))):
            found[int(entry.name)] = s
    return found


def checkpoint_problems(directory: Path) -> list[str]:
    """Return what is wrong with the checkpoints in directory (size or SHA-256 mismatch)."""
    problems = []
    for path in list_checkpoints(directory):
        try:
            doc = json.loads(path.read_text())
            blob = path.with_suffix(".safetensors").read_bytes()
        except (OSError, ValueError) as err:
            problems.append(f"{path.name}: {err}")
            continue
        if (len(blob), hashlib.sha256(blob).hexdigest()) != (
            doc.get("tensors_size"),
            doc.get("tensors_sha256"),
        ):
            problems.append(f"{path.name}: tensors differ from the JSON")
    return problems


class Watch:
    """Follow the learner's (epoch, version) and the longest time it stood still."""

    def __init__(self, bus: ZenohBus, run: str) -> None:
        self.sink = bus.subscribe(keys.learner_status(run), maxsize=64)
        self.rank: tuple[float, float] | None = None
        self.first: tuple[float, float] | None = None
        self.changed_at = time.monotonic()
        self.max_stall = 0.0

    def poll(self) -> None:
        """Read the statuses that arrived and update the stall figures."""
        now = time.monotonic()
        for delivery in drain(self.sink):
            message = validate("metrics", delivery.data)
            if message is None:
                continue
            body = message.payload["body"]
            rank = (num(body, "epoch"), num(body, "weights_version"))
            if rank != self.rank:
                self.rank, self.changed_at = rank, now
                self.first = self.first or rank
        if self.first is not None:  # from the first status on: start-up is not a stall
            self.max_stall = max(self.max_stall, now - self.changed_at)


def up_command(args: argparse.Namespace, port: int) -> list[str]:
    """Return the `bobmimic up` command line of the soak."""
    return [
        sys.executable,
        "-m",
        "services.cli",
        "up",
        "--motion",
        args.motion,
        "--recipe",
        args.recipe,
        "--run",
        args.run,
        "--run-dir",
        str(args.run_dir),
        "--port",
        str(port),
        "--metrics-port",
        str(args.metrics_port),
        *(["--actors", str(args.actors)] if args.actors else []),
    ]


def kill_one(up: subprocess.Popen, rng: random.Random, kills: dict[str, int]) -> None:
    """SIGKILL one of up's service children drawn at random; count it."""
    victims = services_under(up.pid)
    if not victims:
        return
    pid = rng.choice(sorted(victims))
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        return
    kills[victims[pid]] = kills.get(victims[pid], 0) + 1
    print(f"[chaos] killed {victims[pid]} (pid {pid})", file=sys.stderr, flush=True)


def final_success(bus: ZenohBus, run: str, motion: str) -> float | None:
    """Return the evaluator's latest success rate of motion, if it answers."""
    for data in bus.get(keys.metrics(run, "latest"), timeout=5.0):
        message = validate("metrics", data)
        if message is not None:
            figures = message.payload["body"].get("eval", {}).get(motion, {})
            return num(figures, "success_rate") if isinstance(figures, dict) else None
    return None


def soak(args: argparse.Namespace) -> dict[str, Any]:
    """Run the soak and return its report."""
    port, rng, kills = args.port or free_port(), random.Random(args.seed), {}
    log = open(args.run_dir.with_suffix(".up.log"), "ab")  # noqa: SIM115 (the up child's log)
    up = subprocess.Popen(up_command(args, port), stdout=log, stderr=log)
    started, ended_early = time.monotonic(), False
    try:
        with ZenohBus(connect=[f"tcp/127.0.0.1:{port}"], connect_timeout_s=60) as bus:
            watch, next_kill = Watch(bus, args.run), started + args.warmup
            while time.monotonic() - started < args.duration and up.poll() is None:
                time.sleep(1.0)
                watch.poll()
                if time.monotonic() >= next_kill:
                    kill_one(up, rng, kills)
                    next_kill += args.interval
            success = final_success(bus, args.run, args.motion)
            ended_early = up.poll() is not None  # `up` stopped by itself: gave up, or crashed
    finally:
        up.send_signal(signal.SIGINT)
        up.wait(120)
        log.close()
    return {
        "seconds": round(time.monotonic() - started),
        "up_exit_code": up.returncode,
        "up_ended_early": ended_early,
        "kills": kills,
        "max_stall_s": round(watch.max_stall, 1),
        "first_rank": watch.first,
        "last_rank": watch.rank,
        "success_rate": success,
        "checkpoint_problems": checkpoint_problems(RunDir(args.run_dir).checkpoints),
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the soak's options."""
    parser.add_argument("--duration", type=float, default=1800.0, help="seconds of soak")
    parser.add_argument("--interval", type=float, default=60.0, help="seconds between kills")
    parser.add_argument("--warmup", type=float, default=60.0, help="seconds before the first")
    parser.add_argument("--max-stall", type=float, default=60.0, help="longest stall allowed")
    parser.add_argument("--motion", default="walk")
    parser.add_argument("--recipe", default="strong")
    parser.add_argument("--actors", type=int, help="actor processes (default: up's)")
    parser.add_argument("--run", default="chaos")
    parser.add_argument("--run-dir", type=Path, default=Path("runs/chaos"))
    parser.add_argument("--port", type=int, help="router port (default: a free one)")
    parser.add_argument("--metrics-port", type=int, default=9200, help="first Prometheus port")
    parser.add_argument("--seed", type=int, default=0, help="seed of the victims' draw")


def main(argv: list[str] | None = None) -> int:
    """Run the soak, print its JSON report; return 1 if `up` stopped before the end, the weights
    stalled or data broke."""
    parser = argparse.ArgumentParser(prog="python -m services.chaos", description=__doc__)
    add_arguments(parser)
    args = parser.parse_args(argv)
    args.run_dir.mkdir(parents=True, exist_ok=True)
    report = soak(args)
    print(json.dumps(report, indent=2))
    failed = (
        report["up_ended_early"]
        or report["max_stall_s"] > args.max_stall
        or report["checkpoint_problems"]
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
