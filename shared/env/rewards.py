"""The imitation reward (paper eq. 2-5, 12-13): term formulas, the reward table, tracking errors.

The formulas (`pose_reward`, `velocity_reward`, ...) are small pure functions over arrays whose
first axis is the batch; each returns one value per row. A *term* feeds one formula from the
step: ``f(inputs: RewardInputs, scale: float) -> [N]``, reading Bob (``inputs.sim``), the
reference at the same time (``inputs.ref``), the episode's command (``inputs.episode``) and the
model's index tables (``inputs.tables``). `REWARD_TERMS` names every term with the `RewardConfig`
fields of its weight and scale and when it is on; `RewardTable` keeps the terms a config turns
on, and the environment reports each in ``info`` under its name and sums them,
r = sum_i w_i r_i in table order.

How to add a term, e.g. one that keeps the pelvis at the reference's height:

1. its function here::

       def pelvis_height_term(inputs: RewardInputs, scale: float) -> np.ndarray:
           "Return r_h = exp(-scale * (z_ref - z)^2) of the pelvis, world frame."
           dz = inputs.ref.qpos[:, 2] - inputs.sim.qpos[:, 2]
           return np.exp(-scale * dz * dz)

2. its entry in `REWARD_TERMS`, with its weight and scale fields in `RewardConfig`
   (shared/env/config.py, ``pelvis_height_weight: float = 0.0`` and ``pelvis_height_scale``)::

       "reward_pelvis_height": RewardTerm(
           pelvis_height_term, "pelvis_height_weight", "pelvis_height_scale", when=weighted
       ),

``when=weighted`` leaves a term out of the reward and ``info`` while its weight is 0, so configs
that do not weigh it step exactly as before.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np

from shared.env.config import EnvConfig
from shared.env.state import EpisodeState, ReferenceSample, SimState
from shared.motion import quat
from shared.robot.constants import DM_JOINT_OF, REVOLUTE_JOINTS, SPHERICAL_CHAINS
from shared.robot.model import joint_table

EFFECTORS = ("lHand", "rHand", "lFoot", "rFoot")
"""The end-effector term's bodies."""

_COS_SIN_SHIFT = np.array([0.5 * np.pi, 0.0])

FEET = ("lFoot", "rFoot")
"""The capture term's support: the mean of the two feet."""

RETURN_SECONDS = 0.5
"""The return term's time to take back an offset: a 0.3 m offset asks for 0.6 m/s toward the
reference on top of its velocity (a 300 N, 0.2 s push gives Bob 0.83 m/s)."""


@dataclass(frozen=True)
class JointGroups:
    """Bob's hinges grouped as the DeepMimic joints they reproduce, for the pose term."""

    chain_columns: np.ndarray  # [8, 3] hinge indices per chain; index 44 is a zero pad column
    chain_axes: np.ndarray  # [8, 3, 3] hinge axes per chain (pad axis for the 2-hinge ankles)
    revolute_columns: np.ndarray  # [4] knees and elbows
    chain_basis: np.ndarray  # [8, 8, 4] see chain_quaternions
    chain_bodies: np.ndarray  # [8, 2] body before each chain's first hinge, body of its last


def joint_groups(model: mujoco.MjModel) -> JointGroups:
    """Build the chain tables of Table 1 from the model."""
    names = joint_table().names
    pad = len(names)
    columns, axes, bodies = [], [], []
    for chain in SPHERICAL_CHAINS.values():
        first, last = (model.jnt_bodyid[model.joint(n).id] for n in (chain[0], chain[-1]))
        bodies.append((model.body_parentid[first], last))
        chain_axes = [model.joint(n).axis.copy() for n in chain]
        index = [names.index(n) for n in chain]
        if len(chain) == 2:
            chain_axes.append(np.cross(chain_axes[0], chain_axes[1]))
            index.append(pad)
        columns.append(index)
        axes.append(chain_axes)
    revolute = [names.index(n) for n in REVOLUTE_JOINTS.values()]
    axes = np.array(axes)
    return JointGroups(
        np.array(columns), axes, np.array(revolute), _chain_basis(axes), np.array(bodies)
    )


