"""The routers' authentication and access control, from deploy/zenoh/*.json, on real Zenoh.

The config files are the ones compose mounts into the routers; only what the machine decides
changes here (the dictionary file's path, the edge's uplink and password). Routers are started
the way `bobmimic router --config FILE` starts them (each top-level key is a config path), and
clients are ZenohBus sessions, as the services open them, with a user name and a password.
What must hold: no session without valid credentials; only the learner's weights and only the
curriculum service's updates reach an actor, directly or through an edge router; a put on a
wildcard key passes neither router; the ordinary traffic of every role still flows. The edge
router knows its link to the main router by the main router's zid (fixed in router.json): that
link carries no user name on the edge's side.
"""

from __future__ import annotations

import json
import queue
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from shared.wire.bus import Bus, Delivery, ZenohBus, start_router

ZENOH_DIR = Path(__file__).resolve().parent.parent / "deploy" / "zenoh"
ROLES = ("learner", "curriculum", "evaluator", "actor", "operator", "edge")
RUN = "acl"
SETTLE_S = 0.7  # long enough for declarations to cross two routers on loopback


def free_endpoint() -> str:
    """Return a loopback TCP endpoint on a port that was free a moment ago."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def router_config(name: str, **paths: object) -> dict[str, object]:
    """Return a router config file from deploy/zenoh as a path map, with paths overridden."""
    doc = json.loads((ZENOH_DIR / name).read_text())
    for path, value in paths.items():
        section = doc
        *parents, leaf = path.split("/")
        for parent in parents:
            section = section.setdefault(parent, {})
        section[leaf] = value
    return doc


def password(role: str) -> str:
    """Return the test password of a role."""
    return f"pw-{role}-0123456789"


def login(endpoint: str, role: str, secret: str | None = None, timeout: float = 5.0) -> ZenohBus:
    """Open a client session as role (secret: the password to present, default the right one)."""
    extra = {
        "transport/auth/usrpwd/user": role,
        "transport/auth/usrpwd/password": secret if secret is not None else password(role),
    }
    return ZenohBus(connect=[endpoint], connect_timeout_s=timeout, extra=extra)


def raw_login(endpoint: str, role: str) -> zenoh.Session:
    """Open a plain Zenoh client session as role: it may put on wildcard keys, as the bus won't."""
    config = zenoh.Config()
    for path, value in {
        "mode": "client",
        "connect/endpoints": [endpoint],
        "scouting/multicast/enabled": False,
        "transport/auth/usrpwd/user": role,
        "transport/auth/usrpwd/password": password(role),
    }.items():
        config.insert_json5(path, json.dumps(value))
    return zenoh.open(config)


def drain(sink: queue.Queue[Delivery], wait_s: float = SETTLE_S) -> list[bytes]:
    """Wait wait_s, then return every payload sink holds."""
    time.sleep(wait_s)
    out = []
    while True:
        try:
            out.append(sink.get_nowait().data)
        except queue.Empty:
            return out


