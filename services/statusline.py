"""The live status line of `bobmimic up`: the learner's status and the evaluator's figures.

Everything it shows arrives over the bus, so nothing is trusted: a field that is not a finite
number shows as 0, a body that is not a map is ignored, and no message can raise out of
`StatusLine.refresh`. It shows the rates that matter, samples trained per second beside env steps
simulated per second, and a warning whenever the learner drops what the actors send.
"""

from __future__ import annotations

import math
import queue
import time
from collections.abc import Callable
from typing import Any

from shared.wire import keys
from shared.wire.bus import Bus, drain
from shared.wire.messages import validate

TRANSITION_DROPS = ("policy_lag", "old_epoch", "out_of_bounds", "wrong_sender", "storage_full")
"""Causes in the learner's ``dropped`` counted in transitions (the others count chunks)."""


def num(body: Any, name: str) -> float:
    """Return body[name] as a finite float, 0.0 when it is missing or not a number."""
    v = body.get(name) if isinstance(body, dict) else None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return 0.0
    return float(v)


class Rate:
    """A smoothed rate of a rising counter, from the first value it is given on."""

    def __init__(self) -> None:
        self.last: tuple[float, float] | None = None
        self.value = 0.0

    def update(self, count: float, now: float) -> float:
        """Take the counter's current value; return the smoothed rate per second."""
        if self.last is not None and now > self.last[1]:
            rate = max(count - self.last[0], 0.0) / (now - self.last[1])
            self.value = rate if self.value == 0.0 else 0.7 * self.value + 0.3 * rate
        self.last = (count, now)
        return self.value


class StatusLine:
    """Follow the learner's status and the evaluator's figures; print one line."""

    def __init__(self, bus: Bus, run: str, curriculum: bool = True):
        """Follow ``run``; ``curriculum``: whether a curriculum service will announce the mass
        (until it does the line says so, instead of a mass no one announced)."""
        self.bus, self.run = bus, run
        self.status = bus.subscribe(keys.learner_status(run), maxsize=16)
        self.curriculum = bus.subscribe(keys.curriculum(run), maxsize=16)
        self.learner: dict = {}
        self.mass: tuple[float, float] | None = None
        self.mass_note = "mass - (no curriculum yet)" if curriculum else "mass 1.00 (no curriculum)"
        self.success = ""
        self.steps = Rate()
        self.trained = Rate()
        self.drops = Rate()
        self._last_eval = 0.0

    @property
    def rate(self) -> float:
        """Return env steps simulated per second."""
        return self.steps.value

    def refresh(self) -> str:
        """Read what arrived and return the status text."""
        self.learner = _newest(self.status, "metrics", self.learner, _body)
        update = _newest(self.curriculum, "curriculum", None, lambda p: p)
        if update is not None:
            self.mass = (num(update, "mass_scale"), num(update, "stage"))
        now = time.monotonic()
        body = self.learner
        if body:  # from the learner's first status on: a resumed run starts at its count
            self.steps.update(num(body, "env_steps"), now)
            self.trained.update(num(body, "samples_consumed"), now)
            self.drops.update(dropped_transitions(body), now)
        if now - self._last_eval > 10.0:
            self._last_eval = now
            self.success = self._success()
        return self._text(body)

    def _text(self, body: dict) -> str:
        """Return the line for a learner body and the rates."""
        text = (
            f"v{num(body, 'weights_version'):.0f} | {self.trained.value:,.0f} samples/s trained"
            f" | {self.steps.value:,.0f} steps/s | {num(body, 'env_steps') / 1e6:.2f} M steps"
            f" | lag {num(body, 'policy_lag'):.1f} | "
            + (
                self.mass_note
                if self.mass is None
                else f"mass {self.mass[0]:.2f} (stage {self.mass[1]:.0f})"
            )
        )
        if self.success:
            text += f" | {self.success}"
        if self.drops.value >= 1.0:
            text += f" | WARNING learner dropping {self.drops.value:,.0f}/s ({_top_cause(body)})"
        return text

    def _success(self) -> str:
        """Ask the evaluator for the latest success rates (and under its push, if any)."""
        for data in self.bus.get(keys.metrics(self.run, "latest"), timeout=0.5):
            message = validate("metrics", data)
            if message is not None:
                body = message.payload["body"]
                evals, pushed = body.get("eval", {}), body.get("eval_under_push")
                pushed = pushed if isinstance(pushed, dict) else {}
                if isinstance(evals, dict):
                    return " ".join(
                        f"{m} success {num(f, 'success_rate'):.2f}" + _pushed(pushed.get(m))
                        for m, f in evals.items()
                    )
        return ""


def _pushed(figures: Any) -> str:
    """Return ' (0.75 under 300 N)' for a motion's figures under the evaluator's push."""
    if not isinstance(figures, dict) or "success_rate" not in figures:
        return ""
    return f" ({num(figures, 'success_rate'):.2f} under {num(figures, 'push_force_n'):.0f} N)"


def dropped_transitions(body: dict) -> float:
    """Return the transitions a learner status says were dropped (in all transition causes)."""
    dropped = body.get("dropped")
    return sum(num(dropped, cause) for cause in TRANSITION_DROPS)


def _top_cause(body: dict) -> str:
    """Return the drop cause with the largest count in a learner status."""
    dropped = body.get("dropped")
    return max(TRANSITION_DROPS, key=lambda cause: num(dropped, cause))


def _body(payload: dict) -> dict:
    """Return a metrics payload's body, or an empty dict if it is not a map."""
    return payload["body"] if isinstance(payload.get("body"), dict) else {}


def _newest(sink: queue.Queue, kind: str, default: Any, pick: Callable[[dict], Any]) -> Any:
    """Drain a subscription; return pick(payload) of its newest valid message, or default."""
    result = default
    for delivery in drain(sink):
        message = validate(kind, delivery.data)
        if message is not None:
            result = pick(message.payload)
    return result