def _chain_basis(axes: np.ndarray) -> np.ndarray:
    """Return the 8 quaternions B[c, m] that expand each chain's product (see below)."""
    basis = np.empty((len(axes), 8, 4))
    for c, chain in enumerate(axes):
        # Hinge k is cos(t_k/2) * 1 + sin(t_k/2) * (0, axis_k): pick one factor per hinge.
        factors = [(np.array([1.0, 0.0, 0.0, 0.0]), np.r_[0.0, axis]) for axis in chain]
        for m, picks in enumerate(itertools.product((0, 1), repeat=3)):
            first, second, third = (factors[k][p] for k, p in enumerate(picks))
            basis[c, m] = quat.mul(quat.mul(first, second), third)
    return basis


def chain_quaternions(groups: JointGroups, hinges: np.ndarray) -> np.ndarray:
    """Compose each chain's hinge rotations into one quaternion per chain: [N, 8, 4].

    q1 q2 q3 with q_k = c_k + s_k (0, a_k) expands into 8 products c/s x c/s x c/s, each times
    a constant quaternion of the chain: one matmul instead of two quaternion products.
    """
    # cos(t/2) = sin(t/2 + pi/2): one sine gives both factors of every hinge; the pad
    # column (index -1 of the padded angles, always 0) gives cos 1, sin 0.
    padded = np.concatenate([hinges, np.zeros((len(hinges), 1))], axis=1)
    f = np.sin(0.5 * padded[:, groups.chain_columns, None] + _COS_SIN_SHIFT)  # [N, 8, 3, 2]
    terms = (f[:, :, 0, :, None] * f[:, :, 1, None, :]).reshape(len(hinges), -1, 4, 1)
    terms = terms * f[:, :, 2, None, :]  # [N, 8, 4, 2]: in itertools.product order
    return (terms.reshape(len(hinges), -1, 1, 8) @ groups.chain_basis)[:, :, 0]


def body_chain_quaternions(groups: JointGroups, body_quat: np.ndarray) -> np.ndarray:
    """Return each chain's rotation [N, 8, 4] from MuJoCo's world body orientations [N, nbody, 4].

    Bob's bodies have no rest rotation and each chain's hinges are the only joints between its
    two bodies, so this equals `chain_quaternions` of the hinge angles, with no trigonometry.
    """
    ends = body_quat[:, groups.chain_bodies]  # [N, 8, 2, 4]
    return quat.conj_mul(ends[:, :, 0], ends[:, :, 1])


def joint_rotation_errors(
    groups: JointGroups,
    hinges: np.ndarray,
    ref_hinges: np.ndarray,
    root_quat: np.ndarray,
    ref_root_quat: np.ndarray,
    include_root: bool = True,
    chains: np.ndarray | None = None,
    ref_chains: np.ndarray | None = None,
) -> np.ndarray:
    """Return the rotation angle of q_ref (-) q per DeepMimic joint (axis-angle magnitude).

    ``chains``, ``ref_chains``: the chain rotations of each side when already known (from
    `body_chain_quaternions` or an earlier `chain_quaternions`).
    """
    if chains is None:
        chains = chain_quaternions(groups, hinges)
    if ref_chains is None:
        ref_chains = chain_quaternions(groups, ref_hinges)
    # |q_ref . q| is the cosine of half the angle of q_ref (-) q = q_ref q^-1.
    cos_half = np.einsum("ncj,ncj->nc", chains, ref_chains)
    if include_root:  # the root orientation as a ninth spherical joint
        root = np.einsum("nj,nj->n", root_quat, ref_root_quat)
        cos_half = np.concatenate([cos_half, root[:, None]], axis=1)
    spherical = 2.0 * np.arccos(np.minimum(np.abs(cos_half), 1.0))
    revolute = hinges[:, groups.revolute_columns] - ref_hinges[:, groups.revolute_columns]
    return np.concatenate([spherical, np.abs(revolute)], axis=1)


