"""A batch of Bob imitation environments in one process, with auto-reset.

All environments share one MuJoCo model (so a mass-scale change reaches every one of them at
once) and step together in one `mujoco.batch.Batch`, one C call per control step for the whole
batch (it keeps one MjData per simulation, and its results are those of a loop over them, bit
for bit); under mass randomisation (`body_mass_spread`) each also steps a copy of the model of
its own, its masses redrawn at every episode's start. Observations and rewards are computed
on arrays over the batch. The class keeps the physics, the batch buffers, reset and step;
`step()` calls into the parts: `reference` (what to imitate), `events` (pushes, observation
noise), `rewards` (the reward table), `termination` (falls, clip ends, the time limit).
"""

from __future__ import annotations

import copy
import time

import mujoco
import mujoco.batch
import numpy as np

from shared.env import events, reference, termination
from shared.env import rewards as R
from shared.env.config import EnvConfig
from shared.env.observation import (
    build_observation,
    foot_heights,
    foot_spheres,
    pelvis_velocities,
)
from shared.env.starts import FootLeveller, StartSampler
from shared.env.state import EpisodeState, ReferenceSample, SimState
from shared.motion import quat
from shared.robot.actuation import (
    scale_servo_gains,
    set_held_stiffness,
    set_torque_limits,
    torque_limits,
)
from shared.robot.model import joint_table, load_model, set_mass_scale, spread_masses

_RESET_STATE = mujoco.mjtState.mjSTATE_INTEGRATION | mujoco.mjtState.mjSTATE_WARMSTART
"""The state a reset writes: the batch's state rows (mjSTATE_INTEGRATION holds the warm start)."""
_FIRST_HALF = mujoco.mjtStage.mjSTAGE_VEL
"""The stages computed at a new state: `mj_step1`'s (kinematics, collisions, velocity terms)."""


