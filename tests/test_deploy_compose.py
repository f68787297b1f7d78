"""End to end: the compose stack, built and run for real on this machine's Docker.

One stack per module, steps in order (each a test, so a report says which step broke): build the
images offline from the locally made base image, start router, learner, curriculum, evaluator,
Prometheus and 2 actors; ask the evaluator from the host; see Prometheus scrape every target;
scale to 3 actors; kill one and see training go on; stop and start the learner and see it resume
from its checkpoint; see foreign sessions refused and forged weights never reach an actor; join
actors through a second router on a separate network; tear everything down and find nothing
left. Skipped, with the reason, where Docker cannot run (deploy/ci-prepare.sh sets it up).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import pytest

from shared.wire.bus import ZenohBus

pytestmark = [pytest.mark.docker, pytest.mark.slow]

REPO = Path(__file__).resolve().parent.parent
DEPLOY = REPO / "deploy"
SECRETS = DEPLOY / ".secrets"
PROJECT = f"bme2e{os.getpid()}"  # letters and digits: compose v1 and v2 name it alike
EDGE_PROJECT = f"{PROJECT}edge"
RUN = "e2e"
IMAGE = "bobmimic:latest"
METRIC_KEYS = (
    "weights_version",
    "env_steps",
    "samples_consumed",
    "live_actors",
    "mass_scale",
    "curriculum_stage",
    "dropped",
    "eval",
)

T = TypeVar("T")


def docker_unavailable() -> str | None:
    """Return why Docker cannot run containers here, or None when it can."""
    if shutil.which("docker") is None:
        return "no docker CLI (deploy/ci-prepare.sh installs docker.io and docker-compose)"
    info = subprocess.run(["docker", "info"], capture_output=True, text=True, timeout=60)
    if info.returncode != 0:
        last = (info.stderr.strip().splitlines() or ["docker info failed"])[-1]
        return f"Docker daemon not reachable ({last})"
    compose = subprocess.run([str(DEPLOY / "compose.sh"), "version"], capture_output=True)
    if compose.returncode != 0:
        return "neither `docker compose` nor `docker-compose` is installed"
    return None


def free_port() -> int:
    """Return a TCP port that was free a moment ago."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def sh(*cmd: str, env: dict[str, str] | None = None, timeout: float = 300, check: bool = True):
    """Run a command; on failure raise with its output (the log is the diagnosis)."""
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    if check and done.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} -> {done.returncode}\n{done.stdout}\n{done.stderr}")
    return done


def wait_until(probe: Callable[[], T | None], timeout: float, what: str, every: float = 2.0) -> T:
    """Call probe until it returns something truthy; fail after timeout saying what and the last."""
    deadline, last = time.monotonic() + timeout, None
    while time.monotonic() < deadline:
        try:
            last = probe()
        except Exception as err:  # a probe may fail while things start: keep the reason
            last = err
        if last and not isinstance(last, Exception):
            return last
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}; last: {last!r}")


def scrape(text: str, name: str, unless: str = "\0") -> float:
    """Return the sum of a metric's samples in Prometheus text format, skipping labels `unless`."""
    total = 0.0
    for line in text.splitlines():
        if line.startswith(name) and line[len(name)] in " {" and unless not in line:
            total += float(line.rsplit(" ", 1)[1])
    return total


