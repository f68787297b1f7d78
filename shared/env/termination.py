"""When an episode ends: a fall (early termination), a `none` clip's end, or the time limit.

Each condition is a small function over the batch that returns one boolean per environment;
`Terminations` holds a config's limits and the model's fall spheres and combines them.
"""

from __future__ import annotations

import mujoco
import numpy as np

from shared.env.config import TerminationConfig
from shared.env.state import SimState
from shared.robot.model import ankle_sphere_geoms, foot_body_ids


def collision_spheres(model: mujoco.MjModel) -> np.ndarray:
    """Return the geoms of the `.rbs` collision spheres (geom group 3)."""
    return np.flatnonzero(model.geom_group == 3)


def fall_heights(model: mujoco.MjModel, ankle_contact_falls: bool) -> np.ndarray:
    """Return per geom the centre height at or below which it touches the floor: a fall.

    The radius of every collision sphere but the feet's (and the ankles', unless
    ``ankle_contact_falls``); -inf for the geoms that never end an episode.
    """
    feet = np.zeros(model.nbody, dtype=bool)
    feet[foot_body_ids(model)] = True
    spheres = collision_spheres(model)
    falling = spheres[~feet[model.geom_bodyid[spheres]]]
    if not ankle_contact_falls:
        falling = np.setdiff1d(falling, ankle_sphere_geoms(model))
    heights = np.full(model.ngeom, -np.inf)
    heights[falling] = model.geom_size[falling, 0]
    return heights


def root_below(sim: SimState, height: float) -> np.ndarray:
    """Return where the pelvis is lower than ``height`` (m)."""
    return sim.qpos[:, 2] < height


def far_from_reference(body_error: np.ndarray, distance: float) -> np.ndarray:
    """Return where the mean body distance to the reference exceeds ``distance`` (m)."""
    return body_error > distance


def tilted(relative: np.ndarray, min_cos: float) -> np.ndarray:
    """Return where the pelvis' up axis is further than acos(min_cos) from the reference's.

    ``relative``: the pelvis rotation relative to the reference's, q_ref^-1 q [N, 4].
    """
    # The cosine between the two up axes is the zz entry of the relative rotation matrix.
    x, y = relative[:, 1], relative[:, 2]
    return 1.0 - 2.0 * (x * x + y * y) < min_cos


def touches_floor(sim: SimState, fall_height: np.ndarray) -> np.ndarray:
    """Return where a falling sphere touches the floor (it reaches z = 0 exactly then)."""
    return np.any(sim.geom_height <= fall_height, axis=1)


def clip_ended(times: np.ndarray, durations: np.ndarray, looping: np.ndarray) -> np.ndarray:
    """Return where a `none` clip has played to its end (t >= T: phase 1), per row."""
    if looping.all():
        return np.zeros(len(times), dtype=bool)
    return ~looping & (times >= durations)


FALL_CAUSES = ("pelvis_low", "far_from_reference", "tilted", "floor_contact")
"""Why an episode ends early, in the order `Terminations.causes` tests them."""


def fell_by(causes: dict[str, np.ndarray]) -> np.ndarray:
    """Return where any of ``causes`` holds."""
    return np.logical_or.reduce(list(causes.values()))


class Terminations:
    """A config's fall conditions and time limit over the batch."""

    def __init__(self, config: TerminationConfig, model: mujoco.MjModel, control_dt: float):
        """Resolve the limits of ``config`` for a model stepped every ``control_dt``."""
        self.config = config
        self.fall_height = fall_heights(model, config.ankle_contact_falls)
        self.min_tilt_cos = float(np.cos(config.max_tilt_rad))
        self.control_dt = control_dt
        self.max_steps = self._steps(config.episode_seconds)

    def _steps(self, seconds: float) -> int:
        """Return ``seconds`` in whole control steps, at least one."""
        return max(1, int(round(seconds / self.control_dt)))

    def set_env_steps(self, env_steps: float) -> None:
        """Set the time limit to the episode-length curriculum's after ``env_steps`` steps of
        training (`TerminationConfig.time_limit`); off, it stays the config's."""
        self.max_steps = self._steps(self.config.time_limit(env_steps))

    def causes(
        self, sim: SimState, relative: np.ndarray, body_error: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Return, per cause of an early end (FALL_CAUSES), where it holds.

        ``relative``: the pelvis rotation relative to the reference's, q_ref^-1 q.
        """
        cfg = self.config
        causes = {
            "pelvis_low": root_below(sim, cfg.min_root_height),
            "far_from_reference": far_from_reference(body_error, cfg.max_body_error_m),
            "tilted": tilted(relative, self.min_tilt_cos),
        }
        if cfg.fall_contact:
            causes["floor_contact"] = touches_floor(sim, self.fall_height)
        return causes

    def fell(self, sim: SimState, relative: np.ndarray, body_error: np.ndarray) -> np.ndarray:
        """Return where the episode ends early: too low, too far, tilted or on the ground."""
        return fell_by(self.causes(sim, relative, body_error))

    def timed_out(self, steps: np.ndarray) -> np.ndarray:
        """Return where an episode has reached the time limit (truncation)."""
        return steps >= self.max_steps
