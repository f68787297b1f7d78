"""The live status line of `bobmimic up`, on the in-process bus."""

import time

from services.up import StatusLine
from shared.wire import keys
from shared.wire.bus import InProcBus
from shared.wire.messages import encode


def _learner_status(bus: InProcBus, steps: float) -> None:
    body = {"env_steps": steps, "weights_version": 7, "policy_lag": 0.5}
    message = encode("metrics", {"generated_at": time.time(), "body": body})
    bus.publish(f"{keys.root('r')}/status/learner", message)


def test_a_resumed_run_shows_its_own_rate_not_the_resumed_count():
    bus = InProcBus()
    line = StatusLine(bus, "r")
    assert "0 steps/s" in line.refresh()  # nothing from the learner yet
    _learner_status(bus, 11_000_000.0)  # a resumed run: 11 M steps before this session
    assert "11.00 M steps" in line.refresh() and line.rate == 0.0
    time.sleep(0.5)
    _learner_status(bus, 11_002_000.0)
    line.refresh()
    assert 1_000 < line.rate < 10_000  # 2,000 steps in about half a second
