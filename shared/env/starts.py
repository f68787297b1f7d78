"""Where episodes start: random state initialisation (RSI), uniform or weighted by failures.

Uniform RSI (DeepMimic, the paper) hands every start phase the same share of episodes, but not
of samples: a start that fails within 0.3 s adds 20 samples where one that lasts 10 s adds 600.
Failure-weighted RSI draws a share of the starts in proportion to each phase bin's recent fall
rate, so that the phases that fail get more of the episodes and the samples. Measured on the
jump (docs/results/jump.md): it did not teach the crouch starts that cap it near 0.75 in 28 M steps.
"""

from __future__ import annotations

import mujoco
import numpy as np

from shared.robot.model import foot_sphere_geoms

BINS = 20
"""Phase bins per motion."""
RATE = 0.05
"""Weight of one episode's outcome in its bin's running fall rate."""


class StartSampler:
    """Draw each episode's start as a fraction of its clip, and learn where starts fail.

    A `wrap` clip starts anywhere in its loop, a `none` clip in its first half (so that an
    episode has some of it left to play).
    """

    def __init__(self, looping: np.ndarray, weighting: float) -> None:
        """``looping`` [motions]: which clips wrap; ``weighting``: share of starts drawn by
        fall rate (0: the paper's uniform RSI)."""
        if not 0.0 <= weighting <= 1.0:
            raise ValueError(f"start_weighting must lie in [0, 1], got {weighting}")
        self.weighting = weighting
        self.top = np.where(looping, 1.0, 0.5)  # starts lie in [0, top) of each clip
        self.fall_rate = np.zeros((len(self.top), BINS))

    def draw(self, rng: np.random.Generator, motion: int) -> float:
        """Return a start fraction in [0, top) of motion's clip.

        Off, or before any fall, this is one uniform draw: the paper's RSI, draw for draw.
        """
        rates, top = self.fall_rate[motion], self.top[motion]
        if self.weighting == 0.0 or rates.sum() == 0.0 or rng.random() >= self.weighting:
            return rng.uniform(0.0, top)
        b = rng.choice(BINS, p=rates / rates.sum())
        return (b + rng.random()) / BINS * top

    def record(self, motion: int, fraction: float, fell: bool) -> None:
        """Fold one episode's outcome (did it fall?) into the fall rate of its start's bin
        (``fraction``: where in the clip it started); nothing to learn while weighting is 0."""
        if self.weighting == 0.0:
            return
        b = min(int(fraction / self.top[motion] * BINS), BINS - 1)
        self.fall_rate[motion, b] += RATE * (float(fell) - self.fall_rate[motion, b])


class FootLeveller:
    """Bend a reset pose's knees so that its feet rest on the floor instead of in it.

    Bob's ankles stop at -0.5 rad and his toes are held straight (they map to no DeepMimic
    joint), so in the jump's crouch, where the clip's ankle is past that stop, the retargeted
    pose puts the toes up to 5 cm into the floor. Lifting all of Bob out of it starts him on his
    toe tips with his pelvis 5 cm above the clip's, a state his own crouch never passes through.
    Bending each knee (a few Newton steps on the lowest sphere of its foot) lifts the foot to the
    floor and keeps the pelvis where the clip has it. Measured on the jump
    (docs/results/jump.md): with it, too, the crouch starts did not learn to take off in 12 M steps.
    """

    STEPS = 3
    """Newton steps per foot."""
    PROBE = 0.05
    """Finite-difference step of the knee angle (rad)."""
    MAX_BEND = 0.3
    """Most a knee is bent (rad); Bob is lifted out of whatever is left."""

    def __init__(self, model: mujoco.MjModel) -> None:
        """Find each leg's knee hinge, its range and the spheres of its foot and toes."""
        spheres = foot_sphere_geoms(model)
        self.legs = []
        for side in ("l", "r"):
            knee = model.joint(f"{side}Knee")
            below = {int(knee.bodyid[0])}
            for body in range(model.nbody):  # bodies are numbered parents first
                if model.body_parentid[body] in below:
                    below.add(body)
            feet = spheres[np.isin(model.geom_bodyid[spheres], list(below))]
            self.legs.append((int(knee.qposadr[0]), model.jnt_range[knee.id].copy(), feet))

    def level(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        """Bend the knees of data's pose (kinematics done) until no foot is in the floor."""
        bent = False
        for address, (lower, upper), feet in self.legs:
            upper = min(upper, data.qpos[address] + self.MAX_BEND)
            for _ in range(self.STEPS):
                depth = _lowest(model, data, feet)
                if depth >= 0.0:
                    break
                angle = data.qpos[address]
                data.qpos[address] = angle + self.PROBE
                mujoco.mj_kinematics(model, data)
                slope = (_lowest(model, data, feet) - depth) / self.PROBE
                step = -depth / slope if slope > 1e-3 else 0.0  # bending must raise the foot
                data.qpos[address] = np.clip(angle + step, lower, upper)
                mujoco.mj_kinematics(model, data)
                bent = True
        return bent


def _lowest(model: mujoco.MjModel, data: mujoco.MjData, spheres: np.ndarray) -> float:
    """Return the height of the lowest point of ``spheres`` above the floor (negative: in it)."""
    return float((data.geom_xpos[spheres, 2] - model.geom_size[spheres, 0]).min())