class Stack:
    """The compose project under test and the ways to look at it from the host."""

    def __init__(self) -> None:
        self.router_port, self.prometheus_port = free_port(), free_port()
        self.first_metrics: dict[str, Any] = {}
        self.env = {
            **os.environ,
            "COMPOSE_PROJECT_NAME": PROJECT,
            "BOBMIMIC_IMAGE": IMAGE,
            # No registry here: our image runs `bobmimic router`, Prometheus comes from Debian.
            "ROUTER_IMAGE": IMAGE,
            "PROMETHEUS_IMAGE": "bobmimic-prometheus:latest",
            # Published on every interface, as for actors on other machines: the edge router
            # reaches it through the host's address.
            "ROUTER_PORT": str(self.router_port),
            "ROUTER_BIND": "0.0.0.0",
            "PROMETHEUS_PORT": str(self.prometheus_port),
            "BOBMIMIC_RUN": RUN,
            # Small and quick: many updates in a few minutes on two cores.
            "ACTOR_ENVS": "4",
            "LEARNER_BATCH": "1024",
            "LEARNER_CHECKPOINT_EVERY": "5",
            "EVAL_EPISODES": "2",
            "EVAL_EVERY_SECONDS": "15",
        }
        # The host's user is `operator`, whose only right is reading.
        self.operator_env = {
            **os.environ,
            "BOBMIMIC_ZENOH_USER": "operator",
            "BOBMIMIC_ZENOH_PASSWORD_FILE": str(SECRETS / "operator-password"),
        }

    def compose(self, *args: str, file: str = "compose.yaml", project: str = PROJECT, **kw):
        """Run compose on one of deploy's files for a project."""
        base = [str(DEPLOY / "compose.sh"), "-f", str(DEPLOY / file), "-p", project]
        return sh(*base, *args, env=self.env, **kw)

    def containers(self, service: str | None = None, project: str = PROJECT, all_: bool = False):
        """Return the ids of a project's containers (of one service), running unless all_."""
        cmd = ["docker", "ps", "-q", "--filter", f"label=com.docker.compose.project={project}"]
        if service:
            cmd += ["--filter", f"label=com.docker.compose.service={service}"]
        return sh(*cmd, *(["-a"] if all_ else [])).stdout.split()

    def inspect(self, *ids: str) -> list[dict[str, Any]]:
        """Return docker inspect documents."""
        return json.loads(sh("docker", "inspect", *ids).stdout)

    def metrics(self) -> dict[str, Any]:
        """Ask the evaluator through the router's published port, as a user would."""
        done = sh(
            sys.executable,
            "-m",
            "services.cli",
            "metrics",
            "--connect",
            f"tcp/127.0.0.1:{self.router_port}",
            "--run",
            RUN,
            "--json",
            env=self.operator_env,
            timeout=60,
        )
        return json.loads(done.stdout)

    def service_metric(self, container: str, name: str, unless: str = "\0") -> float:
        """Read one metric from a container's own /metrics endpoint (inside the container)."""
        code = "import urllib.request as u; print(u.urlopen('http://127.0.0.1:9100/metrics').read().decode())"  # noqa: E501
        text = sh("docker", "exec", container, "python3", "-c", code).stdout
        return scrape(text, name, unless)

    def targets(self) -> dict[str, list[str]]:
        """Return Prometheus's active targets' health by job."""
        url = f"http://127.0.0.1:{self.prometheus_port}/api/v1/targets?state=active"
        with urllib.request.urlopen(url, timeout=5) as response:
            doc = json.load(response)
        jobs: dict[str, list[str]] = {}
        for target in doc["data"]["activeTargets"]:
            jobs.setdefault(target["labels"]["job"], []).append(target["health"])
        return jobs


def all_up(jobs: dict[str, list[str]], actors: int) -> bool:
    """Whether Prometheus scraped each service once and `actors` actors, all successfully."""
    want = {"learner": 1, "curriculum": 1, "evaluator": 1, "actor": actors}
    return all(jobs.get(job, []) == ["up"] * n for job, n in want.items())


@pytest.fixture(scope="module")
def stack() -> Iterator[Stack]:
    """Build the images, start the stack with 2 actors; always tear both projects down."""
    reason = docker_unavailable()
    if reason:
        pytest.skip(reason)
    t0 = time.monotonic()
    sh(str(DEPLOY / "build.sh"), timeout=3600)
    print(f"\nimages built in {time.monotonic() - t0:.0f} s")
    sh(str(DEPLOY / "make-secrets.sh"))
    stack = Stack()
    try:
        stack.compose("up", "-d", "--scale", "actor=2", timeout=600)
        # Every later step needs a training system: wait here, so that a stack that never comes
        # up fails each test at once with this reason instead of each waiting out its timeout.
        try:
            stack.first_metrics = wait_until(
                lambda: (
                    (m := stack.metrics())["weights_version"] >= 1 and m["live_actors"] == 2 and m
                ),
                timeout=300,
                what="the evaluator's metrics with 2 live actors and trained weights",
            )
        except AssertionError as err:
            logs = stack.compose("logs", "--no-color", "--tail", "15", check=False).stdout
            raise AssertionError(f"{err}\n--- last lines of every service ---\n{logs}") from None
        yield stack
    finally:
        for project, file in ((EDGE_PROJECT, "compose.edge.yaml"), (PROJECT, "compose.yaml")):
            stack.compose(
                "down",
                "-v",
                "--remove-orphans",
                "-t",
                "30",
                file=file,
                project=project,
                check=False,
                timeout=300,
            )


