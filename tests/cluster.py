"""A real local cluster for integration tests: an in-process Zenoh router, services as processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from shared.rundir import RunDir
from shared.wire import keys
from shared.wire.bus import ZenohBus, start_router
from shared.wire.messages import validate
from tests.support import free_port

FAST_LEARNER = [
    "--batch",
    "512",
    "--epochs",
    "2",
    "--minibatch",
    "256",
    "--episode-seconds",
    "2",
    "--checkpoint-every",
    "1",
]
FAST_CURRICULUM = ["--first-threshold", "5", "--threshold-step", "1", "--min-episodes", "2"]
FAST_ACTOR = ["--envs", "4", "--chunk", "16"]
FAST_EVALUATOR = ["--episodes", "2", "--every-versions", "2", "--every-seconds", "5"]


class Cluster:
    """Router + service processes + a client bus to observe them, all on loopback."""

    def __init__(self, run_dir: Path, run: str = "test"):
        self.run, self.run_dir = run, run_dir
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.router = start_router([self.endpoint])
        self.bus = ZenohBus(connect=[self.endpoint])
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, service: str, *extra: str) -> subprocess.Popen:
        """Start one service process (its log in run_dir/logs/<name>.log)."""
        argv = [
            sys.executable,
            "-m",
            "services.cli",
            service,
            "--connect",
            self.endpoint,
            "--run",
            self.run,
            *extra,
        ]
        if service in ("learner", "curriculum", "evaluator"):
            argv += ["--run-dir", str(self.run_dir)]
        if service == "actor":
            argv += ["--id", name]
        log = RunDir(self.run_dir).log(name)
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "ab") as out:
            proc = subprocess.Popen(
                argv,
                stdout=out,
                stderr=subprocess.STDOUT,
                env={**os.environ, "OMP_NUM_THREADS": "1"},
            )
        self.procs[name] = proc
        return proc

    def kill(self, name: str) -> None:
        """kill -9 one service process."""
        proc = self.procs.pop(name)
        proc.send_signal(signal.SIGKILL)
        proc.wait()

    def stop(self, name: str) -> int:
        """Stop one service process cleanly (SIGTERM) and return its exit code."""
        proc = self.procs.pop(name)
        proc.send_signal(signal.SIGTERM)
        return proc.wait(60)

    def close(self) -> None:
        """Stop everything."""
        for name in list(self.procs):
            proc = self.procs.pop(name)
            proc.kill()
            proc.wait()
        self.bus.close()
        self.router.close()

    def log(self, name: str) -> str:
        """Return a service's log."""
        return RunDir(self.run_dir).log(name).read_text(errors="replace")

    # ---- observations -----------------------------------------------------------------------

    def status(self, service: str) -> dict[str, dict]:
        """Return {instance: status body} of every live instance of a service."""
        found = {}
        for data in self.bus.get(keys.status_all(self.run, service), timeout=2.0):
            message = validate("metrics", data)
            if message is not None:
                found[message.payload["body"].get("instance", str(len(found)))] = message.payload[
                    "body"
                ]
        return found

    def learner(self) -> dict:
        """Return the learner's status body (empty when it does not answer)."""
        return next(iter(self.status("learner").values()), {})

    def version(self) -> int:
        """Return the learner's weights version (-1 when it does not answer)."""
        return int(self.learner().get("weights_version", -1))

    def curriculum(self) -> dict:
        """Return the curriculum service's current state (empty when it does not answer)."""
        for data in self.bus.get(keys.curriculum(self.run), timeout=2.0):
            message = validate("curriculum", data)
            if message is not None:
                return dict(message.payload)
        return {}

    def live(self, service: str) -> list[str]:
        """Return the live liveliness tokens of a service."""
        return self.bus.alive(keys.alive_all(self.run, service), timeout=1.0)