def pose_reward(
    rotation_errors: np.ndarray, scale: float, weights: np.ndarray | None = None
) -> np.ndarray:
    """r_p = exp(-scale * sum_j w_j |q_ref_j (-) q_j|^2) (eq. 2: every w_j 1, as without
    ``weights``)."""
    return np.exp(-scale * _weighted_squares(rotation_errors, weights))


def velocity_reward(
    velocity: np.ndarray, ref_velocity: np.ndarray, scale: float, weights: np.ndarray | None = None
) -> np.ndarray:
    """r_v = exp(-scale * sum_j w_j |qdot_ref_j - qdot_j|^2) (eq. 3: every w_j 1, as without
    ``weights``)."""
    return np.exp(-scale * _weighted_squares(ref_velocity - velocity, weights))


def com_reward(com: np.ndarray, ref_com: np.ndarray, scale: float) -> np.ndarray:
    """r_c = exp(-scale * |p_ref_c - p_c|^2), world frame (eq. 4)."""
    return np.exp(-scale * _sum_squares(ref_com - com))


def end_effector_reward(
    effectors: np.ndarray, ref_effectors: np.ndarray, scale: float
) -> np.ndarray:
    """r_e = exp(-scale * sum_e |p_ref_e - p_e|^2), positions relative to the pelvis."""
    return np.exp(-scale * np.sum((ref_effectors - effectors) ** 2, axis=(1, 2)))


def return_reward(
    velocity: np.ndarray,
    ref_velocity: np.ndarray,
    offset: np.ndarray,
    scale: float,
    seconds: float = RETURN_SECONDS,
) -> np.ndarray:
    """r_return = exp(-scale * |v_ref + offset / seconds - v|^2), offset = p_ref - p."""
    return np.exp(-scale * _sum_squares(ref_velocity + offset / seconds - velocity))


def capture_reward(
    pelvis: np.ndarray,
    velocity: np.ndarray,
    feet: np.ndarray,
    ref_pelvis: np.ndarray,
    ref_velocity: np.ndarray,
    ref_feet: np.ndarray,
    omega: np.ndarray,
    scale: float,
) -> np.ndarray:
    """r_capture = exp(-scale * |(xi - f) - (xi_ref - f_ref)|^2), horizontal: the capture point
    xi = p + v / omega (omega [N, 1] = sqrt(g / height), the linear inverted pendulum's) against
    the feet's mean f, as the reference has them. A push moves Bob's xi away from his feet and
    the term falls until a step puts the feet under it again (or the push's velocity is
    taken back); where Bob stands in the world does not enter."""
    error = (pelvis + velocity / omega - feet) - (ref_pelvis + ref_velocity / omega - ref_feet)
    return np.exp(-scale * _sum_squares(error))


def goal_reward(
    root_velocity_xy: np.ndarray, heading: np.ndarray, speed: np.ndarray, scale: float
) -> np.ndarray:
    """r_goal = exp(-scale * max(v_goal - v . d_heading, 0)^2) (eq. 12-13)."""
    direction = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    projected = np.sum(root_velocity_xy * direction, axis=1)
    return np.exp(-scale * np.maximum(speed - projected, 0.0) ** 2)


def _sum_squares(rows: np.ndarray) -> np.ndarray:
    """Return the sum of squares of each row [N, K] (one einsum: fast on small batches)."""
    return np.einsum("ij,ij->i", rows, rows)


def _weighted_squares(rows: np.ndarray, weights: np.ndarray | None) -> np.ndarray:
    """Return sum_k w_k rows[:, k]^2 of each row [N, K] (the plain sum without ``weights``)."""
    if weights is None:
        return _sum_squares(rows)
    return np.einsum("ij,ij,j->i", rows, rows, weights)


# ---- terms: the formulas fed from one step --------------------------------------------------


