"""Issue 11 with real processes: a learner back from an older checkpoint, a killed `up`.

The learner and actor are `bobmimic` service processes on an in-process router (tests.cluster);
`up` runs as `python -m services.cli up` with its own router on a free port.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shared.rundir import RunDir
from tests.cluster import FAST_ACTOR, FAST_LEARNER, Cluster
from tests.support import up_ports, wait_for

pytestmark = pytest.mark.slow


@pytest.fixture()
def cluster(tmp_path):
    c = Cluster(tmp_path / "run", run="restart")
    yield c
    c.close()


def test_a_learner_back_from_an_older_checkpoint_resumes_training(cluster):
    """Issue 11, item 1: actors hold v(N), the learner comes back at v(N-2); updates go on."""
    learner = [*FAST_LEARNER, "--batch", "256"]  # half the samples per version: what counts
    cluster.start("learner", "learner", *learner)  # here is the order of versions, not PPO
    cluster.start("actor-0", "actor", *FAST_ACTOR)
    wait_for(lambda: cluster.version() >= 4, 240, "four PPO updates", interval=0.5)
    cluster.kill("learner")
    held = wait_for(
        lambda: cluster.status("actor").get("actor-0", {}).get("policy_version"), 30, "the actor"
    )
    checkpoints = sorted(RunDir(cluster.run_dir).checkpoints.glob("ckpt-*.json"))
    for newer in checkpoints[1:]:  # fall back to the oldest one kept (as if the newer were lost)
        newer.unlink()
    cluster.start("learner-2", "learner", *learner)
    # Start-up (imports, resume) takes up to two minutes on a loaded 2-core machine.
    resumed = wait_for(lambda: cluster.version() + 1, 240, "the restarted learner", 0.5) - 1
    assert resumed < held, (resumed, held)
    wait_for(lambda: cluster.version() >= resumed + 2, 90, "updates after the restart", 0.5)
    actor = cluster.status("actor")["actor-0"]
    assert actor["policy_version"] >= resumed + 1  # the actor follows the new learner


def up_argv(run_dir: Path, *extra: str, actors: int = 1) -> list[str]:
    """Return the command line of a small `bobmimic up` on free ports."""
    router, metrics = up_ports(3 + actors)  # learner, curriculum, evaluator, the actors
    return [
        sys.executable,
        "-m",
        "services.cli",
        "up",
        "--actors",
        str(actors),
        "--envs",
        "2",
        "--run",
        "uptest",
        "--run-dir",
        str(run_dir),
        "--port",
        str(router),
        "--metrics-port",
        str(metrics),
        *extra,
    ]


def children_of(pid: int) -> list[int]:
    """Return the pids of the live children of pid (from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                found.append(int(entry.name))
    return found


def alive(pid: int) -> bool:
    """Return whether pid runs (a zombie does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_children_die_with_a_killed_up(tmp_path):
    """Issue 11, item 12: kill -9 of `up` leaves no orphan."""
    err = tmp_path / "up.err"
    with err.open("w") as sink:
        up = subprocess.Popen(up_argv(tmp_path / "up"), stdout=subprocess.DEVNULL, stderr=sink)

    def kids() -> list[int]:
        if up.poll() is not None:  # it did not start: say why instead of waiting out the clock
            raise AssertionError(f"up exited {up.returncode}:\n{err.read_text()[-2000:]}")
        found = children_of(up.pid)
        return found if len(found) >= 4 else []

    try:
        # up starts its children after its own imports and router: minutes on a loaded machine.
        kids_before = wait_for(kids, 240, "up's four children")
        time.sleep(1.0)
        up.send_signal(signal.SIGKILL)
        up.wait()
        wait_for(lambda: not any(alive(pid) for pid in kids_before), 60, "every child to die")
    finally:
        for pid in children_of(up.pid):
            os.kill(pid, signal.SIGKILL)


def test_up_gives_up_on_a_service_that_keeps_failing(tmp_path):
    """Issue 11, item 13: N fast failures stop `up` with a clear message and exit status 1."""
    # Only the learner matters here: no actor or curriculum service to compete for the cores.
    argv = up_argv(
        tmp_path / "up",
        "--no-curriculum",
        "--give-up-after",
        "2",
        "--learner-args",
        "--init-from",
        str(tmp_path / "no-such-policy"),  # a crash (exit 1) at each start
        actors=0,
    )
    result = subprocess.run(argv, capture_output=True, text=True, timeout=240)
    assert result.returncode == 1, result.stderr[-2000:]
    assert "learner failed 2 times in a row" in result.stderr
    assert "giving up" in result.stderr


def test_up_stops_at_once_on_a_service_that_refuses_its_configuration(tmp_path):
    """A service that exits 2 (a bad flag, a run directory of another setup) is not restarted:
    `up` stops at its first exit and shows the reason from its log."""
    argv = up_argv(tmp_path / "up", "--no-curriculum", "--learner-args", "--batch", "x", actors=0)
    result = subprocess.run(argv, capture_output=True, text=True, timeout=240)
    assert result.returncode == 1, result.stderr[-2000:]
    assert "learner refused to start" in result.stderr and "--batch" in result.stderr
    assert "restarting" not in result.stderr
