"""The mass curriculum as pure logic (no I/O), after the paper's section 3.6.

Stage k simulates Bob with every body mass scaled by min(1, start + k * step), the last stage
clamped to exactly 1.0: 0.01, 0.26, 0.51, 0.76, 1.0 with the defaults. Stage k ends when episodes
at stage k reach first_threshold + k * threshold_step (40, 50, 60, 70 steps). Two rules decide
"reach": "longest", the paper's literal rule (the longest episode at the stage), or "percentile",
where a high percentile of the last `window` episode lengths at the stage must reach it, so that
one lucky episode does not set the whole stage. Episodes simulated at another mass scale than the
current one are ignored, and the scale never goes down, not even when resuming a saved state.
One sender cannot end a stage alone: episodes from at least `required_senders` distinct actors
(the service sets it to min(min_senders, live actors)) must reach the threshold at the stage.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

import numpy as np

from shared.robot.constants import CONTROL_DT

SCALE_TOL = 1e-6


@dataclass(frozen=True)
class CurriculumConfig:
    """Schedule and rule of the mass curriculum."""

    start_scale: float = 0.01
    """Mass scale of stage 0, as a fraction of Bob's real masses."""
    scale_step: float = 0.25
    """Scale added at each stage; the last stage is clamped to exactly 1.0."""
    first_threshold: float = 40.0
    """Episode length (in `unit`) that ends stage 0."""
    threshold_step: float = 10.0
    """Extra episode length (in `unit`) needed to end each further stage."""
    unit: Literal["steps", "seconds"] = "steps"
    """Unit of first_threshold and threshold_step."""
    control_dt: float = CONTROL_DT
    """Control step in seconds, to convert thresholds given in seconds into steps."""
    rule: Literal["longest", "percentile"] = "percentile"
    """longest: the paper's rule; percentile: a percentile of recent episodes must reach it."""
    percentile: float = 90.0
    """Percentile of recent episode lengths that must reach the threshold (percentile rule)."""
    window: int = 200
    """How many recent episodes at the current stage the percentile is taken over."""
    min_episodes: int = 20
    """Fewest episodes at the current stage before the percentile rule may fire."""
    min_senders: int = 2
    """Distinct actors whose episodes must reach the threshold (fewer if fewer are live)."""

    def __post_init__(self) -> None:
        checks = {
            "start_scale in (0, 1]": 0.0 < self.start_scale <= 1.0,
            "scale_step > 0": self.scale_step > 0.0,
            "thresholds > 0": self.first_threshold > 0.0 and self.threshold_step >= 0.0,
            "unit is steps or seconds": self.unit in ("steps", "seconds"),
            "control_dt > 0": self.control_dt > 0.0,
            "rule is longest or percentile": self.rule in ("longest", "percentile"),
            "percentile in (0, 100]": 0.0 < self.percentile <= 100.0,
            "1 <= min_episodes <= window": 1 <= self.min_episodes <= self.window,
        }
        broken = [name for name, ok in checks.items() if not ok]
        if broken:
            raise ValueError(f"invalid CurriculumConfig: {', '.join(broken)}")


def stage_scales(cfg: CurriculumConfig) -> tuple[float, ...]:
    """Return the mass scale of every stage, the last one exactly 1.0."""
    count = math.ceil((1.0 - cfg.start_scale) / cfg.scale_step - 1e-9)
    scales = [round(cfg.start_scale + k * cfg.scale_step, 9) for k in range(count)]
    return (*scales, 1.0)


def threshold_steps(cfg: CurriculumConfig) -> tuple[int, ...]:
    """Return the episode length in steps that ends each stage but the last."""
    to_steps = 1.0 / cfg.control_dt if cfg.unit == "seconds" else 1.0
    lengths = (
        (cfg.first_threshold + k * cfg.threshold_step) * to_steps
        for k in range(len(stage_scales(cfg)) - 1)
    )
    return tuple(math.ceil(length - 1e-6) for length in lengths)


@dataclass(frozen=True)
class CurriculumState:
    """What the curriculum announced, and the longest episode seen at the current stage."""

    version: int
    stage: int
    mass_scale: float
    best_length: int = 0

    def to_dict(self) -> dict[str, Any]:
        """Return the state as a JSON-able dict."""
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> CurriculumState:
        """Build a state from to_dict's output; raise ValueError if it is malformed."""
        try:
            state = CurriculumState(
                int(d["version"]), int(d["stage"]), float(d["mass_scale"]), int(d["best_length"])
            )
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"malformed curriculum state {d!r}") from err
        if state.version < 1 or state.stage < 0 or not 0.0 < state.mass_scale <= 1.0:
            raise ValueError(f"curriculum state out of range: {state}")
        return state


class Curriculum:
    """Feed episode lengths, get a new state each time the mass scale rises."""

    def __init__(self, config: CurriculumConfig, state: CurriculumState | None = None) -> None:
        self.config = config
        self._scales = stage_scales(config)
        self._thresholds = threshold_steps(config)
        first = CurriculumState(version=1, stage=0, mass_scale=self._scales[0])
        self._state = first if state is None else self._resume(state)
        self._window: deque[int] = deque(maxlen=config.window)
        self._reached_by: set[str] = set()
        self.required_senders = 1
        """Distinct senders that must reach the threshold; the service updates it."""

    def _resume(self, saved: CurriculumState) -> CurriculumState:
        """Map a saved state onto this schedule without lowering the announced scale."""
        stage = min(saved.stage, len(self._scales) - 1)
        while self._scales[stage] < saved.mass_scale - SCALE_TOL:
            stage += 1
        if stage == saved.stage and abs(self._scales[stage] - saved.mass_scale) <= SCALE_TOL:
            return saved
        return CurriculumState(saved.version + 1, stage, self._scales[stage])

    @property
    def state(self) -> CurriculumState:
        """Return the current state."""
        return self._state

    @property
    def threshold(self) -> int | None:
        """Return the episode length in steps that ends the current stage (None at the last)."""
        stage = self._state.stage
        return self._thresholds[stage] if stage < len(self._thresholds) else None

    def is_current(self, mass_scale: float) -> bool:
        """Return whether an episode at mass_scale counts for the current stage."""
        return abs(mass_scale - self._state.mass_scale) <= SCALE_TOL

    def observe(
        self, length_steps: int, mass_scale: float, sender: str = ""
    ) -> CurriculumState | None:
        """Record one episode of sender; return the new state if the stage rose, else None."""
        if not self.is_current(mass_scale):
            return None
        best = max(self._state.best_length, length_steps)
        self._state = replace(self._state, best_length=best)
        self._window.append(length_steps)
        if self.threshold is None:
            return None
        if length_steps >= self.threshold and len(self._reached_by) < 1024:
            self._reached_by.add(sender)
        if len(self._reached_by) < self.required_senders or not self._reached(self.threshold):
            return None
        return self._advance()

    def _reached(self, threshold: int) -> bool:
        if self.config.rule == "longest":
            return self._state.best_length >= threshold
        if len(self._window) < self.config.min_episodes:
            return False
        return float(np.percentile(np.asarray(self._window), self.config.percentile)) >= threshold

    def _advance(self) -> CurriculumState:
        stage = self._state.stage + 1
        self._state = CurriculumState(self._state.version + 1, stage, self._scales[stage])
        self._window.clear()
        self._reached_by.clear()
        return self._state
