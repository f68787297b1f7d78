"""Bob's left-right mirror: of his joints, of the policy's observation, of its actions.

The mirror reflects the world through Bob's sagittal plane (y -> -y in his heading frame). A
hinge about its body's y axis (pitch) keeps its angle under it and takes its mate's place
(lKnee <-> rKnee); a hinge about x (roll) or z (yaw) changes sign: R Rot(a, t) R = Rot(-R a, t)
for the reflection R = diag(1, -1, 1). Bob's frames are all aligned with the world at rest,
so each joint's axis tells its sign, and its name its mate (the back and neck are their own).

A walk or run mirrored is the same gait half a cycle later, so its mirrored observation is
taken at phase phi + 1/2 (Yu et al. 2018, "Learning Symmetric and Low-Energy Locomotion"); a
jump or a backflip, two-footed, is its own mirror at the same phase. Each clip gets the shift,
0 or 1/2, that maps it closest onto itself (`mirror_shift`), and a clip that no shift maps
near itself (a spin kick, a cartwheel, a one-handed punch) has no mirror. The clips are only
nearly symmetric (the walk's shoulder torsions differ most: Bob's right one is clamped at its
range, the left is not), so joint angles and velocities are mirrored about the reference,
q' = ref(phi + shift) + M (q - ref(phi)): a Bob on his reference maps onto the reference at
the shifted phase, not beside it. Residual actions, offsets from the reference pose, mirror as
joint offsets do.

`PolicyMirror` holds the maps for one environment configuration as torch operations on a
batch of raw observations and actions; PPO's symmetry term (`PPOConfig.mirror_coef`) asks
mu(s) = M_a mu(M_s s), or under `mirror_feedback` the same of mu(s) - mu(s on its reference),
the policy's answer to a deviation alone (`PolicyMirror.on_reference`).
"""

from __future__ import annotations

from functools import cache

import numpy as np
import torch
from torch import Tensor

from shared.env.config import EnvConfig
from shared.env.observation import (
    COMMAND_DIM,
    FOOT_DIM,
    FOOT_PARTS,
    HISTORY_DIM,
    PHASE_DIM,
    STATE_DIM,
    build_observation,
)
from shared.env.reference import references_for
from shared.motion.retarget import Reference
from shared.robot.model import joint_table, load_model

PHASE_BINS = 512
"""Reference rows per cycle in the mirror's tables (lerped between; 2.5 ms apart on the walk)."""
FLIP_HEADING = np.array([1.0, -1.0, 1.0])
"""A vector in the heading frame, mirrored: forward and up stay, left turns right."""
FLIP_AXIAL = np.array([-1.0, 1.0, -1.0])
"""An axial vector (angular velocity, rotation vector), mirrored: pitch stays, roll and yaw turn."""
JOINTS, JOINT_VELOCITIES = slice(6, 50), slice(56, 100)
"""The observation's joint angles and velocities (`shared.env.observation`)."""
PHASE = slice(STATE_DIM, STATE_DIM + PHASE_DIM)
MAX_ASYMMETRY = 0.15
"""Mean distance (rad) over the driven joints and one cycle between a clip mirrored and itself
at the shifted phase above which it has no mirror: the walk is 0.06 off at 1/2, the run 0.10,
the jump 0.11 and the backflip 0.09 at 0; the spin kick 0.49 and the cartwheel 0.32 at best."""


class MirrorUnsupported(ValueError):
    """The configuration has no mirror: a clip is far from its own mirror image, its actions
    are not residual, or some of its inputs are not mapped."""


def mate(name: str) -> str:
    """Return the name of a joint's (or body's) mirror image: lKnee <-> rKnee; the spine's
    are their own."""
    side, rest = name[:1], name[1:]
    if side in ("l", "r") and rest[:1].isupper():
        return ("r" if side == "l" else "l") + rest
    return name


FOOT_MATES = np.array([FOOT_PARTS.index(mate(name)) for name in FOOT_PARTS])
"""Where each foot-height input's mirror reads: the left foot's is the right foot's."""


def clip_mismatch(reference: Reference, shift: float) -> np.ndarray:
    """Return |M q(phi) - q(phi + shift)| [PHASE_BINS, 44] over one cycle of a clip: how far its
    plain joint mirror lies from itself at the shifted phase, per joint (rad)."""
    index, sign = joint_mirror()
    phases = np.arange(PHASE_BINS) / PHASE_BINS
    angles = reference.at(phases * reference.duration)[0][:, 7:]
    mirrored = np.empty_like(angles)
    mirrored[:, index] = angles * sign
    return np.abs(mirrored - reference.at((phases + shift) * reference.duration)[0][:, 7:])


