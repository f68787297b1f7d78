"""Prometheus registry shared by the wire layer and the services, plus a rate-limited logger.

Every service process registers its own metrics on `REGISTRY` and serves it with `serve(port)`,
so one scrape shows the wire counters (rejections, bus drops) beside the service's own figures.
A service keeps its metrics in a class whose constructor creates them, made by `registered` when
the service is made, never at import: a process serves only the metrics of what it runs.
Tests read values with `value(name, **labels)` and compare before/after deltas.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TypeVar

from prometheus_client import CollectorRegistry, Counter, start_http_server

REGISTRY = CollectorRegistry()

MESSAGES_REJECTED = Counter(
    "bobmimic_messages_rejected",
    "Bus messages rejected by a receiver, by message kind and cause.",
    ["kind", "cause"],
    registry=REGISTRY,
)
BUS_DROPPED = Counter(
    "bobmimic_bus_dropped",
    "Bus messages dropped because a subscriber queue was full, by subscribed key expression.",
    ["key"],
    registry=REGISTRY,
)
BUS_PUBLISH_FAILED = Counter(
    "bobmimic_bus_publish_failed",
    "Publications that raised inside the bus (closed session, transport error), by key.",
    ["key"],
    registry=REGISTRY,
)


M = TypeVar("M")
_registered: dict[type, object] = {}
_registered_lock = threading.Lock()


def registered(metrics: type[M]) -> M:
    """Return this process's one instance of a metrics class, made (registered) at the first call.

    Every instance of a service in one process (tests run several) shares its metrics.
    """
    with _registered_lock:
        if metrics not in _registered:
            _registered[metrics] = metrics()
        return _registered[metrics]  # type: ignore[return-value]


def value(name: str, **labels: str) -> float:
    """Return the current value of a sample in REGISTRY (0.0 when it was never set)."""
    found = REGISTRY.get_sample_value(name, labels)
    return 0.0 if found is None else found


def serve(port: int, addr: str = "0.0.0.0") -> None:
    """Serve REGISTRY over HTTP for Prometheus on port."""
    start_http_server(port, addr=addr, registry=REGISTRY)


class RateLimitedLog:
    """Log a message at most once per interval for each key (thread-safe)."""

    def __init__(self, logger: logging.Logger, interval_s: float = 60.0) -> None:
        self._logger = logger
        self._interval_s = interval_s
        self._last: dict[object, float] = {}
        self._lock = threading.Lock()

    def warning(self, key: object, msg: str, *args: object) -> bool:
        """Log msg as a warning unless key was logged within the interval; return True if logged."""
        now = time.monotonic()
        with self._lock:
            last = self._last.get(key)
            if last is not None and now - last < self._interval_s:
                return False
            self._last[key] = now
        self._logger.warning(msg, *args)
        return True
