"""The bus every service talks through: one interface, an in-process and a Zenoh implementation.

Receiving is always through bounded `queue.Queue`s of `Delivery(key, data)`: Zenoh callbacks only
hand bytes to a queue (never block, never call Zenoh); a full queue drops the message and counts
it in ``bobmimic_bus_dropped_total{key=<subscribed expression>}``. Receivers empty their queues
with `drain`. A queue is bounded by count
and, given ``max_bytes``, by the bytes it holds (`ByteBoundedQueue`). A delivery's key is always
concrete: a put on a wildcard expression (Zenoh allows ``put("bobmimic/run/*")``) is dropped and
counted in ``bobmimic_messages_rejected_total{kind="any", cause="wildcard_key"}``.
Queryables answer from a handler run on a bus worker thread (Zenoh) or the caller's thread
(in-process), so handlers must be thread-safe; the simplest handler is the built-in "latest
value" slot filled by `set_latest`.
Key expressions follow Zenoh: ``*`` is one chunk, ``**`` any number of chunks; the in-process bus
matches with Zenoh's own `KeyExpr.intersects`, so both buses route identically.

Start a router in-process (the eclipse-zenoh wheel is the router) and connect clients::

    router = start_router(["tcp/127.0.0.1:7447"])
    bus = ZenohBus(connect=["tcp/127.0.0.1:7447"])
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import zenoh

from shared.wire.metrics import (
    BUS_DROPPED,
    BUS_PUBLISH_FAILED,
    MESSAGES_REJECTED,
    RateLimitedLog,
)

DEFAULT_PORT = 7447
QUEUE_SIZE = 1024
QUERY_QUEUE_SIZE = 64
"""Queries waiting per queryable key; more are dropped and counted (per key: a flood of queries
on one key cannot hold back the answers of another)."""

Handler = Callable[[], bytes | None]

_log = logging.getLogger(__name__)
_rate_log = RateLimitedLog(_log)


def default_endpoint() -> str:
    """Return the default router endpoint for local runs."""
    return f"tcp/127.0.0.1:{DEFAULT_PORT}"


class Delivery(NamedTuple):
    """A received message: the concrete key it was published on and its bytes."""

    key: str
    data: bytes


class ByteBoundedQueue(queue.Queue):
    """A queue of Deliveries bounded by count (maxsize) and by the bytes of their data."""

    def __init__(self, maxsize: int, max_bytes: int) -> None:
        super().__init__(maxsize)
        self.max_bytes = max_bytes
        self.bytes = 0

    def put_nowait(self, item: Delivery) -> None:
        """Enqueue item, or raise queue.Full if it would take the queue past max_bytes."""
        with self.mutex:
            over = self.bytes + len(item.data) > self.max_bytes and self._qsize() > 0
        if over:
            raise queue.Full
        super().put_nowait(item)

    def _put(self, item: Delivery) -> None:
        self.bytes += len(item.data)
        super()._put(item)

    def _get(self) -> Delivery:
        item = super()._get()
        self.bytes -= len(item.data)
        return item


def new_sink(maxsize: int, max_bytes: int | None) -> queue.Queue[Delivery]:
    """Return a subscription queue bounded by count, and by bytes when max_bytes is given."""
    return queue.Queue(maxsize) if max_bytes is None else ByteBoundedQueue(maxsize, max_bytes)


def drain(
    sink: queue.Queue[Delivery], timeout: float = 0.0, limit: int | None = None
) -> Iterator[Delivery]:
    """Yield the deliveries a subscription queue holds, limit (default: its size) at most.

    The first is waited for up to timeout seconds, the others are taken only if already there:
    one call takes one queue's worth, so that a flood cannot keep its caller in the loop.
    """
    limit = limit or sink.maxsize
    if limit < 1:
        raise ValueError("drain needs a limit for an unbounded queue")
    for n in range(limit):
        try:
            yield sink.get(timeout=timeout if n == 0 else 0.0)
        except queue.Empty:
            return


def is_concrete(key: str) -> bool:
    """Return whether a delivered key names one key (no wildcard chunk or $* inside)."""
    return "*" not in key


def _key_expr(expr: str) -> zenoh.KeyExpr:
    try:
        return zenoh.KeyExpr(expr)
    except zenoh.ZError as err:
        raise ValueError(f"invalid key expression {expr!r}") from err


def _concrete(key: str) -> str:
    _key_expr(key)
    if "*" in key:
        raise ValueError(f"{key!r} must be a concrete key (no wildcards)")
    return key


class Bus(ABC):
    """Publish/subscribe, query and liveliness, with bounded queues and counted drops."""

    def __init__(self) -> None:
        self._latest: dict[str, bytes] = {}
        self._latest_lock = threading.Lock()

    @abstractmethod
    def publish(self, key: str, data: bytes, block: bool = True) -> bool:
        """Publish data on key (block: wait for room instead of dropping); return False on error."""

    @abstractmethod
    def subscribe(
        self,
        key_expr: str,
        sink: queue.Queue[Delivery] | None = None,
        maxsize: int = QUEUE_SIZE,
        max_bytes: int | None = None,
    ) -> queue.Queue[Delivery]:
        """Deliver messages matching key_expr into sink (a new bounded queue if None); return it."""

    @abstractmethod
    def declare_queryable(self, key: str, handler: Handler | None = None) -> None:
        """Answer queries on a concrete key with handler() (None: the latest value set for key)."""

    @abstractmethod
    def get(self, key_expr: str, timeout: float = 2.0) -> list[bytes]:
        """Query every queryable matching key_expr and return the answers."""

    @abstractmethod
    def declare_token(self, key: str) -> None:
        """Declare a liveliness token on key, held until close()."""

    @abstractmethod
    def alive(self, key_expr: str, timeout: float = 1.0) -> list[str]:
        """Return the sorted keys of live liveliness tokens matching key_expr."""

    @abstractmethod
    def close(self) -> None:
        """Undeclare everything and leave the bus (idempotent)."""

    def set_latest(self, key: str, data: bytes) -> None:
        """Store the value a handler-less queryable on key answers with."""
        with self._latest_lock:
            self._latest[key] = data

    def _answer(self, key: str, handler: Handler | None) -> bytes | None:
        if handler is None:
            with self._latest_lock:
                return self._latest.get(key)
        try:
            return handler()
        except Exception:
            _log.exception("queryable handler for %s failed", key)
            return None

    @staticmethod
    def _offer(sink: queue.Queue[Delivery], key_expr: str, item: Delivery) -> None:
        if not is_concrete(item.key):
            MESSAGES_REJECTED.labels(kind="any", cause="wildcard_key").inc()
            _rate_log.warning(
                ("wildcard", key_expr), "dropped a put on the wildcard key %s", item.key
            )
            return
        try:
            sink.put_nowait(item)
        except queue.Full:
            BUS_DROPPED.labels(key=key_expr).inc()
            _rate_log.warning(
                ("dropped", key_expr), "subscriber queue full on %s: dropping", key_expr
            )

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


# --- in-process ---------------------------------------------------------------------------------


class InProcHub:
    """The in-process stand-in for a router: the set of InProcBus handles that see each other."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.buses: list[InProcBus] = []