@dataclass(frozen=True)
class RewardTables:
    """The model's indices and constants that the terms read, fixed for an environment."""

    groups: JointGroups
    velocity_columns: np.ndarray  # qvel columns of r_v: driven joints (and root under no command)
    effectors: np.ndarray  # body_pos rows of EFFECTORS
    feet: np.ndarray  # body_pos rows of FEET
    gravity: float  # the model's |g| (m/s^2)
    mass_fractions: np.ndarray | None  # m_b / sum m (true_com; scaling keeps it); None: pelvis
    include_root_rotation: bool  # the root orientation counts as a joint of r_p
    pose_weights: np.ndarray | None  # per joint of r_p (`joint_weights`); None: uniform
    velocity_weights: np.ndarray | None  # per column of r_v; None: uniform


def reward_tables(model: mujoco.MjModel, config: EnvConfig) -> RewardTables:
    """Build the terms' tables for a model and config (the masses as the model has them now)."""
    driven_qvel = 6 + joint_table().driven
    masses = model.body_mass[1:].copy()
    with_root = not config.commands.enabled
    weights = (None, None)
    if config.reward.joint_weights == "deepmimic":
        weights = deepmimic_joint_weights(
            config.assets, config.reward.include_root_rotation, with_root
        )
    return RewardTables(
        groups=joint_groups(model),
        velocity_columns=np.r_[0:6, driven_qvel] if with_root else driven_qvel,
        effectors=np.array([model.body(n).id - 1 for n in EFFECTORS]),
        feet=np.array([model.body(n).id - 1 for n in FEET]),
        gravity=float(np.linalg.norm(model.opt.gravity)),
        mass_fractions=masses / masses.sum() if config.reward.true_com else None,
        include_root_rotation=config.reward.include_root_rotation,
        pose_weights=weights[0],
        velocity_weights=weights[1],
    )