def mirror_shift(reference: Reference) -> tuple[float, float]:
    """Return the phase shift (0, or 1/2 for a looping clip) that maps a clip's mirror closest
    onto itself, and the mean distance (rad) left over its driven joints."""
    driven = joint_table().driven
    shifts = (0.0, 0.5) if reference.loop == "wrap" else (0.0,)
    distance = {s: float(clip_mismatch(reference, s)[:, driven].mean()) for s in shifts}
    best = min(distance, key=distance.get)
    return best, distance[best]


@cache
def joint_mirror() -> tuple[np.ndarray, np.ndarray]:
    """Return (mate index, sign) of Bob's 44 hinges in MJCF order, read-only: the mirrored
    pose has q'[mate[i]] = sign[i] q[i]. Raise ValueError if the model is not mirror symmetric
    (a mate on another axis or at an unmirrored place)."""
    model = load_model()
    names = list(joint_table().names)
    index = np.array([names.index(mate(name)) for name in names])
    axes = np.array([model.joint(name).axis for name in names])
    if not (np.abs(axes) == np.eye(3)[np.abs(axes).argmax(1)]).all():
        raise ValueError("a hinge of Bob's is not on one of its body's axes")
    sign = np.where(axes[:, 1] != 0.0, 1.0, -1.0)
    for i, name in enumerate(names):
        other = names[index[i]]
        body, mate_body = model.joint(name).bodyid[0], model.joint(other).bodyid[0]
        if not np.allclose(model.body_pos[body] * FLIP_HEADING, model.body_pos[mate_body]):
            raise ValueError(f"{name} and {other} are not placed as mirror images")
        if not np.array_equal(axes[index[i]], axes[i]):
            raise ValueError(f"{name} and {other} turn about different axes")
    index.flags.writeable = sign.flags.writeable = False
    return index, sign