class InProcBus(Bus):
    """A thread-safe in-process bus with the same interface and key semantics as ZenohBus."""

    def __init__(self, hub: InProcHub | None = None) -> None:
        super().__init__()
        self.hub = hub or InProcHub()
        self._subs: list[tuple[zenoh.KeyExpr, str, queue.Queue[Delivery]]] = []
        self._queryables: dict[str, Handler | None] = {}
        self._tokens: list[str] = []
        self._closed = False
        with self.hub.lock:
            self.hub.buses.append(self)

    def publish(self, key: str, data: bytes, block: bool = True) -> bool:
        """Publish data on key to every matching subscriber queue of the hub."""
        target = _key_expr(_concrete(key))
        with self.hub.lock:
            subs = [sub for bus in self.hub.buses for sub in bus._subs]
        if self._closed:
            BUS_PUBLISH_FAILED.labels(key=key).inc()
            return False
        item = Delivery(key, bytes(data))
        for expr, label, sink in subs:
            if expr.intersects(target):
                self._offer(sink, label, item)
        return True

    def subscribe(
        self,
        key_expr: str,
        sink: queue.Queue[Delivery] | None = None,
        maxsize: int = QUEUE_SIZE,
        max_bytes: int | None = None,
    ) -> queue.Queue[Delivery]:
        """Deliver messages matching key_expr into sink (a new bounded queue if None); return it."""
        sink = sink if sink is not None else new_sink(maxsize, max_bytes)
        expr = _key_expr(key_expr)
        with self.hub.lock:
            self._subs.append((expr, key_expr, sink))
        return sink

    def declare_queryable(self, key: str, handler: Handler | None = None) -> None:
        """Answer queries on a concrete key with handler() (None: the latest value set for key)."""
        _concrete(key)
        with self.hub.lock:
            self._queryables[key] = handler

    def get(self, key_expr: str, timeout: float = 2.0) -> list[bytes]:
        """Call every matching queryable of the hub on this thread and return the answers."""
        expr = _key_expr(key_expr)
        with self.hub.lock:
            queryables = [(bus, *q) for bus in self.hub.buses for q in bus._queryables.items()]
        answers = [
            bus._answer(key, handler)
            for bus, key, handler in queryables
            if expr.intersects(_key_expr(key))
        ]
        return [answer for answer in answers if answer is not None]

    def declare_token(self, key: str) -> None:
        """Declare a liveliness token on key, held until close()."""
        _concrete(key)
        with self.hub.lock:
            self._tokens.append(key)

    def alive(self, key_expr: str, timeout: float = 1.0) -> list[str]:
        """Return the sorted keys of live tokens matching key_expr."""
        expr = _key_expr(key_expr)
        with self.hub.lock:
            keys = {k for bus in self.hub.buses for k in bus._tokens}
        return sorted(k for k in keys if expr.intersects(_key_expr(k)))

    def close(self) -> None:
        """Leave the hub: subscriptions, queryables and tokens disappear."""
        with self.hub.lock:
            self._closed = True
            if self in self.hub.buses:
                self.hub.buses.remove(self)