def deepmimic_joint_weights(
    assets: str | None, root_in_pose: bool, root_in_velocity: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Return DeepMimic's joint weights for r_p's joints (`joint_rotation_errors`' columns)
    and for r_v's columns (the root's six velocities, when counted, then the driven hinges).

    Each DeepMimic joint weighs its ``DiffWeight`` in the assets' humanoid3d.txt, normalised
    to sum 1 over the joints the term counts, as DeepMimic's code does (its CalcJointWeights,
    the root's rotation and angular velocity among them at the root's weight). In r_v every
    hinge of a spherical joint's chain weighs its joint's weight, so a joint's squared error is
    the sum over its hinges, as the norm of its angular velocity error is; the root's six
    velocities weigh the root's (DeepMimic puts its linear velocity in a root term of its own,
    which Bob's reward does not have).
    """
    from shared.motion.humanoid import load_character  # the assets' DeepMimic character

    diff = {j["Name"]: float(j["DiffWeight"]) for j in load_character(assets)["Skeleton"]["Joints"]}
    spherical = [diff[name] for name in SPHERICAL_CHAINS]
    revolute = [diff[name] for name in REVOLUTE_JOINTS]
    pose = np.array(spherical + [diff["root"]] * root_in_pose + revolute)
    hinges = [diff[DM_JOINT_OF[name]] for name in joint_table().driven_names]
    velocity = np.array([diff["root"]] * 6 * root_in_velocity + hinges)
    joints = sum(spherical) + sum(revolute)
    return pose / pose.sum(), velocity / (joints + diff["root"] * root_in_velocity)


@dataclass(frozen=True)
class RewardInputs:
    """What a term reads at one step: Bob, the reference at the same time, the episodes."""

    sim: SimState
    ref: ReferenceSample
    episode: EpisodeState
    tables: RewardTables


def pose_term(inputs: RewardInputs, scale: float) -> np.ndarray:
    """r_p of every DeepMimic joint's rotation (Bob's chains from his world body frames)."""
    sim, ref, tables = inputs.sim, inputs.ref, inputs.tables
    errors = joint_rotation_errors(
        tables.groups,
        sim.qpos[:, 7:],
        ref.qpos[:, 7:],
        sim.qpos[:, 3:7],
        ref.qpos[:, 3:7],
        tables.include_root_rotation,
        chains=body_chain_quaternions(tables.groups, sim.body_quat),
        ref_chains=ref.chains,
    )
    return pose_reward(errors, scale, tables.pose_weights)


def velocity_term(inputs: RewardInputs, scale: float) -> np.ndarray:
    """r_v of the driven joints' velocities (and the root's, world frame, without commands)."""
    tables = inputs.tables
    cols = tables.velocity_columns
    return velocity_reward(
        inputs.sim.qvel[:, cols], inputs.ref.qvel[:, cols], scale, tables.velocity_weights
    )


def goal_term(inputs: RewardInputs, scale: float) -> np.ndarray:
    """r_goal of the root's world velocity against the episode's commanded speed and heading."""
    episode = inputs.episode
    return goal_reward(inputs.sim.qvel[:, :2], episode.heading, episode.speed, scale)


def com_term(inputs: RewardInputs, scale: float) -> np.ndarray:
    """r_c of the pelvis position, or of the true centre of mass under true_com, world frame."""
    sim, ref, fractions = inputs.sim, inputs.ref, inputs.tables.mass_fractions
    if fractions is None:
        return com_reward(sim.qpos[:, :3], ref.qpos[:, :3], scale)
    com = np.einsum("b,nbi->ni", fractions, sim.body_pos)  # c = sum_b (m_b / m) p_b
    ref_com = np.einsum("b,nbi->ni", fractions, ref.body_pos)
    return com_reward(com, ref_com, scale)


def return_term(inputs: RewardInputs, scale: float) -> np.ndarray:
    """r_return of the pelvis' horizontal velocity: the reference's, plus the way back to it."""
    sim, ref = inputs.sim, inputs.ref
    offset = ref.qpos[:, :2] - sim.qpos[:, :2]
    return return_reward(sim.qvel[:, :2], ref.qvel[:, :2], offset, scale)


def capture_term(inputs: RewardInputs, scale: float) -> np.ndarray:
    """r_capture of the pelvis' capture point against the feet's mean, the pendulum as long
    as the reference's pelvis is high."""
    sim, ref, tables = inputs.sim, inputs.ref, inputs.tables
    feet = tables.feet
    omega = np.sqrt(tables.gravity / ref.qpos[:, 2:3])
    return capture_reward(
        sim.qpos[:, :2],
        sim.qvel[:, :2],
        sim.body_pos[:, feet, :2].mean(axis=1),
        ref.qpos[:, :2],
        ref.qvel[:, :2],
        ref.body_pos[:, feet, :2].mean(axis=1),
        omega,
        scale,
    )


def end_effector_term(inputs: RewardInputs, scale: float) -> np.ndarray:
    """r_e of the hands and feet, positions relative to the pelvis (world axes)."""
    sim, ref, effectors = inputs.sim, inputs.ref, inputs.tables.effectors
    ee = sim.body_pos[:, effectors] - sim.qpos[:, None, :3]
    ref_ee = ref.body_pos[:, effectors] - ref.qpos[:, None, :3]
    return end_effector_reward(ee, ref_ee, scale)


# ---- the table: terms by name, with their weights and scales --------------------------------

Term = Callable[[RewardInputs, float], np.ndarray]
When = Callable[[EnvConfig, float], bool]


def always(config: EnvConfig, weight: float) -> bool:
    """Turn a term on under every config."""
    return True


def weighted(config: EnvConfig, weight: float) -> bool:
    """Turn a term on while its weight is positive."""
    return weight > 0


def with_commands(config: EnvConfig, weight: float) -> bool:
    """Turn a term on under velocity and heading commands."""
    return config.commands.enabled


def without_commands(config: EnvConfig, weight: float) -> bool:
    """Turn a term on without commands."""
    return not config.commands.enabled


def weighted_with_commands(config: EnvConfig, weight: float) -> bool:
    """Turn a term on under commands while its weight is positive."""
    return config.commands.enabled and weight > 0


@dataclass(frozen=True)
class RewardTerm:
    """A term of the reward: its function, its `RewardConfig` weight and scale, when it is on."""

    function: Term
    weight: str  # RewardConfig field of w_i
    scale: str  # RewardConfig field of the scale handed to the function
    when: When = always


