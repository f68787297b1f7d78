"""Plumbing every service shares: atomic files, stop signals, instance ids, bus connection.

Every service has one shape: ``Service(bus, config, instance=None)``, where config is its frozen
config dataclass (run name and run directory included) and instance its id (`instance_id`);
``start()`` fetches what it needs and declares what it serves, then ``run(stop)`` works until
stop is set and cleans up.
"""

from __future__ import annotations

import argparse
import dataclasses
import fcntl
import json
import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Collection
from pathlib import Path
from typing import IO, Any, TypeVar

from services.supervise import REFUSED
from shared.atomic import write_atomic
from shared.wire import keys
from shared.wire.bus import Bus, ZenohBus, default_endpoint
from shared.wire.runs import RunChoiceError, wait_for_run

C = TypeVar("C")

ENVS_PER_ACTOR = 32
"""Environments an actor steps per batch by default: the batch math's fixed costs spread over
more rows (`bobmimic bench env`: 0.60 of the time in `mj_step` at 8 rows, 0.74 at 32)."""


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write obj as JSON to path through a temporary file and a rename (`shared.atomic`)."""
    write_atomic(path, json.dumps(obj, indent=2, sort_keys=True).encode())


class RunDirLocked(RuntimeError):
    """Another process already holds this service's lock on the run directory."""


def lock_run_dir(path: Path) -> IO[str]:
    """Take an exclusive, non-blocking flock on path; return the open file that holds it.

    The kernel releases the lock when the holder dies, even by kill -9; keep the file open for
    the process's lifetime. Raise RunDirLocked when another process holds it.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    handle = open(path, "a+")  # noqa: SIM115 (held open on purpose: the lock lives with it)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise RunDirLocked(f"{path} is held by {holder}: one per run directory") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
    handle.flush()
    return handle


def next_epoch(path: Path) -> int:
    """Return a new incarnation id, above the one saved in path and above any earlier one.

    The id is the wall clock in milliseconds, or the saved id + 1 if the clock went back; it is
    saved atomically before it is returned, so that no two starts ever share one.
    """
    try:
        saved = int(json.loads(path.read_text())["epoch"])
    except (OSError, ValueError, KeyError, TypeError):
        saved = 0
    epoch = max(saved + 1, time.time_ns() // 1_000_000)
    write_json_atomic(path, {"epoch": epoch})
    return epoch


def free_port() -> int:
    """Return a TCP port that is free on loopback right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_in_use(port: int, host: str = "0.0.0.0") -> bool:
    """Return whether a server could not bind this TCP port on host now (as servers bind it)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Prometheus and Zenoh do
        try:
            s.bind((host, port))
        except OSError:
            return True
        return False


def start_service(args: argparse.Namespace) -> threading.Event:
    """Do what every service process does first: log, serve its metrics, catch stop signals.

    Exit with REFUSED (`up` stops at once) and one logged line when the metrics port cannot be
    bound.
    """
    setup_logging()
    if args.metrics_port:
        serve_metrics(args.metrics_port)
    return stop_on_signals()


def serve_metrics(port: int) -> None:
    """Serve this process's Prometheus metrics on port; exit REFUSED with one line if it cannot."""
    from shared.wire.metrics import serve

    try:
        serve(port)
    except OSError as err:
        logging.getLogger(__name__).error(
            "not starting: metrics port %d: %s (another `bobmimic up`?): pass --metrics-port PORT",
            port,
            err.strerror or err,
        )
        raise SystemExit(REFUSED) from None


def instance_id(given: str | None = None) -> str:
    """Return a service instance's id: given (a valid key chunk), by default host name and pid."""
    return keys.chunk(given or f"{socket.gethostname()}-{os.getpid()}")


def stop_on_signals() -> threading.Event:
    """Return an event set by SIGINT or SIGTERM (when called on the main thread)."""
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    return stop


def add_bus_arguments(parser: argparse.ArgumentParser, without: Collection[str] = ()) -> None:
    """Add --connect, --run, --metrics-port and --id, common to every service.

    ``without`` names those (run, id) that the service's config has as fields, flags of their own.
    """
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"router endpoint, repeatable (default {default_endpoint()})",
    )
    if "run" not in without:
        parser.add_argument("--run", default="default", help="run name (key prefix bobmimic/<run>)")
    parser.add_argument("--metrics-port", type=int, help="serve Prometheus metrics on this port")
    if "id" not in without:
        parser.add_argument("--id", help="instance id for liveliness and status (default host-pid)")


def join_run(config: C, bus: Bus, stop: threading.Event, timeout: float = 120.0) -> C | None:
    """Return ``config`` with its run named: as given, else the one run on the router whose
    learner is up (waiting up to ``timeout`` s for one). None, with the reason logged (it lists
    the live runs), when none or several fit."""
    if config.run:
        return config
    log = logging.getLogger(__name__)
    log.info("no run named: waiting for the one run on the router with a live learner")
    try:
        run = wait_for_run(bus, "learner", timeout, stop)
    except RunChoiceError as err:
        log.error("not starting: %s", err)
        return None
    log.info("joining run %r", run)
    return dataclasses.replace(config, run=run)


def connect(args: argparse.Namespace) -> ZenohBus:
    """Open a client session to the routers named by --connect."""
    return ZenohBus(connect=args.connect or [default_endpoint()])


def setup_logging() -> None:
    """Log to stderr with timestamps, once per process."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
