"""Which runs a router carries, read from their services' liveliness tokens; choosing one.

Every service holds a token ``bobmimic/<run>/alive/<service>/<id>`` while it is up, so a client
that was given no run name can ask the router which runs exist and take the only one that has
the service it needs (the evaluator, for `bobmimic metrics`).
"""

from __future__ import annotations

import threading
import time
from collections import Counter

from shared.wire import keys
from shared.wire.bus import Bus


class RunChoiceError(RuntimeError):
    """No run, or more than one, fits; the message lists the live runs."""


class AmbiguousRun(RunChoiceError):
    """More than one run fits: waiting will not choose between them."""


def live_runs(bus: Bus, timeout: float = 1.0) -> dict[str, Counter[str]]:
    """Return {run: Counter(service -> live instances)} for every run with a live token."""
    runs: dict[str, Counter[str]] = {}
    for key in bus.alive(keys.alive_every_run(), timeout=timeout):
        try:
            run, service = keys.run_and_service(key)
        except ValueError:
            continue  # a token of another shape under bobmimic/*/alive: not a service's
        runs.setdefault(run, Counter())[service] += 1
    return dict(sorted(runs.items()))


def describe(runs: dict[str, Counter[str]]) -> str:
    """Return the runs as one line: ``walk (actor 2, evaluator 1), skills (learner 1)``."""
    return ", ".join(
        f"{run} ({', '.join(f'{s} {n}' for s, n in sorted(services.items()))})"
        for run, services in runs.items()
    )


def choose_run(runs: dict[str, Counter[str]], needs: str) -> str:
    """Return the only run with a live ``needs`` service; raise RunChoiceError otherwise."""
    fitting = [run for run, services in runs.items() if services[needs]]
    if len(fitting) == 1:
        return fitting[0]
    if not runs:
        raise RunChoiceError("no run is up on this router (no liveliness token under bobmimic/)")
    if not fitting:
        raise RunChoiceError(f"no run here has a live {needs}; runs: {describe(runs)}")
    listed = describe({run: runs[run] for run in fitting})
    raise AmbiguousRun(f"{len(fitting)} runs have a live {needs}: {listed}; pick one with --run")


def wait_for_run(bus: Bus, needs: str, timeout: float, stop: threading.Event | None = None) -> str:
    """Return the only run with a live ``needs`` service, asking the router once a second
    until one is up; raise RunChoiceError (the last reason, which lists the runs) after
    ``timeout`` seconds or once ``stop`` is set."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return choose_run(live_runs(bus), needs)
        except AmbiguousRun:
            raise
        except RunChoiceError:
            if time.monotonic() >= deadline or (stop is not None and stop.wait(1.0)):
                raise