class BobVecEnv:
    """N environments stepping together: ``reset()``, ``step(actions)``, auto-reset on done."""

    def __init__(
        self, config: EnvConfig, num_envs: int = 1, seed: int = 0, diagnostics: bool = True
    ):
        """Build ``num_envs`` environments on one model, their draws seeded by ``seed``.

        ``diagnostics`` also reports the tracking errors that only evaluation reads
        (body_error_relative_m, joint_error_rad, speed); actors turn it off (7 % of a step).
        """
        self.config = config
        self.num_envs = n = num_envs
        self.diagnostics = diagnostics
        self.rng = np.random.default_rng(seed)
        self.state = EpisodeState.zeros(num_envs)
        self.model = load_model()
        self.model.opt.timestep = config.sim_dt
        set_held_stiffness(self.model, config.held_stiffness)
        set_torque_limits(
            self.model, torque_limits(self.model, config.torque_limits, config.assets)
        )
        scale_servo_gains(self.model, config.servo_gain_scale)
        self.substeps = config.substeps
        self.table = joint_table()
        self.obs_dim = config.obs_dim
        self.act_dim = len(self.table.driven)
        # the parts: reference, reward table (masses as loaded), terminations
        self.references = reference.references_for(config)
        self._durations = np.array([r.duration for r in self.references])
        self._looping = np.array([r.loop == "wrap" for r in self.references])
        self.starts = StartSampler(self._looping, config.start_weighting)
        self.pushes = events.PushSampler(
            len(config.motions), num_envs, config.perturbations.push_weighting, config.control_dt
        )
        self._leveller = FootLeveller(self.model) if config.level_feet else None
        self.rewards = R.RewardTable(config, R.reward_tables(self.model, config))
        self.groups = self.rewards.tables.groups
        self.terminations = termination.Terminations(
            config.termination, self.model, config.control_dt
        )
        self._blocks = reference.ReferenceBlocks(
            self._sample_with_chains, num_envs, config.control_dt
        )
        self._pushed = np.zeros(num_envs, dtype=bool)  # rows the last step set a force on
        self._schedule = events.PushSchedule(num_envs) if config.critic_sees_next_push else None
        # actions -> servo targets
        self._driven_qpos = 7 + self.table.driven
        self._driven_qvel = 6 + self.table.driven
        self._lower = self.table.lower[self.table.driven]
        self._upper = self.table.upper[self.table.driven]
        self._half_range = 0.5 * (self._upper - self._lower)
        self._mid_range = 0.5 * (self._upper + self._lower)
        self._feedforward = self._feedforward_gains() if config.velocity_feedforward else None
        # the model each environment steps: the shared one, or (mass randomisation) its own
        self._mass_spread = config.perturbations.body_mass_spread
        randomised = self._mass_spread > 0.0
        self.models = [copy.deepcopy(self.model) if randomised else self.model for _ in range(n)]
        self.mass_factors = np.ones((num_envs, self.model.nbody))  # each body's, per environment
        # physics
        self._spheres = termination.collision_spheres(self.model)
        self._foot_spheres = foot_spheres(self.model) if config.foot_heights else None
        self._allocate_buffers()
        self.physics_seconds = 0.0  # time spent inside mj_step, for the benchmark's ratio
        self._mass_scale = 1.0
        self.set_mass_scale(config.mass_scale)
        # Running mean episode length per motion, for balance_motions (equal to start: uniform).
        self.motion_lengths = np.ones(len(self.references))
        self.pinned_motion: int | None = None  # set to draw every episode's motion as this one

    # ---- public API -------------------------------------------------------------------------

    @property
    def mass_scale(self) -> float:
        """Return the current mass scale shared by every environment."""
        return self._mass_scale

    def set_mass_scale(self, scale: float) -> None:
        """Scale every body's mass and inertia at once, for all environments (curriculum)."""
        set_mass_scale(self.model, scale)
        self._mass_scale = float(scale)
        if self._mass_spread > 0.0:
            for i, model in enumerate(self.models):
                spread_masses(model, self.model, self.mass_factors[i])
        self._step_on_models()
        self.batch.forward(stage=_FIRST_HALF)  # the next step's first half, at the new masses

    def set_training_steps(self, env_steps: float) -> None:
        """Tell the batch how many env steps the run has trained on: with the episode-length
        curriculum (`termination.limit_anneal_steps`) its episodes end at that point's time
        limit from the next step on. A batch never told keeps the full limit (evaluation)."""
        self.terminations.set_env_steps(env_steps)

    def reset(self) -> np.ndarray:
        """Reset every environment (random state initialisation) and return observations."""
        rows = np.arange(self.num_envs)
        return self._observe(self.sim, self._reset_rows(rows), rows=rows)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Apply normalised PD targets [N, 26]; return obs, reward, terminated, truncated, info."""
        st, cfg = self.state, self.config
        ref = self._blocks.next(st.start_time, st.steps, st.motion)  # the reference at t + dt
        if self.pushes.weighting > 0.0:
            self.pushes.observe(st.motion, self.phase(), self.headings())
        if self._schedule is None:
            events.start_random_pushes(self.rng, st, cfg.perturbations, cfg.control_dt, self.pushes)
        else:
            self._schedule.start_due(self.rng, st, cfg.perturbations, cfg.control_dt)
        self._pushed = events.apply_pushes(self._pelvis_forces, st, self._pushed)
        if len(self._history):  # this step's velocities become one step back
            self._history[1:] = self._history[:-1]
            self._history[0] = pelvis_velocities(self.sim.qvel, self.sim.pelvis_rotation)
        self._simulate(self._targets(actions, ref.qpos, ref.qvel))  # residual: around ref.qpos
        st.steps += 1  # the times ref was sampled at are now the environments' times
        sim = self.sim
        terms = self.rewards.terms(sim, ref, st)
        reward = self.rewards.total(terms)
        st.returns += reward
        errors = R.tracking_errors(sim, ref, self._driven_qpos, self.diagnostics)
        relative = quat.conj_mul(ref.qpos[:, 3:7], sim.qpos[:, 3:7])  # pelvis vs reference
        causes = self.terminations.causes(sim, relative, errors["body_error_m"])
        fell = termination.fell_by(causes)
        clock = self._clock()
        terminated = fell | termination.clip_ended(*clock)
        truncated = ~terminated & self.terminations.timed_out(st.steps)
        self.pushes.settle(fell, (terminated & ~fell) | truncated)
        phase = reference.phase(*clock)
        obs = self._observe(sim, ref.qpos, phase=phase, relative=relative)
        info = {
            **terms,
            **errors,
            "fell": fell,
            "phase": phase,
            "motion": st.motion.copy(),
            "mass_scale": self._mass_scale,
        }
        if self.diagnostics:
            info["fall_causes"] = causes
        done = terminated | truncated
        if done.any():
            self._restart(np.flatnonzero(done), obs, info)
        return obs, reward, terminated, truncated, info

    def phase(self, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Return each environment's phase in [0, 1] (eq. 1; `wrap` clips keep the fraction)."""
        return reference.phase(*self._clock(rows))

    def reference_actions(self) -> np.ndarray:
        """Return the actions whose PD targets are the reference pose of the next step."""
        if self.config.action_mode == "residual":
            return np.zeros((self.num_envs, self.act_dim))
        upcoming = self._reference(self._times() + self.config.control_dt)[0]
        targets = upcoming[:, self._driven_qpos]
        return np.clip((targets - self._mid_range) / self._half_range, -1.0, 1.0)

    def reference_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the reference (qpos, qvel, body positions) at each environment's time."""
        return self._reference(self._times())

    def push(self, rows: np.ndarray, force: np.ndarray, steps: int) -> None:
        """Push the pelvis of environments ``rows`` with horizontal ``force`` [len(rows), 2] (N)
        for the next ``steps`` control steps (random pushes and evaluation pushes alike)."""
        events.push(self.state, rows, force, steps)

    def place(
        self,
        rows: np.ndarray,
        times: np.ndarray,
        qpos: np.ndarray | None = None,
        qvel: np.ndarray | None = None,
    ) -> np.ndarray:
        """Start episodes ``rows`` at reference times ``times``, from these states or (None) the
        reference's, placed as a reset places Bob; return their observations. Their motions and
        commands stay as drawn (`services.starts` puts Bob's own states at a clip's phases)."""
        if qpos is None or qvel is None:
            qpos, qvel, _ = self._reference(times, rows=rows)
        self.state.start_time[rows] = times
        self._start(rows, qpos, qvel)
        return self._observe(self.sim, rows=rows)

    # ---- episodes ---------------------------------------------------------------------------

    def _restart(self, rows: np.ndarray, obs: np.ndarray, info: dict) -> None:
        """End the episodes of ``rows``: report them in ``info``, start new ones in their place
        and write the new episodes' observations into ``obs``."""
        info["final_obs"] = obs.copy()
        info["episode_return"] = self.state.returns.copy()
        info["episode_length"] = self.state.steps.copy()
        self._record_lengths(rows)
        for i in rows:
            m = self.state.motion[i]
            start = self.state.start_time[i] / self._durations[m]
            self.starts.record(m, start, bool(info["fell"][i]))
        obs[rows] = self._observe(self.sim, self._reset_rows(rows), rows=rows)

    def _reset_rows(self, rows: np.ndarray) -> np.ndarray:
        """Start episodes ``rows``: draw motion, phase and command; place Bob on the reference.

        Returns the reference qpos of the new states (for their observations).
        """
        st, cfg = self.state, self.config
        for i in rows:  # draws in a fixed order per row: same seed, same stream
            drawn = self._draw_motion()
            st.motion[i] = drawn if self.pinned_motion is None else self.pinned_motion
            ref = self.references[st.motion[i]]
            st.start_time[i] = self.starts.draw(self.rng, st.motion[i]) * ref.duration
            clip_speed = np.linalg.norm(ref.cycle_offset[:2]) / ref.duration
            if cfg.commands.enabled:
                st.heading[i] = self.rng.uniform(*cfg.commands.heading_range)
                st.speed[i] = self.rng.uniform(*cfg.commands.speed_range)
                st.speed_ratio[i] = st.speed[i] / clip_speed if clip_speed > 1e-6 else 1.0
            else:
                st.heading[i], st.speed[i], st.speed_ratio[i] = 0.0, clip_speed, 1.0
        qpos, qvel, _, _ = self._blocks.start(rows, st.start_time, st.motion)
        self._start(rows, qpos, qvel)
        return qpos

    def _start(self, rows: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Begin episodes ``rows`` (their start times set) in these states: counters cleared,
        servo targets on the poses, feet levelled (level_feet) and all of Bob lifted out of the
        floor where the pose dips into it."""
        st = self.state
        st.steps[rows] = 0
        st.returns[rows] = 0.0
        st.push_left[rows] = 0
        if self._schedule is not None:
            self._schedule.draw(self.rng, rows, self.config.perturbations, self.config.control_dt)
        state = np.repeat(self._initial_state[None], len(rows), axis=0)
        m = self.model
        nq, nv = m.nq, m.nv
        state[:, self._state_qpos : self._state_qpos + nq] = qpos
        state[:, self._state_qpos + nq : self._state_qpos + nq + nv] = qvel
        state[:, self._state_ctrl : self._state_ctrl + self.act_dim] = qpos[:, self._driven_qpos]
        data, spread = self._scratch, self._mass_spread
        for k, i in enumerate(rows):  # the pose placed on a scratch MjData, then the batch's row
            if spread > 0.0:  # this episode's masses
                self.mass_factors[i] = self.rng.uniform(1.0 - spread, 1.0 + spread, m.nbody)
                spread_masses(self.models[i], self.model, self.mass_factors[i])
            mujoco.mj_setState(m, data, state[k], _RESET_STATE)
            mujoco.mj_kinematics(m, data)
            levelling = self._leveller is not None and self._sink(data) > 0.0
            if levelling and self._leveller.level(m, data):
                state[k, self._state_qpos : self._state_qpos + nq] = data.qpos
            sink = self._sink(data)
            if sink > 0.0:  # the clip's pose dips below the floor: start on it, not in it
                state[k, self._state_qpos + 2] += sink
        self.batch.state[rows] = state
        if spread > 0.0:
            self._step_on_models()
        self.batch.forward(rows, stage=_FIRST_HALF)  # the first step's first half (`_simulate`)
        self._gather(rows)
        if len(self._history):  # no past yet: every step back holds the start's velocities
            sim = self.sim
            self._history[:, rows] = pelvis_velocities(sim.qvel[rows], sim.pelvis_rotation[rows])

    def _sink(self, data: mujoco.MjData) -> float:
        """Return how far the lowest collision sphere of ``data``'s pose (kinematics done)
        reaches below the floor."""
        spheres = self._spheres
        bottoms = data.geom_xpos[spheres, 2] - self.model.geom_size[spheres, 0]
        return float(max(0.0, -bottoms.min()))

    def _draw_motion(self) -> int:
        """Draw an episode's motion: uniformly, or balanced by samples (balance_motions)."""
        if not self.config.balance_motions or len(self.references) == 1:
            return int(self.rng.integers(len(self.references)))
        weights = 1.0 / self.motion_lengths
        return int(self.rng.choice(len(weights), p=weights / weights.sum()))

    def _record_lengths(self, rows: np.ndarray) -> None:
        """Fold the lengths of the episodes ending in ``rows`` into the per-motion means."""
        for i in rows:
            m = self.state.motion[i]
            self.motion_lengths[m] += 0.05 * (self.state.steps[i] - self.motion_lengths[m])

    # ---- clock and reference ----------------------------------------------------------------

    def headings(self, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Return each environment's heading: the yaw of Bob's pelvis' +X axis (rad)."""
        rotation = self.sim.pelvis_rotation[rows]
        return np.arctan2(rotation[:, 1, 0], rotation[:, 0, 0])

    def _times(self) -> np.ndarray:
        """Return each environment's reference time."""
        return self.state.start_time + self.state.steps * self.config.control_dt

    def _clock(self, rows: np.ndarray | slice = slice(None)) -> tuple[np.ndarray, ...]:
        """Return (reference time, clip duration, clip loops) of each environment in ``rows``."""
        motion = self.state.motion[rows]
        return self._times()[rows], self._durations[motion], self._looping[motion]

    def _reference(self, times: np.ndarray, rows: np.ndarray | None = None):
        """Sample each row's motion at ``times``, turned and scaled by its command."""
        rows, st = slice(None) if rows is None else rows, self.state
        qpos, qvel, body = reference.sample_motions(self.references, times, st.motion[rows])
        if self.config.commands.enabled:
            reference.to_command_frame(qpos, qvel, body, st.heading[rows], st.speed_ratio[rows])
        return qpos, qvel, body

    def _sample_with_chains(self, times: np.ndarray, rows: np.ndarray) -> ReferenceSample:
        """Sample the reference with its chain rotations (what `ReferenceBlocks` keeps)."""
        qpos, qvel, body = self._reference(times, rows)
        return ReferenceSample(qpos, qvel, body, R.chain_quaternions(self.groups, qpos[:, 7:]))

    # ---- actions and physics ----------------------------------------------------------------

    def _targets(self, actions: np.ndarray, ref_qpos: np.ndarray, ref_qvel: np.ndarray):
        """Map actions in [-1, 1] to servo controls: PD targets over each joint's range or
        around ``ref_qpos``, plus the reference velocity's share under velocity_feedforward."""
        a = np.minimum(np.maximum(actions, -1.0), 1.0) * self._half_range
        if self.config.action_mode == "residual":
            targets = ref_qpos[:, self._driven_qpos] + a
            targets = np.minimum(np.maximum(targets, self._lower), self._upper)
        else:
            targets = self._mid_range + a
        if self._feedforward is not None:
            # kp (u - q) - kd qdot with u = q_target + (kd / kp) qdot_ref
            #   = kp (q_target - q) + kd (qdot_ref - qdot)
            targets = targets + self._feedforward * ref_qvel[:, self._driven_qvel]
        return targets

    def _feedforward_gains(self) -> np.ndarray:
        """Return kd / kp of each servo and lift its control range (the target stays clamped
        to the joint's range; only the velocity share may leave it)."""
        kp = self.model.actuator_gainprm[:, 0]
        kd = -self.model.actuator_biasprm[:, 2]
        self.model.actuator_ctrllimited[:] = 0
        return kd / kp

    def _allocate_buffers(self) -> None:
        """Make the physics batch and the per-environment copies of the fields that the batch
        math reads (contiguous, as the numpy parts have always read them)."""
        m, n = self.model, self.num_envs
        self._state = np.zeros((n, m.nq + m.nv))
        self._xpos = np.zeros((n, m.nbody, 3))
        self._xquat = np.zeros((n, m.nbody, 4))
        self._pelvis_rotation = np.zeros((n, 9))
        self._geom_height = np.zeros((n, m.ngeom))
        # pelvis velocities (linear, angular; world) 1, 2, ... steps back (velocity_history)
        self._history = np.zeros((max(self.config.velocity_history, default=0), n, 2, 3))
        self.sim = SimState(
            qpos=self._state[:, : m.nq],
            qvel=self._state[:, m.nq :],
            body_pos=self._xpos[:, 1:],
            body_quat=self._xquat,
            pelvis_rotation=self._pelvis_rotation.reshape(n, 3, 3),
            geom_height=self._geom_height,
        )
        self.batch = mujoco.batch.Batch(m, n, nthread=1, persistent=True)
        self._step_on_models()
        b = self.batch
        self._ctrl = b.bind("ctrl")  # views of the state rows: written, they are the state
        self._pelvis_forces = b.bind("xfrc_applied")[:, 1, :2]  # pushes
        outputs = (b.qpos, b.qvel, b.xpos, b.xquat, b.xmat[:, 1], b.geom_xpos[:, :, 2])
        copies = (self.sim.qpos, self.sim.qvel, self._xpos, self._xquat, self._pelvis_rotation)
        self._outputs = tuple(zip(outputs, (*copies, self._geom_height), strict=True))
        self._scratch = mujoco.MjData(m)  # where a reset's pose is placed
        fresh = mujoco.MjData(m)
        self._initial_state = np.zeros(mujoco.mj_stateSize(m, _RESET_STATE))
        mujoco.mj_getState(m, fresh, self._initial_state, _RESET_STATE)
        # Offsets of qpos and ctrl in that state vector (components in mjtState bit order).
        self._state_qpos = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_TIME)
        before_ctrl = _RESET_STATE & (mujoco.mjtState.mjSTATE_CTRL - 1)
        self._state_ctrl = mujoco.mj_stateSize(m, before_ctrl)

    def _step_on_models(self) -> None:
        """Point the batch at the models its simulations step (the shared one or, under mass
        randomisation, each its own), again after their masses change."""
        self.batch.set_models(self.models if self._mass_spread > 0.0 else self.model)

    def _simulate(self, targets: np.ndarray) -> None:
        """Step every simulation to the next control step and read its new state.

        The first physics step runs as its second half alone (`mj_step2`: actuation, contact
        forces, integration): its first half (`mj_step1`: kinematics, collisions, velocity
        terms, which the controls do not enter) ran when its state was read. Ending each control
        step on `mj_step1` (the batch's stage after its steps) gives the body frames of the new
        state, which the rewards read, at no extra cost: the same `mj_step` calls, split where
        MuJoCo allows.
        """
        self._ctrl[:] = targets
        start = time.perf_counter()
        self.batch.step(nstep=self.substeps, stage=_FIRST_HALF)
        self.physics_seconds += time.perf_counter() - start
        self._gather()

    def _gather(self, rows: np.ndarray | slice = slice(None)) -> None:
        """Copy the batch's state and body frames of simulations ``rows`` into the buffers."""
        for batch_field, copy_ in self._outputs:
            copy_[rows] = batch_field[rows]

    def snapshot(self, i: int) -> mujoco.MjData:
        """Return simulation ``i`` as an MjData of its own (state and the fields of its last
        step), to read or render; writing it changes nothing in the batch."""
        return self.batch.get_data(i)

    # ---- observations -----------------------------------------------------------------------

    def _future_frames(self, rows: np.ndarray | slice) -> np.ndarray:
        """Return the reference's qpos at each future frame [F, rows, nq] (`future_frames`),
        every frame of every row sampled in one call."""
        index = np.arange(self.num_envs)[rows]
        ahead = np.asarray(self.config.future_frames)[:, None] * self.config.control_dt
        times = (self._times()[index] + ahead).ravel()  # frame-major: [F * rows]
        qpos = self._reference(times, np.tile(index, len(ahead)))[0]
        return qpos.reshape(len(ahead), len(index), -1)

    def _observe(self, sim: SimState, ref_qpos=None, rows=None, phase=None, relative=None):
        """Build observations for the batch or ``rows`` (reference sampled when not given)."""
        if ref_qpos is None:
            ref_qpos = self._reference(self._times()[rows], rows=rows)[0]
        rows = slice(None) if rows is None else rows  # a slice: no copies for the whole batch
        command = skill = None
        if self.config.commands.enabled:
            command = np.stack([self.state.speed[rows], self.state.heading[rows]], axis=1)
        if self.config.skill_selector:
            skill = np.eye(len(self.references))[self.state.motion[rows]]
        future = push = history = feet = None
        if self.config.future_frames:
            future = (self._future_frames(rows), self._driven_qpos)
        if self.config.velocity_history:
            back = np.asarray(self.config.velocity_history) - 1
            history = self._history[back][:, rows]
        if self._foot_spheres is not None:
            feet = foot_heights(sim.geom_height[rows], self._foot_spheres)
        if self.config.critic_sees_push:
            left = self.state.push_left[rows]
            force = self.state.push_force[rows] * (left > 0)[:, None]
            push = (force, left * self.config.control_dt)
        next_push = None
        if self._schedule is not None:
            seconds = self._schedule.seconds_to_next(self.state, self.config.control_dt)
            next_push = (self._schedule.force[rows], seconds[rows])
        obs = build_observation(
            sim.qpos[rows],
            sim.qvel[rows],
            ref_qpos,
            self.phase(rows) if phase is None else phase,
            command,
            skill,
            root_rotation=sim.pelvis_rotation[rows],
            relative_rotation=relative,
            future=future,
            push=push,
            history=history,
            next_push=next_push,
            feet=feet,
        )
        senses = obs[:, : self.obs_dim - self.config.critic_inputs]  # the critic's own: exact
        events.add_observation_noise(self.rng, senses, self.config.perturbations.observation_noise)
        return obs