# --- Zenoh --------------------------------------------------------------------------------------


def _zenoh_config(
    mode: str,
    connect: Iterable[str] | None,
    listen: Iterable[str] | None,
    connect_timeout_s: float,
    extra: Mapping[str, Any] | None,
) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if connect is not None:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen is not None:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if mode == "client":
        cfg.insert_json5("connect/timeout_ms", json.dumps(int(connect_timeout_s * 1000)))
    for path, value in (extra or {}).items():
        cfg.insert_json5(path, json.dumps(value))
    # After extra: a config file's whole "transport" section would otherwise drop the password.
    for path, value in credentials().items():
        if path not in (extra or {}):
            cfg.insert_json5(path, json.dumps(value))
    return cfg


def credentials() -> dict[str, str]:
    """Return Zenoh user/password settings from BOBMIMIC_ZENOH_USER and ..._PASSWORD(_FILE).

    The router's access control grants rights by user name (deploy/zenoh/router.json), so the
    user is the service's role; without BOBMIMIC_ZENOH_USER sessions are anonymous. Raise
    ValueError, naming the variable, when a user is set but no password can be had.
    """
    user = os.environ.get("BOBMIMIC_ZENOH_USER")
    if not user:
        return {}
    password = os.environ.get("BOBMIMIC_ZENOH_PASSWORD")
    if password is None:
        file = os.environ.get("BOBMIMIC_ZENOH_PASSWORD_FILE")
        if not file:
            raise ValueError(
                "BOBMIMIC_ZENOH_USER is set but neither BOBMIMIC_ZENOH_PASSWORD "
                "nor BOBMIMIC_ZENOH_PASSWORD_FILE is"
            )
        try:
            password = Path(file).read_text().strip()
        except OSError as err:
            raise ValueError(
                f"cannot read BOBMIMIC_ZENOH_PASSWORD_FILE={file}: {err.strerror or err}"
            ) from None
    return {"transport/auth/usrpwd/user": user, "transport/auth/usrpwd/password": password}


class Router:
    """A Zenoh router running inside this process (the eclipse-zenoh wheel is the router)."""

    def __init__(self, listen: list[str], extra: Mapping[str, Any] | None = None) -> None:
        self.endpoints = list(listen)
        self._session = zenoh.open(_zenoh_config("router", None, listen, 0.0, extra))

    def close(self) -> None:
        """Stop routing; connected clients lose their router."""
        self._session.close()

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def start_router(listen: list[str], extra: Mapping[str, Any] | None = None) -> Router:
    """Open a router-mode session listening on the endpoints (extra: config path -> value)."""
    return Router(listen, extra)