class PolicyMirror:
    """The mirror of an environment's policy inputs and of its residual actions, in torch."""

    def __init__(self, config: EnvConfig) -> None:
        """Build the maps; raise MirrorUnsupported where the configuration has none."""
        if config.action_mode != "residual":
            raise MirrorUnsupported(
                "the mirror maps residual actions (offsets from the reference): "
                f"action_mode is {config.action_mode!r}"
            )
        if config.future_frames:
            raise MirrorUnsupported("the mirror does not map future_frames' inputs yet")
        references = references_for(config)
        shifts, distances = zip(*(mirror_shift(r) for r in references), strict=True)
        far = [
            f"{r.motion} ({d:.2f})"
            for r, d in zip(references, distances, strict=True)
            if d > MAX_ASYMMETRY
        ]
        if far:
            raise MirrorUnsupported(
                f"no phase maps these clips' mirror near themselves (mean rad off, at most "
                f"{MAX_ASYMMETRY}): {', '.join(far)}"
            )
        self.shifts = torch.tensor(shifts)
        self.asymmetry = dict(zip(config.motions, distances, strict=True))
        """Each clip's mean distance (rad) from its mirror at its shift (`mirror_shift`)."""
        self._phase_sign = 1.0 - 4.0 * self.shifts  # (sin, cos) half a turn on: negated
        table = joint_table()
        index, sign = joint_mirror()
        self.joint_index = torch.tensor(index)
        self.joint_sign = torch.tensor(sign, dtype=torch.float32)
        driven = table.driven
        self.action_index = torch.as_tensor(np.searchsorted(driven, index[driven]))
        half = 0.5 * (table.upper - table.lower)[driven]
        # a'[mate] = sign a half / half[mate]: the same joint offset in the mate's action units
        self.action_scale = torch.as_tensor(
            sign[driven] * half / half[self.action_index.numpy()], dtype=torch.float32
        )
        # per motion, per phase bin (one more row closes the cycle): joint angles, velocities
        phases = np.arange(PHASE_BINS + 1) / PHASE_BINS
        self.angles = torch.as_tensor(
            np.stack([r.at(phases * r.duration)[0][:, 7:] for r in references]),
            dtype=torch.float32,
        )
        self.velocities = torch.as_tensor(
            np.stack([r.at(phases * r.duration)[1][:, 6:] for r in references]),
            dtype=torch.float32,
        )
        # Bob on his reference: the observation's state columns at each bin (for the feedback
        # term, `on_reference`)
        self.reference_states = torch.as_tensor(
            np.stack([_reference_states(r, phases) for r in references]), dtype=torch.float32
        )
        self.motions = len(references)
        self.commands = config.commands.enabled
        self.history_steps = len(config.velocity_history)
        self.feet = config.foot_heights

    def __str__(self) -> str:
        """Each clip's shift and distance from its mirror, for the learner's log."""
        return ", ".join(
            f"{motion} at phase shift {shift:g}, {distance:.3f} rad off"
            for (motion, distance), shift in zip(
                self.asymmetry.items(), self.shifts.tolist(), strict=True
            )
        )

    def _motion(self, obs: Tensor) -> Tensor:
        """Return each row's motion index (from the skill one-hot; 0 for a single clip)."""
        if self.motions == 1:
            return obs.new_zeros(len(obs), dtype=torch.long)
        start = STATE_DIM + PHASE_DIM + (COMMAND_DIM if self.commands else 0)
        return obs[:, start : start + self.motions].argmax(1)

    def actions(self, actions: Tensor) -> Tensor:
        """Return the mirrored residual actions [..., 26] (actuator order)."""
        mirrored = torch.empty_like(actions)
        mirrored[..., self.action_index] = actions * self.action_scale.to(actions.device)
        return mirrored

    def on_reference(self, obs: Tensor) -> Tensor:
        """Return the inputs [B, D] with Bob's state replaced by his reference's at the same
        phase (the phase, commands, skill and history as they are)."""
        out = obs.clone()
        out[:, :STATE_DIM] = _lerp(
            self.reference_states.to(obs.device), self._motion(obs), _phase(obs)
        )
        return out

    def observations(self, obs: Tensor) -> Tensor:
        """Return the mirrored policy inputs [B, D] of raw observations [B, D] (D: the policy's
        inputs; the critic's own, if given, are left as they are)."""
        out = obs.clone()
        flip_heading = obs.new_tensor(FLIP_HEADING)
        flip_axial = obs.new_tensor(FLIP_AXIAL)
        out[:, 0:3] = obs[:, 0:3] * flip_heading  # reference offset (x, y), height
        out[:, 3:6] = obs[:, 3:6] * flip_axial  # rotation relative to the reference
        out[:, 50:53] = obs[:, 50:53] * flip_heading
        out[:, 53:56] = obs[:, 53:56] * flip_axial
        phi = _phase(obs)
        dim = STATE_DIM + PHASE_DIM
        if self.commands:  # speed stays; the goal heading relative to Bob's turns
            out[:, dim + 2] = -obs[:, dim + 2]
            dim += COMMAND_DIM
        motion = self._motion(obs)  # the one-hot stays: a mirrored walk is a walk
        dim += self.motions if self.motions > 1 else 0
        for _ in range(self.history_steps):
            out[:, dim : dim + 3] = obs[:, dim : dim + 3] * flip_heading
            out[:, dim + 3 : dim + 6] = obs[:, dim + 3 : dim + 6] * flip_axial
            dim += HISTORY_DIM
        if self.feet:  # the left foot's and toes' heights are the mirror's right ones
            out[:, dim : dim + FOOT_DIM] = obs[:, dim + FOOT_MATES]
            dim += FOOT_DIM
        shift = self.shifts.to(obs.device)[motion]
        later = torch.remainder(phi + shift, 1.0)
        for columns, table in ((JOINTS, self.angles), (JOINT_VELOCITIES, self.velocities)):
            table = table.to(obs.device)
            now, then = _lerp(table, motion, phi), _lerp(table, motion, later)
            offset = (obs[:, columns] - now) * self.joint_sign
            out[:, columns] = then + offset[:, self.joint_index]  # the mate's offset, mirrored
        out[:, PHASE] = obs[:, PHASE] * self._phase_sign.to(obs.device)[motion, None]
        return out


def _phase(obs: Tensor) -> Tensor:
    """Return each row's clip phase in [0, 1) from its (sin, cos) columns."""
    return torch.remainder(
        torch.atan2(obs[:, PHASE][:, 0], obs[:, PHASE][:, 1]) / (2 * torch.pi), 1.0
    )


def _reference_states(reference: Reference, phases: np.ndarray) -> np.ndarray:
    """Return the observation's state columns [K, 100] of a Bob exactly on his reference."""
    qpos, qvel, _ = reference.at(phases * reference.duration)
    return build_observation(qpos, qvel, qpos, phases, None, None)[:, :STATE_DIM]


def _lerp(table: Tensor, motion: Tensor, phi: Tensor) -> Tensor:
    """Return each row's reference columns at its motion and phase [B, C] from table [M, K+1, C]."""
    position = phi * PHASE_BINS
    low = position.floor().long().clamp(max=PHASE_BINS - 1)
    frac = (position - low)[:, None]
    return table[motion, low] * (1.0 - frac) + table[motion, low + 1] * frac
