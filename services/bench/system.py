"""The system part: trained steps/s of `bobmimic up`, and weight broadcast latency.

Both start real processes around a real Zenoh router on loopback. Each latency subscriber is
this module run as a program: ``python -m services.bench.system ENDPOINT KEY MESSAGES``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from services.common import free_port
from shared.wire import keys
from shared.wire.bus import ZenohBus, start_router
from shared.wire.messages import encode, validate


def bench_system(quick: bool = False) -> dict:
    """Measure trained env steps/s with 1 and 2 actors, and weight broadcast latency."""
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for actors in (1, 2):
            rate, epochs = trained_steps_per_s(actors, seconds=30.0 if quick else 90.0, run_dir=tmp)
            results[f"trained_steps_per_s_{actors}_actors"] = rate
            results[f"epochs_run_{actors}_actors"] = epochs
    counts = BROADCAST_QUICK if quick else BROADCAST_SUBSCRIBERS
    for subscribers in counts:
        p50, p99 = broadcast_latency(subscribers, messages=10 if quick else 40)
        results[f"weight_broadcast_p50_ms_{subscribers}"] = 1000 * p50
        results[f"weight_broadcast_p99_ms_{subscribers}"] = 1000 * p99
    p50s = [results[f"weight_broadcast_p50_ms_{n}"] for n in counts]
    slope, intercept = np.polyfit(counts, p50s, 1)
    results["weight_broadcast_p50_ms_per_subscriber"] = float(slope)
    results[f"weight_broadcast_p50_ms_{EXTRAPOLATED}_extrapolated"] = float(
        intercept + slope * EXTRAPOLATED
    )
    return results


BROADCAST_SUBSCRIBERS = (2, 4, 8, 16, 32)
"""Subscriber counts of the broadcast figure (each a process: 32 fit this machine's memory)."""
BROADCAST_QUICK = (2, 4, 8)
EXTRAPOLATED = 128
"""The count the measured slope of p50 latency per subscriber is carried to (issue 12)."""


def broadcast_latency(subscribers: int, messages: int = 40) -> tuple[float, float]:
    """Return (p50, p99) seconds from publishing real-size weights to their arrival."""
    from services.bench.learner import policy_dims
    from shared.rl import ActorCritic, weights_to_bytes

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    key = keys.weights("bench")
    blob = weights_to_bytes(ActorCritic(*policy_dims()), 0)
    with start_router([endpoint]), ZenohBus(connect=[endpoint]) as bus:
        procs = [
            subprocess.Popen(
                [sys.executable, "-m", "services.bench.system", endpoint, key, str(messages)],
                stdout=subprocess.PIPE,
                text=True,
            )
            for _ in range(subscribers)
        ]
        for proc in procs:
            proc.stdout.readline()  # "ready"
        time.sleep(1.0)  # let the subscriptions propagate to the router
        for version in range(messages):
            payload = {"version": version, "blob": blob, "published_at": time.time()}
            bus.publish(key, encode("weights", payload), block=True)
            time.sleep(0.25)
        latencies = [x for proc in procs for x in json.loads(proc.communicate(timeout=120)[0])]
    return float(np.percentile(latencies, 50)), float(np.percentile(latencies, 99))


def trained_steps_per_s(actors: int, seconds: float, run_dir: str) -> tuple[float, float]:
    """Run `bobmimic up` with ``actors`` actors; return the samples the learner trained on per
    s, and the mean epochs its updates ran (the KL guard ends an update early) over that time."""
    port = free_port()
    run = f"bench-{actors}"
    flags = ["--actors", str(actors), "--run", run, "--no-curriculum"]
    argv = up_command(Path(run_dir) / run, port, seconds + 60, *flags)
    up = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with ZenohBus(connect=[f"tcp/127.0.0.1:{port}"], connect_timeout_s=60) as bus:
            status = bus.subscribe(keys.learner_status(run), maxsize=100)
            first = _consumed_after(status, lambda body: body["samples_consumed"] > 0)
            started = time.monotonic()
            epochs: dict[float, float] = {}  # per update count: that update's epochs
            while time.monotonic() < started + seconds:  # read on, so no update is missed
                _consumed_after(status, lambda body: True, epochs=epochs)
                time.sleep(1.0)
            last = _consumed_after(status, lambda body: True, epochs=epochs)
            rate = (last - first) / (time.monotonic() - started)
            return rate, float(np.mean(list(epochs.values()))) if epochs else float("nan")
    finally:
        up.terminate()
        up.wait(120)


def up_command(run_dir: Path, port: int, seconds: float, *flags: str) -> list[str]:
    """Return the argv of a `bobmimic up` in run_dir on router port ``port`` (free metrics
    ports) that stops after ``seconds``, with ``flags`` added."""
    return [
        sys.executable,
        "-m",
        "services.cli",
        "up",
        "--run-dir",
        str(run_dir),
        "--port",
        str(port),
        "--metrics-port",
        str(free_port()),
        "--duration",
        str(seconds),
        *flags,
    ]


def _consumed_after(sink, condition, timeout: float = 180.0, epochs=None) -> float:
    """Return samples_consumed from the newest learner status satisfying ``condition``;
    ``epochs`` (a dict) collects each status' last update's epochs_run under its update count."""
    deadline = time.monotonic() + timeout
    newest = None
    while time.monotonic() < deadline:
        while not sink.empty():
            message = validate("metrics", sink.get_nowait().data)
            if message is not None:
                newest = message.payload["body"]
                ran = newest.get("update", {}).get("epochs_run")
                if epochs is not None and ran is not None:
                    epochs[newest["updates"]] = float(ran)
        if newest is not None and condition(newest):
            return float(newest["samples_consumed"])
        time.sleep(0.5)
    raise TimeoutError("the learner published no status")


def subscribe(endpoint: str, key: str, messages: int) -> list[float]:
    """Receive ``messages`` valid weights on ``key``; return each one's publish-to-arrival time."""
    with ZenohBus(connect=[endpoint]) as bus:
        sink = bus.subscribe(key, maxsize=1000)
        print("ready", flush=True)
        latencies: list[float] = []
        while len(latencies) < messages:
            message = validate("weights", sink.get(timeout=120).data)
            if message is not None:
                latencies.append(time.time() - message.payload["published_at"])
    return latencies


if __name__ == "__main__":  # one subscriber of broadcast_latency
    print(json.dumps(subscribe(sys.argv[1], sys.argv[2], int(sys.argv[3]))), flush=True)
