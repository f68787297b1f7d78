"""Small helpers the integration tests share: free ports and polling."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

from services.common import free_port

T = TypeVar("T")


def free_endpoint() -> str:
    """Return a Zenoh endpoint on a loopback port that was free a moment ago."""
    return f"tcp/127.0.0.1:{free_port()}"


def wait_for(
    condition: Callable[[], T],
    timeout: float = 5.0,
    what: str = "the condition",
    interval: float = 0.05,
) -> T:
    """Poll ``condition()`` until it returns something truthy and return it; fail on timeout."""
    deadline = time.monotonic() + timeout
    while True:
        result = condition()
        if result:
            return result
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(interval)
