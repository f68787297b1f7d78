"""Plumbing every service shares: atomic files, stop signals, instance ids, bus connection."""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import tempfile
import threading
from pathlib import Path
from typing import Any

from shared.wire.bus import ZenohBus, default_endpoint


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write obj as JSON to path through a temporary file and a rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=2, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)  # make the rename itself durable
        finally:
            os.close(dir_fd)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def free_port() -> int:
    """Return a TCP port that is free on loopback right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_service(args: argparse.Namespace) -> threading.Event:
    """Do what every service process does first: log, serve its metrics, catch stop signals."""
    from shared.wire.metrics import serve

    setup_logging()
    if args.metrics_port:
        serve(args.metrics_port)
    return stop_on_signals()


def run_dir(args: argparse.Namespace) -> Path:
    """Return --run-dir, by default runs/<run>."""
    return Path(args.run_dir or Path("runs") / args.run)


def default_instance_id() -> str:
    """Return an id for this process: host name and pid."""
    return f"{socket.gethostname()}-{os.getpid()}"


def stop_on_signals() -> threading.Event:
    """Return an event set by SIGINT or SIGTERM (when called on the main thread)."""
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    return stop


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """Add --connect, --run, --metrics-port and --id, common to every service."""
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"router endpoint, repeatable (default {default_endpoint()})",
    )
    parser.add_argument("--run", default="default", help="run name (key prefix bobmimic/<run>)")
    parser.add_argument("--metrics-port", type=int, help="serve Prometheus metrics on this port")
    parser.add_argument("--id", help="instance id for liveliness and status (default host-pid)")


def connect(args: argparse.Namespace) -> ZenohBus:
    """Open a client session to the routers named by --connect."""
    return ZenohBus(connect=args.connect or [default_endpoint()])


def setup_logging() -> None:
    """Log to stderr with timestamps, once per process."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
