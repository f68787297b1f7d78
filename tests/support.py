"""Small helpers the integration tests share: free ports, polling and a bus system's end."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from typing import TypeVar

from services.common import free_port, port_in_use

T = TypeVar("T")


def free_endpoint() -> str:
    """Return a Zenoh endpoint on a loopback port that was free a moment ago."""
    return f"tcp/127.0.0.1:{free_port()}"


def shut_down(
    stop: threading.Event, threads: Iterable[threading.Thread], buses: Iterable, router
) -> None:
    """End an in-process system: stop its service threads (30 s each at most), then close its
    Zenoh sessions and its router."""
    stop.set()
    for thread in threads:
        if thread.is_alive():
            thread.join(30)
    for bus in buses:
        bus.close()
    router.close()


def up_ports(services: int) -> tuple[int, int]:
    """Return a router port and the first of ``services`` consecutive metrics ports for `up`.

    `up` hands its children the metrics ports base, base + 1, ...; two `free_port()` calls can
    put the router inside that block, and a port beside a free one may be taken: `up` would then
    refuse to start (exit 2). Each port here was free a moment ago and none is the router's.
    """
    router = free_port()
    for _ in range(100):
        base = free_port()
        block = range(base, base + services)
        if router not in block and not any(port_in_use(p) for p in block):
            return router, base
    raise AssertionError(f"no {services} consecutive free ports found")


def wait_for(
    condition: Callable[[], T],
    timeout: float = 5.0,
    what: str = "the condition",
    interval: float = 0.05,
) -> T:
    """Poll ``condition()`` until it returns something truthy and return it; fail on timeout."""
    deadline = time.monotonic() + timeout
    while True:
        result = condition()
        if result:
            return result
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(interval)
