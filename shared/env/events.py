"""Perturbation events: pushes on the pelvis and observation noise (`PerturbationConfig`).

Events draw from the environment's one generator in a fixed order (random pushes before the
physics, noise on each observation as it is built), so the same seed gives the same pushes.
A push lives in the episode state (`push_force`, `push_left`), so random and evaluation pushes
go through the same `push` and `apply_pushes`. `PushSampler` (``push_weighting`` > 0) draws
random pushes' directions toward those that have been failing, as failure-weighted starts do for
start phases.
"""

from __future__ import annotations

import numpy as np

from shared.env.config import PerturbationConfig
from shared.env.state import EpisodeState

PHASE_BINS = 10
"""Clip-phase bins of a push's start (a walk cycle in tenths)."""
DIRECTION_BINS = 8
"""Direction bins of a push from Bob's heading (45 degrees each; bin 0 straight ahead)."""
PUSH_OUTCOME_SECONDS = 1.5
"""A push failed when its episode ended by a fall within this long of its start (the pushed
walk's evaluation failures come 0.6-1.15 s after the push)."""
RATE = 0.02
"""Weight of one push's outcome in its cell's running fall rate."""


class PushSampler:
    """Draw random pushes' directions, toward those that fail, and learn which ones fail.

    A cell is (motion, phase bin at the push's start, direction bin from Bob's heading); its
    fall rate is a running mean over the pushes that started in it. A push that another push
    follows within PUSH_OUTCOME_SECONDS, or whose episode ends by time or clip, is not counted.
    """

    def __init__(self, motions: int, num_envs: int, weighting: float, control_dt: float):
        """``weighting``: share of pushes drawn by fall rate (0: uniform, nothing learnt)."""
        self.weighting = weighting
        self.fall_rate = np.zeros((motions, PHASE_BINS, DIRECTION_BINS))
        self.window = max(1, int(round(PUSH_OUTCOME_SECONDS / control_dt)))
        self.pending = np.full((num_envs, 3), -1)  # each env's (motion, phase, direction) cell
        self.age = np.zeros(num_envs, dtype=int)  # control steps since its push started
        self._motion = np.zeros(num_envs, dtype=int)
        self._phase = np.zeros(num_envs)
        self._heading = np.zeros(num_envs)

    def observe(self, motion: np.ndarray, phase: np.ndarray, heading: np.ndarray) -> None:
        """Set each environment's motion, clip phase and heading (rad) for this step's draws."""
        self._motion, self._phase, self._heading = motion, phase, heading

    def direction(self, rng: np.random.Generator, i: int) -> float:
        """Return the world direction (rad) of a push starting now on environment ``i``.

        Off, this is one uniform draw, draw for draw the unweighted pushes."""
        if self.weighting == 0.0:
            return rng.uniform(0, 2 * np.pi)
        motion, phase = self._motion[i], min(int(self._phase[i] * PHASE_BINS), PHASE_BINS - 1)
        rates = self.fall_rate[motion, phase]
        if rates.sum() == 0.0 or rng.random() >= self.weighting:
            relative = rng.uniform(0, 2 * np.pi)
        else:
            relative = rng.choice(DIRECTION_BINS, p=rates / rates.sum()) + rng.random()
            relative *= 2 * np.pi / DIRECTION_BINS
        direction = min(int(relative / (2 * np.pi) * DIRECTION_BINS), DIRECTION_BINS - 1)
        self.pending[i] = motion, phase, direction
        self.age[i] = 0
        return self._heading[i] + relative

    def settle(self, fell: np.ndarray, ended: np.ndarray) -> None:
        """Count this step's outcomes: a fall within the window fails its push, a window that
        ran out passes it; an episode ``ended`` otherwise (time, clip) drops its push."""
        if self.weighting == 0.0:
            return
        waiting = self.pending[:, 0] >= 0
        self.age[waiting] += 1
        failed = waiting & fell
        passed = waiting & ~fell & ~ended & (self.age >= self.window)
        for rows, outcome in ((failed, 1.0), (passed, 0.0)):
            for m, p, d in self.pending[rows]:
                self.fall_rate[m, p, d] += RATE * (outcome - self.fall_rate[m, p, d])
        self.pending[waiting & (fell | ended | passed)] = -1