def test_image_is_offline_built_non_root_and_single_threaded(stack: Stack):
    base, image = (
        sh("docker", "image", "inspect", ref).stdout for ref in ("bobmimic-base:bookworm", IMAGE)
    )
    base_layers = json.loads(base)[0]["RootFS"]["Layers"]
    config = json.loads(image)[0]
    assert config["RootFS"]["Layers"][: len(base_layers)] == base_layers, "not on the local base"
    assert config["Config"]["User"] == "10001:10001"
    env = dict(item.split("=", 1) for item in config["Config"]["Env"])
    assert {env[k] for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")} == {"1"}
    # The assets are bind-mounted at run time, never baked in (root, to look everywhere).
    find = "find / -xdev \\( -name '*.rbs' -o -name 'humanoid3d_walk*' \\) -print"
    found = sh("docker", "run", "--rm", "--user", "0", "--entrypoint", "sh", IMAGE, "-c", find)
    assert found.stdout.strip() == ""


def test_evaluator_answers_metrics_from_the_host(stack: Stack):
    """`bobmimic metrics` on the host, through the published router port, as `operator`."""
    doc = stack.first_metrics
    assert set(METRIC_KEYS) <= set(doc)
    assert doc["live_actors"] == 2 and doc["weights_version"] >= 1
    assert doc["env_steps"] > 0 and doc["samples_consumed"] > 0


def test_prometheus_scrapes_every_target(stack: Stack):
    wait_until(
        lambda: all_up(stack.targets(), actors=2) and stack.targets(),
        timeout=120,
        what="Prometheus: learner, curriculum, evaluator and 2 actors up",
    )


def test_containers_run_as_non_root_and_publish_only_router_and_prometheus(stack: Stack):
    published = set()
    for doc in stack.inspect(*stack.containers()):
        service = doc["Config"]["Labels"]["com.docker.compose.service"]
        assert doc["Config"]["User"] not in ("", "0", "root", "0:0"), service
        assert doc["HostConfig"]["ReadonlyRootfs"], service
        for port, bindings in (doc["HostConfig"]["PortBindings"] or {}).items():
            if bindings:
                published.add((service, port))
    assert published == {("router", "7447/tcp"), ("prometheus", "9090/tcp")}


def test_scaling_to_three_actors_raises_the_live_count(stack: Stack):
    stack.compose("up", "-d", "--no-recreate", "--scale", "actor=3", timeout=300)
    wait_until(lambda: stack.metrics()["live_actors"] == 3, timeout=180, what="3 live actors")
    wait_until(
        lambda: all_up(stack.targets(), actors=3), timeout=90, what="Prometheus scraping 3 actors"
    )


def test_training_goes_on_after_an_actor_is_killed(stack: Stack):
    victim = stack.containers("actor")[0]
    sh("docker", "kill", "--signal", "KILL", victim)
    before = stack.metrics()
    after = wait_until(
        lambda: (
            (m := stack.metrics())["weights_version"] >= before["weights_version"] + 3
            and m["samples_consumed"] > before["samples_consumed"]
            and m
        ),
        timeout=180,
        what="3 more weight versions after the kill",
    )
    assert after["env_steps"] > before["env_steps"]
    assert after["live_actors"] >= 2


def test_learner_resumes_from_its_checkpoint_after_a_restart(stack: Stack):
    (learner,) = stack.containers("learner")
    version = stack.service_metric(learner, "bobmimic_learner_weights_version")
    assert version >= 3, "the learner should have trained a while by now"
    stack.compose("stop", "-t", "60", "learner", timeout=120)
    (state,) = stack.inspect(learner)
    assert state["State"]["ExitCode"] == 0, "the learner should stop cleanly on SIGTERM"
    stack.compose("start", "learner", timeout=120)
    # Its first published version continues from the checkpoint; a fresh learner starts at 0.
    resumed = wait_until(
        lambda: stack.service_metric(learner, "bobmimic_learner_weights_version"),
        timeout=180,
        what="the restarted learner's first weights version",
        every=0.5,
    )
    assert resumed >= version
    wait_until(
        lambda: stack.metrics()["weights_version"] > resumed,
        timeout=180,
        what="training to continue past the resumed version",
    )


def test_foreign_sessions_are_refused_and_forged_weights_never_reach_an_actor(stack: Stack):
    endpoint = f"tcp/127.0.0.1:{stack.router_port}"
    for extra in (
        {},
        {
            "transport/auth/usrpwd/user": "learner",
            "transport/auth/usrpwd/password": "not-the-password",
        },
    ):
        with pytest.raises(Exception):  # noqa: B017 - zenoh.ZError: no session
            ZenohBus(connect=[endpoint], connect_timeout_s=2.0, extra=extra).close()

    actors = stack.containers("actor")

    def rejected() -> float:
        """Messages the actors received and rejected, less the stale versions of normal runs."""
        return sum(
            stack.service_metric(a, "bobmimic_messages_rejected_total", unless='cause="stale"')
            for a in actors
        )

    def forge(role: str) -> None:
        """Publish junk as weights and curriculum from inside the stack's network as role."""
        network = f"{PROJECT}_bus"
        code = (
            "import sys, time; from shared.wire.bus import ZenohBus\n"
            "extra = {'transport/auth/usrpwd/user': sys.argv[1],"
            " 'transport/auth/usrpwd/password': open('/pw').read().strip()}\n"
            "with ZenohBus(connect=['tcp/router:7447'], extra=extra) as bus:\n"
            "    time.sleep(1.0)\n"
            f"    for i in range(10):\n"
            f"        bus.publish('bobmimic/{RUN}/weights', b'forged'); "
            f"bus.publish('bobmimic/{RUN}/curriculum', b'forged'); time.sleep(0.1)\n"
            "    time.sleep(1.0)\n"
        )
        sh(
            "docker",
            "run",
            "--rm",
            "--network",
            network,
            "--user",
            "10001:10001",
            "-v",
            f"{SECRETS / (role + '-password')}:/pw:ro",
            "--entrypoint",
            "python3",
            IMAGE,
            "-c",
            code,
            role,
            timeout=120,
        )

    start = rejected()
    for role in ("actor", "operator", "evaluator"):
        forge(role)
    time.sleep(2.0)
    assert rejected() == start, "a forged message reached an actor"
    # Control: the learner's own credentials may publish, so the same junk does reach the
    # actors, which reject it and count it. The counter above would have seen a leak.
    forge("learner")
    wait_until(lambda: rejected() > start, timeout=30, what="actors to count the learner's junk")


def test_actors_behind_a_second_router_join_through_the_mesh(stack: Stack):
    live = stack.metrics()["live_actors"]
    edge_env = {"MAIN_ROUTER": f"tcp/host.docker.internal:{stack.router_port}"}
    stack.env.update(edge_env)
    stack.compose(
        "up",
        "-d",
        "--scale",
        "actor=1",
        file="compose.edge.yaml",
        project=EDGE_PROJECT,
        timeout=300,
    )
    wait_until(
        lambda: stack.metrics()["live_actors"] == live + 1,
        timeout=180,
        what="the edge actor among the live actors",
    )
    (edge_actor,) = stack.containers("actor", project=EDGE_PROJECT)
    wait_until(
        lambda: (
            stack.service_metric(edge_actor, "bobmimic_actor_policy_version") >= 1
            and stack.service_metric(edge_actor, "bobmimic_actor_env_steps_total") > 0
        ),
        timeout=120,
        what="the edge actor to simulate with the learner's weights",
    )

    # Joined only through the routers: no network in common with the main stack.
    def networks(project: str) -> set[str]:
        docs = stack.inspect(*stack.containers(project=project))
        return {net for doc in docs for net in doc["NetworkSettings"]["Networks"]}

    assert networks(EDGE_PROJECT).isdisjoint(networks(PROJECT))
    stack.compose("down", "-v", "-t", "30", file="compose.edge.yaml", project=EDGE_PROJECT)


def test_down_leaves_no_containers_networks_or_volumes(stack: Stack):
    stack.compose("down", "-v", "--remove-orphans", "-t", "30", timeout=300)
    for project in (PROJECT, EDGE_PROJECT):
        label = f"label=com.docker.compose.project={project}"
        assert stack.containers(project=project, all_=True) == []
        assert sh("docker", "network", "ls", "-q", "--filter", label).stdout.split() == []
        assert sh("docker", "volume", "ls", "-q", "--filter", label).stdout.split() == []
    names = sh("docker", "volume", "ls", "-q").stdout.split()
    assert not [name for name in names if name.startswith(PROJECT)]