class ZenohBus(Bus):
    """The bus over a real Zenoh session (multicast scouting off, explicit endpoints)."""

    def __init__(
        self,
        connect: list[str] | None = None,
        listen: list[str] | None = None,
        mode: str = "client",
        connect_timeout_s: float = 10.0,
        extra: Mapping[str, Any] | None = None,
    ) -> None:
        """Open a session; a client waits up to connect_timeout_s for its router, then raises."""
        super().__init__()
        if mode == "client" and not connect:
            connect = [default_endpoint()]
        self._session = zenoh.open(_zenoh_config(mode, connect, listen, connect_timeout_s, extra))
        self._lock = threading.Lock()
        self._publishers: dict[tuple[str, bool], zenoh.Publisher] = {}
        self._entities: list[Any] = []
        self._query_queues: list[queue.Queue[zenoh.Query | None]] = []
        self._workers: list[threading.Thread] = []
        self._closed = False

    def _publisher(self, key: str, block: bool) -> zenoh.Publisher:
        with self._lock:
            pub = self._publishers.get((key, block))
            if pub is None:
                congestion = zenoh.CongestionControl
                pub = self._session.declare_publisher(
                    _key_expr(_concrete(key)),
                    congestion_control=congestion.BLOCK if block else congestion.DROP,
                    reliability=zenoh.Reliability.RELIABLE,
                )
                self._publishers[(key, block)] = pub
            return pub

    def publish(self, key: str, data: bytes, block: bool = True) -> bool:
        """Publish data on key; block=True (BLOCK congestion control) never drops silently."""
        try:
            self._publisher(key, block).put(data)
        except zenoh.ZError as err:
            BUS_PUBLISH_FAILED.labels(key=key).inc()
            _rate_log.warning(("publish", key), "publish on %s failed: %s", key, err)
            return False
        return True

    def subscribe(
        self,
        key_expr: str,
        sink: queue.Queue[Delivery] | None = None,
        maxsize: int = QUEUE_SIZE,
        max_bytes: int | None = None,
    ) -> queue.Queue[Delivery]:
        """Deliver messages matching key_expr into sink (a new bounded queue if None); return it."""
        sink = sink if sink is not None else new_sink(maxsize, max_bytes)

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                self._offer(
                    sink, key_expr, Delivery(str(sample.key_expr), sample.payload.to_bytes())
                )

        sub = self._session.declare_subscriber(_key_expr(key_expr), on_sample)
        with self._lock:
            self._entities.append(sub)
        return sink

    def declare_queryable(self, key: str, handler: Handler | None = None) -> None:
        """Answer queries on a concrete key with handler() (or its latest value), on a worker
        thread of this key's own: Zenoh's callback only queues the query, and a key flooded
        with queries, or slow to answer, delays no other key's answers."""
        pending: queue.Queue[zenoh.Query | None] = queue.Queue(QUERY_QUEUE_SIZE)

        def on_query(query: zenoh.Query) -> None:
            try:
                pending.put_nowait(query)
            except queue.Full:
                BUS_DROPPED.labels(key=key).inc()
                _rate_log.warning(("queries", key), "query queue full on %s: dropping", key)

        worker = threading.Thread(
            target=self._serve_queries,
            args=(key, handler, pending),
            name=f"query {key}",
            daemon=True,
        )
        with self._lock:
            queryable = self._session.declare_queryable(_key_expr(_concrete(key)), on_query)
            self._entities.append(queryable)
            self._query_queues.append(pending)
            self._workers.append(worker)
        worker.start()

    def _serve_queries(
        self, key: str, handler: Handler | None, pending: queue.Queue[zenoh.Query | None]
    ) -> None:
        while (query := pending.get()) is not None:
            answer = self._answer(key, handler)
            try:
                with query:
                    if answer is not None:
                        query.reply(key, answer)
            except zenoh.ZError as err:
                _rate_log.warning(("reply", key), "reply on %s failed: %s", key, err)

    def get(self, key_expr: str, timeout: float = 2.0) -> list[bytes]:
        """Query every queryable matching key_expr (waiting at most timeout s); return answers."""
        replies = self._session.get(
            _key_expr(key_expr), target=zenoh.QueryTarget.ALL, timeout=timeout
        )
        return [reply.ok.payload.to_bytes() for reply in replies if reply.ok is not None]

    def declare_token(self, key: str) -> None:
        """Declare a liveliness token on key, held until close()."""
        token = self._session.liveliness().declare_token(_key_expr(_concrete(key)))
        with self._lock:
            self._entities.append(token)

    def alive(self, key_expr: str, timeout: float = 1.0) -> list[str]:
        """Return the sorted keys of live liveliness tokens matching key_expr."""
        replies = self._session.liveliness().get(_key_expr(key_expr), timeout=timeout)
        return sorted({str(reply.ok.key_expr) for reply in replies if reply.ok is not None})

    def close(self) -> None:
        """Close the session (undeclaring everything) and stop the query workers."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._session.close()
        for pending in self._query_queues:  # what waits goes unanswered; then each worker ends
            while True:
                list(drain(pending))  # type: ignore[arg-type]
                try:
                    pending.put_nowait(None)
                    break
                except queue.Full:
                    continue
        for worker in self._workers:
            worker.join(timeout=5.0)
