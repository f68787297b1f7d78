"""One behavioural test suite run against InProcBus and ZenohBus (real router on loopback)."""

from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from shared.wire.bus import Bus, Delivery, InProcBus, InProcHub, ZenohBus, drain, start_router
from shared.wire.metrics import value
from tests.support import free_endpoint, wait_for

RUN = "bobmimic/test"


def receive(sink: queue.Queue[Delivery], timeout: float = 5.0) -> Delivery:
    """Return the next delivery of sink or fail after timeout."""
    return sink.get(timeout=timeout)


@dataclass
class Pair:
    """Two bus handles that see each other, and how long declarations take to propagate."""

    a: Bus
    b: Bus
    propagation_s: float

    def settle(self) -> None:
        """Wait until declarations made so far reached the other side."""
        time.sleep(self.propagation_s)


@pytest.fixture(scope="module")
def router_endpoint() -> Iterator[str]:
    endpoint = free_endpoint()
    with start_router([endpoint]):
        yield endpoint


@pytest.fixture(params=["inproc", "zenoh"])
def pair(request: pytest.FixtureRequest) -> Iterator[Pair]:
    if request.param == "inproc":
        hub = InProcHub()
        buses: tuple[Bus, Bus] = (InProcBus(hub), InProcBus(hub))
        propagation_s = 0.0
    else:
        endpoint = request.getfixturevalue("router_endpoint")
        buses = (ZenohBus(connect=[endpoint]), ZenohBus(connect=[endpoint]))
        propagation_s = 0.3
    yield Pair(*buses, propagation_s)
    for bus in buses:
        bus.close()


def test_pub_sub(pair: Pair) -> None:
    sink = pair.b.subscribe(f"{RUN}/x")
    pair.settle()
    assert pair.a.publish(f"{RUN}/x", b"hello")
    assert receive(sink) == Delivery(f"{RUN}/x", b"hello")


def test_wildcards(pair: Pair) -> None:
    one = pair.b.subscribe(f"{RUN}/traj/*")
    many = pair.b.subscribe(f"{RUN}/**")
    pair.settle()
    for key in (f"{RUN}/traj/a1", f"{RUN}/traj/a1/deep", f"{RUN}/other"):
        pair.a.publish(key, key.encode())
    assert [receive(many).key for _ in range(3)] == [
        f"{RUN}/traj/a1",
        f"{RUN}/traj/a1/deep",
        f"{RUN}/other",
    ]
    assert receive(one).key == f"{RUN}/traj/a1"
    time.sleep(pair.propagation_s)
    assert one.empty()


def test_shared_sink(pair: Pair) -> None:
    sink: queue.Queue[Delivery] = queue.Queue(10)
    pair.b.subscribe(f"{RUN}/weights", sink)
    pair.b.subscribe(f"{RUN}/curriculum", sink)
    pair.settle()
    pair.a.publish(f"{RUN}/weights", b"w")
    pair.a.publish(f"{RUN}/curriculum", b"c")
    assert {receive(sink).data, receive(sink).data} == {b"w", b"c"}


def test_queryables(pair: Pair) -> None:
    pair.a.declare_queryable(f"{RUN}/curriculum")
    pair.a.declare_queryable(f"{RUN}/metrics/latest", lambda: b"metrics")
    pair.a.declare_queryable(f"{RUN}/metrics/none", lambda: None)
    pair.settle()
    assert pair.b.get(f"{RUN}/curriculum", timeout=1.0) == []
    pair.a.set_latest(f"{RUN}/curriculum", b"v1")
    assert pair.b.get(f"{RUN}/curriculum", timeout=1.0) == [b"v1"]
    assert pair.b.get(f"{RUN}/metrics/**", timeout=1.0) == [b"metrics"]
    assert sorted(pair.b.get(f"{RUN}/**", timeout=1.0)) == [b"metrics", b"v1"]
    assert pair.b.get(f"{RUN}/nothing", timeout=0.5) == []


def test_failing_handler_gives_no_answer(pair: Pair) -> None:
    pair.a.declare_queryable(f"{RUN}/config", lambda: 1 / 0)
    pair.settle()
    assert pair.b.get(f"{RUN}/config", timeout=0.5) == []


def test_liveliness(pair: Pair) -> None:
    pair.a.declare_token(f"{RUN}/alive/actor/a1")
    pair.b.declare_token(f"{RUN}/alive/learner/l1")
    both = [f"{RUN}/alive/actor/a1", f"{RUN}/alive/learner/l1"]
    assert wait_for(lambda: pair.b.alive(f"{RUN}/alive/**") == both)
    assert pair.b.alive(f"{RUN}/alive/actor/*") == [f"{RUN}/alive/actor/a1"]
    pair.a.close()
    assert wait_for(lambda: pair.b.alive(f"{RUN}/alive/actor/*", timeout=0.5) == [])