REWARD_TERMS: dict[str, RewardTerm] = {
    "reward_pose": RewardTerm(pose_term, "pose_weight", "pose_scale"),
    "reward_velocity": RewardTerm(velocity_term, "velocity_weight", "velocity_scale"),
    # the goal term takes the centre of mass term's place and weight (paper 3.5)
    "reward_goal": RewardTerm(goal_term, "com_weight", "goal_scale", when=with_commands),
    "reward_com": RewardTerm(com_term, "com_weight", "com_scale", when=without_commands),
    # beside the goal term: the pelvis kept on the commanded path (the paper has none)
    "reward_path": RewardTerm(com_term, "path_weight", "com_scale", when=weighted_with_commands),
    "reward_end_effector": RewardTerm(
        end_effector_term, "end_effector_weight", "end_effector_scale", when=weighted
    ),
    "reward_return": RewardTerm(return_term, "return_weight", "return_scale", when=weighted),
    "reward_capture": RewardTerm(capture_term, "capture_weight", "capture_scale", when=weighted),
}
"""Every reward term by its name in ``info``, in the order they are summed."""


class ActiveTerm(NamedTuple):
    """A term a config turned on, with its weight and scale read from the config."""

    name: str
    function: Term
    weight: float
    scale: float


class RewardTable:
    """The terms a config turns on, evaluated by name and summed with their weights (eq. 5)."""

    def __init__(
        self,
        config: EnvConfig,
        tables: RewardTables,
        terms: Mapping[str, RewardTerm] = REWARD_TERMS,
    ):
        """Resolve every term's weight and scale from ``config.reward``; keep those turned on."""
        reward = config.reward
        self.tables = tables
        self.active = tuple(
            ActiveTerm(
                name, term.function, getattr(reward, term.weight), getattr(reward, term.scale)
            )
            for name, term in terms.items()
            if term.when(config, getattr(reward, term.weight))
        )

    def terms(
        self, sim: SimState, ref: ReferenceSample, episode: EpisodeState
    ) -> dict[str, np.ndarray]:
        """Return every active term, one value per environment, by name."""
        inputs = RewardInputs(sim, ref, episode, self.tables)
        return {t.name: t.function(inputs, t.scale) for t in self.active}

    def total(self, terms: Mapping[str, np.ndarray]) -> np.ndarray:
        """Return r = sum_i w_i r_i over the active terms, in table order."""
        return sum(t.weight * terms[t.name] for t in self.active)


# ---- tracking errors: reported beside the reward --------------------------------------------


def tracking_errors(
    sim: SimState, ref: ReferenceSample, driven_qpos: np.ndarray, diagnostics: bool
) -> dict[str, np.ndarray]:
    """Return the mean body distance to the reference (m; the termination reads it) and, with
    ``diagnostics``, the evaluation's root-relative body error, joint error and speed."""
    offset = sim.body_pos - ref.body_pos
    errors = {"body_error_m": _row_mean(_row_norms(offset))}
    if diagnostics:
        qpos, ref_qpos = sim.qpos, ref.qpos
        relative = offset - (qpos[:, None, :3] - ref_qpos[:, None, :3])  # both minus their root
        errors["body_error_relative_m"] = _row_mean(_row_norms(relative))
        errors["joint_error_rad"] = _row_mean(
            np.abs(qpos[:, driven_qpos] - ref_qpos[:, driven_qpos])
        )
        errors["speed"] = np.hypot(sim.qvel[:, 0], sim.qvel[:, 1])
    return errors


def _row_mean(rows: np.ndarray) -> np.ndarray:
    """Return the mean of each row [N, K] (ndarray.mean's Python wrapper costs more here)."""
    return np.add.reduce(rows, axis=1) * (1.0 / rows.shape[1])


def _row_norms(vectors: np.ndarray) -> np.ndarray:
    """Return the Euclidean norm over the last axis (faster than np.linalg.norm on small arrays)."""
    return np.sqrt(np.einsum("...i,...i->...", vectors, vectors))