def push(state: EpisodeState, rows: np.ndarray, force: np.ndarray, steps: int) -> None:
    """Push the pelvis of environments ``rows`` with horizontal ``force`` [len(rows), 2] (N)
    for the next ``steps`` control steps."""
    state.push_force[rows] = force
    state.push_left[rows] = steps


def start_random_pushes(
    rng: np.random.Generator,
    state: EpisodeState,
    config: PerturbationConfig,
    control_dt: float,
    sampler: PushSampler,
) -> None:
    """Start a push on each environment not being pushed with probability dt / interval.

    Pushes then come about once per ``push_interval_seconds``, each in a direction that
    ``sampler`` draws (uniform unless push_weighting) with a force uniform in [push_force_min,
    push_force], for ``push_seconds``; none while push_force is 0.
    """
    if config.push_force <= 0:
        return
    idle = state.push_left == 0
    start = idle & (rng.random(len(idle)) < control_dt / config.push_interval_seconds)
    for i in np.flatnonzero(start):
        angle = sampler.direction(rng, i)
        force = rng.uniform(config.push_force_min, config.push_force) * np.array(
            [np.cos(angle), np.sin(angle)]
        )
        push(state, np.array([i]), force, max(1, int(round(config.push_seconds / control_dt))))


class PushSchedule:
    """Random pushes drawn one ahead (``critic_sees_next_push``): each environment holds its next
    push, force and idle steps still to wait, so that the critic can be shown it.

    The same process as `start_random_pushes`': an idle step starts a push with probability
    dt / push_interval_seconds, so the idle steps before one are geometric; each force uniform
    in [push_force_min, push_force], its direction uniform. Its draws differ from that
    function's, so the same seed gives other pushes than with the schedule off.
    """

    def __init__(self, num_envs: int):
        self.wait = np.zeros(num_envs, dtype=int)  # idle steps until the next push starts
        self.force = np.zeros((num_envs, 2))  # the next push's force in the world (N)

    def draw(
        self,
        rng: np.random.Generator,
        rows: np.ndarray,
        config: PerturbationConfig,
        control_dt: float,
    ) -> None:
        """Draw the next push of environments ``rows`` (none while push_force is 0)."""
        if config.push_force <= 0 or not len(rows):
            return
        self.wait[rows] = rng.geometric(control_dt / config.push_interval_seconds, len(rows))
        magnitude = rng.uniform(config.push_force_min, config.push_force, len(rows))
        angle = rng.uniform(0.0, 2.0 * np.pi, len(rows))
        self.force[rows] = magnitude[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)

    def start_due(
        self,
        rng: np.random.Generator,
        state: EpisodeState,
        config: PerturbationConfig,
        control_dt: float,
    ) -> None:
        """Count one idle step down on every idle environment, start the pushes that are due
        and draw the ones after them."""
        if config.push_force <= 0:
            return
        idle = state.push_left == 0
        self.wait[idle] -= 1
        due = np.flatnonzero(idle & (self.wait <= 0))
        if len(due):
            push(state, due, self.force[due], max(1, int(round(config.push_seconds / control_dt))))
            self.draw(rng, due, config, control_dt)

    def seconds_to_next(self, state: EpisodeState, control_dt: float) -> np.ndarray:
        """Return each environment's seconds before its next push starts acting [N]."""
        return (state.push_left + self.wait) * control_dt


def apply_pushes(pelvis_forces: np.ndarray, state: EpisodeState, pushed: np.ndarray) -> np.ndarray:
    """Set each pelvis' push force for the coming step (zero where none is under way), count
    the pushes down, and return the rows whose force is now set.

    ``pelvis_forces``: the pelvis' horizontal applied force of every environment [N, 2], a
    view into the physics' state (the batch's ``xfrc_applied[:, 1, :2]``); ``pushed``: the
    rows the last call set a force on. Only rows pushed now or then are written: the others
    hold zero already.
    """
    pushing = state.push_left > 0
    written = pushing | pushed
    if not written.any():
        return pushing
    for i in np.flatnonzero(written):
        pelvis_forces[i][:] = state.push_force[i] if pushing[i] else 0.0
    state.push_left = np.maximum(state.push_left - 1, 0)
    return pushing


def add_observation_noise(rng: np.random.Generator, obs: np.ndarray, std: float) -> None:
    """Add Gaussian noise N(0, std^2) to observations [N, D] in place; none while std is 0."""
    if std > 0:
        obs += rng.normal(0.0, std, obs.shape).astype(np.float32)