def test_overflow_is_dropped_and_counted(pair: Pair) -> None:
    key_expr = f"{RUN}/overflow/*"
    before = value("bobmimic_bus_dropped_total", key=key_expr)
    sink = pair.b.subscribe(key_expr, maxsize=2)
    pair.settle()
    for i in range(5):
        pair.a.publish(f"{RUN}/overflow/{i}", b"x")

    def dropped() -> float:
        return value("bobmimic_bus_dropped_total", key=key_expr) - before

    assert wait_for(lambda: dropped() == 3)
    assert sink.qsize() == 2


def test_large_block_message_arrives_intact(pair: Pair) -> None:
    blob = os.urandom(6 << 20)
    sink = pair.b.subscribe(f"{RUN}/weights")
    pair.settle()
    assert pair.a.publish(f"{RUN}/weights", blob, block=True)
    assert receive(sink, timeout=10.0).data == blob


def test_publish_after_close_is_counted(pair: Pair) -> None:
    key = f"{RUN}/late"
    before = value("bobmimic_bus_publish_failed_total", key=key)
    pair.a.close()
    assert not pair.a.publish(key, b"x")
    assert value("bobmimic_bus_publish_failed_total", key=key) == before + 1


def test_invalid_keys_raise(pair: Pair) -> None:
    with pytest.raises(ValueError):
        pair.a.subscribe(f"{RUN}//x")
    with pytest.raises(ValueError):
        pair.a.declare_queryable(f"{RUN}/*")


def test_credentials_come_from_the_environment(tmp_path, monkeypatch):
    from shared.wire.bus import credentials

    monkeypatch.delenv("BOBMIMIC_ZENOH_USER", raising=False)
    assert credentials() == {}
    secret = tmp_path / "password"
    secret.write_text("s3cret\n")
    monkeypatch.setenv("BOBMIMIC_ZENOH_USER", "actor")
    monkeypatch.setenv("BOBMIMIC_ZENOH_PASSWORD_FILE", str(secret))
    assert credentials() == {
        "transport/auth/usrpwd/user": "actor",
        "transport/auth/usrpwd/password": "s3cret",
    }
    monkeypatch.setenv("BOBMIMIC_ZENOH_PASSWORD_FILE", str(tmp_path / "missing"))
    with pytest.raises(ValueError, match="cannot read BOBMIMIC_ZENOH_PASSWORD_FILE=.*missing"):
        credentials()
    monkeypatch.delenv("BOBMIMIC_ZENOH_PASSWORD_FILE")
    with pytest.raises(ValueError, match="BOBMIMIC_ZENOH_PASSWORD"):
        credentials()


def test_drain_takes_one_queue_worth_and_waits_only_for_the_first() -> None:
    sink: queue.Queue[Delivery] = queue.Queue(3)
    started = time.monotonic()
    assert list(drain(sink, timeout=0.2)) == []  # waited for a first delivery, then gave up
    assert time.monotonic() - started >= 0.2
    for i in range(3):
        sink.put(Delivery("k", bytes([i])))
    got = drain(sink, timeout=60.0)
    assert next(got).data == b"\x00"
    sink.put(Delivery("k", b"\x03"))  # room freed by the first: a fourth arrives meanwhile
    assert [d.data for d in got] == [b"\x01", b"\x02"]  # one queue's worth, no more
    assert [d.data for d in drain(sink, limit=5)] == [b"\x03"]
    with pytest.raises(ValueError, match="unbounded"):
        next(drain(queue.Queue()))


def test_a_flooded_queryable_holds_back_no_other_key(router_endpoint: str) -> None:
    """Queries on one key that is slow to answer (or flooded) wait on that key's worker only:
    the weights and config of a learner stay answerable while its status is hammered."""
    endpoint = [router_endpoint]
    with ZenohBus(connect=endpoint) as server, ZenohBus(connect=endpoint) as flood:
        server.declare_queryable(f"{RUN}/slow", lambda: time.sleep(0.3) or b"slow")
        server.declare_queryable(f"{RUN}/weights")
        server.set_latest(f"{RUN}/weights", b"w")
        time.sleep(0.3)
        floods = [
            threading.Thread(target=flood.get, args=(f"{RUN}/slow",), kwargs={"timeout": 8.0})
            for _ in range(24)  # 7 s of answers on one key
        ]
        for thread in floods:
            thread.start()
        time.sleep(0.3)
        started = time.monotonic()
        with ZenohBus(connect=endpoint) as client:
            assert client.get(f"{RUN}/weights", timeout=2.0) == [b"w"]
        assert time.monotonic() - started < 2.0
        for thread in floods:
            thread.join()