@pytest.fixture(scope="module")
def dictionaries(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Write the main router's and the edge router's user:password files, as make-secrets does."""
    root = tmp_path_factory.mktemp("secrets")
    main, edge = root / "zenoh-users", root / "edge-users"
    main.write_text("".join(f"{role}:{password(role)}\n" for role in ROLES))
    edge.write_text("".join(f"{role}:{password(role)}\n" for role in ("actor", "operator")))
    return {"main": main, "edge": edge}


@pytest.fixture(scope="module")
def mesh(dictionaries: dict[str, Path]) -> Iterator[dict[str, str]]:
    """Start the main router and an edge router meshed to it; yield both endpoints."""
    main_ep, edge_ep = free_endpoint(), free_endpoint()
    main_cfg = router_config(
        "router.json", **{"transport/auth/usrpwd/dictionary_file": str(dictionaries["main"])}
    )
    edge_cfg = router_config(
        "edge-router.json",
        **{
            "transport/auth/usrpwd/dictionary_file": str(dictionaries["edge"]),
            "transport/auth/usrpwd/password": password("edge"),
            "connect/endpoints": [main_ep],
        },
    )
    with start_router([main_ep], extra=main_cfg), start_router([edge_ep], extra=edge_cfg):
        yield {"main": main_ep, "edge": edge_ep}


@pytest.fixture(scope="module")
def learner(mesh: dict[str, str]) -> Iterator[Bus]:
    """A learner session on the main router answering config and weights queries."""
    with login(mesh["main"], "learner") as bus:
        bus.declare_queryable(f"bobmimic/{RUN}/weights")
        bus.set_latest(f"bobmimic/{RUN}/weights", b"weights-from-learner")
        bus.declare_queryable(f"bobmimic/{RUN}/config")
        bus.set_latest(f"bobmimic/{RUN}/config", b"config-from-learner")
        bus.declare_token(f"bobmimic/{RUN}/alive/learner/l1")
        yield bus


@pytest.mark.parametrize("secret", [None, "wrong-password"], ids=["no-credentials", "wrong"])
def test_session_without_valid_credentials_is_refused(mesh: dict[str, str], secret: str | None):
    for endpoint in mesh.values():
        with pytest.raises(Exception):  # noqa: B017 - zenoh raises its own ZError
            if secret is None:
                ZenohBus(connect=[endpoint], connect_timeout_s=1.5).close()
            else:
                login(endpoint, "actor", secret, timeout=1.5).close()


def test_unknown_user_is_refused(mesh: dict[str, str]):
    with pytest.raises(Exception):  # noqa: B017
        login(mesh["main"], "mallory", password("learner"), timeout=1.5).close()


@pytest.mark.parametrize("where", ["main", "edge"])
def test_only_the_learner_publishes_weights_that_reach_an_actor(
    mesh: dict[str, str], learner: Bus, where: str
):
    """An actor sees the learner's weights; weights from any other role never arrive."""
    key = f"bobmimic/{RUN}/weights"
    with login(mesh[where], "actor") as actor:
        inbox = actor.subscribe(key)
        foreign = [login(mesh[w], role) for w in ("main", "edge") for role in ("actor", "operator")]
        foreign += [login(mesh["main"], role) for role in ("curriculum", "evaluator", "edge")]
        try:
            time.sleep(SETTLE_S)
            learner.publish(key, b"weights-from-learner")
            for bus in foreign:
                bus.publish(key, b"forged-weights")
            assert drain(inbox) == [b"weights-from-learner"]
            # A forged queryable must not answer the late joiner's query either.
            for bus in foreign:
                bus.declare_queryable(key)
                bus.set_latest(key, b"forged-weights")
            time.sleep(SETTLE_S)
            assert actor.get(key, timeout=2.0) == [b"weights-from-learner"]
        finally:
            for bus in foreign:
                bus.close()


@pytest.mark.parametrize("where", ["main", "edge"])
def test_only_the_curriculum_service_publishes_curriculum_updates(
    mesh: dict[str, str], learner: Bus, where: str
):
    key = f"bobmimic/{RUN}/curriculum"
    with login(mesh[where], "actor") as actor, login(mesh["main"], "curriculum") as curriculum:
        inbox = actor.subscribe(key)
        time.sleep(SETTLE_S)
        curriculum.publish(key, b"stage-from-curriculum")
        learner.publish(key, b"forged-stage")
        with login(mesh["edge"], "actor") as other_actor:
            time.sleep(SETTLE_S)
            other_actor.publish(key, b"forged-stage")
            assert drain(inbox) == [b"stage-from-curriculum"]


def test_actors_behind_the_edge_router_train_with_the_learner(mesh: dict[str, str], learner: Bus):
    """Through the edge: config and weights queries, trajectories, episodes, liveliness."""
    traj = learner.subscribe(f"bobmimic/{RUN}/traj/*")
    with login(mesh["main"], "curriculum") as curriculum, login(mesh["edge"], "actor") as actor:
        episodes = curriculum.subscribe(f"bobmimic/{RUN}/episodes/*")
        actor.declare_token(f"bobmimic/{RUN}/alive/actor/edge-a1")
        time.sleep(SETTLE_S)
        assert actor.get(f"bobmimic/{RUN}/config", timeout=2.0) == [b"config-from-learner"]
        assert actor.get(f"bobmimic/{RUN}/weights", timeout=2.0) == [b"weights-from-learner"]
        actor.publish(f"bobmimic/{RUN}/traj/edge-a1", b"chunk")
        actor.publish(f"bobmimic/{RUN}/episodes/edge-a1", b"episode")
        assert drain(traj) == [b"chunk"]
        assert drain(episodes) == [b"episode"]
        assert learner.alive(f"bobmimic/{RUN}/alive/actor/*") == [
            f"bobmimic/{RUN}/alive/actor/edge-a1"
        ]


def test_operator_reads_metrics_and_no_one_else_can_answer_them(mesh: dict[str, str]):
    key = f"bobmimic/{RUN}/metrics/latest"
    with (
        login(mesh["main"], "evaluator") as evaluator,
        login(mesh["main"], "actor") as actor,
        login(mesh["main"], "operator") as operator,
    ):
        evaluator.declare_queryable(key)
        evaluator.set_latest(key, b"metrics-from-evaluator")
        evaluator.declare_token(f"bobmimic/{RUN}/alive/evaluator/e1")
        actor.declare_queryable(key)
        actor.set_latest(key, b"forged-metrics")
        # Nor may an actor pretend to be a live evaluator or learner.
        actor.declare_token(f"bobmimic/{RUN}/alive/evaluator/fake")
        time.sleep(SETTLE_S)
        assert operator.get(key, timeout=2.0) == [b"metrics-from-evaluator"]
        assert operator.alive(f"bobmimic/{RUN}/alive/evaluator/*") == [
            f"bobmimic/{RUN}/alive/evaluator/e1"
        ]


@pytest.mark.parametrize("where", ["main", "edge"])
def test_a_put_on_a_wildcard_key_reaches_no_subscriber(mesh: dict[str, str], where: str):
    """Puts on bobmimic/<run>/* and /** match no allow rule, so default-deny stops them."""
    heard: queue.Queue[tuple[str, bytes]] = queue.Queue()
    listeners = [raw_login(mesh[w], "actor") for w in ("main", "edge")]
    senders = [raw_login(mesh[where], role) for role in ("actor", "operator")]
    with login(mesh["main"], "learner") as learner:
        try:
            for session in listeners:
                session.declare_subscriber(
                    f"bobmimic/{RUN}/**",
                    lambda s: heard.put((str(s.key_expr), s.payload.to_bytes())),
                )
            time.sleep(SETTLE_S)
            for session in senders:
                for key in (f"bobmimic/{RUN}/*", f"bobmimic/{RUN}/**", "bobmimic/**"):
                    session.put(key, b"forged-weights")
            learner.publish(f"bobmimic/{RUN}/weights", b"weights-from-learner")
            time.sleep(SETTLE_S)
            got = []
            while not heard.empty():
                got.append(heard.get_nowait())
            assert got == [(f"bobmimic/{RUN}/weights", b"weights-from-learner")] * 2
        finally:
            for session in listeners + senders:
                session.close()
