"""Configuration of the imitation environment: one frozen dataclass per concern."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

from shared.env.observation import CRITIC_PUSH_DIM, observation_dim
from shared.robot.constants import CONTROL_DT, HOLD_STIFFNESS, SIM_DT

MAX_SERVO_GAIN_SCALE = 10.0
"""Largest servo_gain_scale accepted: ten times Bob's gains (a bound on absurd values)."""
MAX_HISTORY_STEPS = 60
"""Farthest step back `velocity_history` keeps (1 s at 60 Hz)."""


JOINT_WEIGHTINGS = ("uniform", "deepmimic")
"""The pose and velocity terms' joint weightings (`RewardConfig.joint_weights`)."""


@dataclass(frozen=True)
class RewardConfig:
    """Weights and scales of the imitation reward (paper eq. 2-5) and its optional terms."""

    pose_weight: float = 0.72
    """Weight of the pose term r_p."""
    velocity_weight: float = 0.17
    """Weight of the velocity term r_v."""
    com_weight: float = 0.11
    """Weight of the centre-of-mass term r_c (replaced by the goal term under commands)."""
    end_effector_weight: float = 0.0
    """Weight of DeepMimic's end-effector term on Bob's own FK reference (off: the paper's)."""
    path_weight: float = 0.0
    """Under commands, weight of a centre-of-mass term toward the reference moved along the
    commanded heading at the commanded speed (0: the paper, where only the goal term, a speed
    reward, stands in for r_c, and nothing brings a Bob who fell behind back onto his path)."""
    return_weight: float = 0.0
    """Weight of a term on the pelvis' horizontal velocity against the reference's plus the
    velocity that would take back Bob's offset from the reference in RETURN_SECONDS (pushed
    walks: a reward for stepping back, not only for being back; 0: off, the paper's)."""
    capture_weight: float = 0.0
    """Weight of a term on the pelvis' capture point (p + v / omega) against the feet's mean,
    as the reference has them (pushed walks: a reward for the step that catches a push, paid
    when the foot lands, before Bob drifts back; 0: off, the paper's)."""
    pose_scale: float = 2.0
    """r_p = exp(-pose_scale * sum of squared joint rotation errors)."""
    velocity_scale: float = 0.1
    """r_v = exp(-velocity_scale * sum of squared velocity errors)."""
    com_scale: float = 10.0
    """r_c = exp(-com_scale * squared centre-of-mass distance)."""
    end_effector_scale: float = 40.0
    """r_e = exp(-end_effector_scale * sum of squared hand and foot position errors)."""
    return_scale: float = 2.0
    """r_return = exp(-return_scale * |v - v_ref - (p_ref - p) / RETURN_SECONDS|^2), horizontal."""
    capture_scale: float = 20.0
    """r_capture = exp(-capture_scale * |(xi - f) - (xi_ref - f_ref)|^2), horizontal: 0.95 at
    5 cm, 0.29 at the 25 cm a 300 N, 0.2 s push moves Bob's capture point."""
    goal_scale: float = 2.5
    """r_goal = exp(-goal_scale * max(v_goal - v_proj, 0)^2) (paper eq. 12)."""
    true_com: bool = False
    """Compare Bob's true centre of mass instead of the pelvis (the paper's stand-in)."""
    include_root_rotation: bool = True
    """Count the root orientation as a joint of the pose term, as DeepMimic does."""
    joint_weights: str = "uniform"
    """How the pose and velocity terms weigh the joints. ``uniform``: every joint (every joint
    velocity) alike, the sums of the paper's eq. 2-3. ``deepmimic``: as DeepMimic's code does,
    each DeepMimic joint by its ``DiffWeight`` in the assets' humanoid3d.txt (root 1, chest and
    hips 0.5, neck, knees and shoulders 0.3, ankles and elbows 0.2), normalised to sum 1 over
    the term's joints, so each term's error is a weighted mean instead of a sum: at the same
    scales, for errors alike on every joint, a thirteenth as sharp in the pose and about a
    tenth in the velocity, and the arms count less than the trunk and hips."""

    def __post_init__(self) -> None:
        """Refuse an unknown joint weighting, naming the choices."""
        if self.joint_weights not in JOINT_WEIGHTINGS:
            raise ValueError(
                f"joint_weights must be one of {JOINT_WEIGHTINGS}, got {self.joint_weights!r}"
            )


@dataclass(frozen=True)
class TerminationConfig:
    """When an episode ends early (a fall) or by time."""

    episode_seconds: float = 10.0
    """Time limit of an episode (truncation)."""
    limit_start_seconds: float = 0.5
    """With limit_anneal_steps: the time limit of training episodes before any training."""
    limit_anneal_steps: float = 0.0
    """DeepMimic's episode-length curriculum: training episodes end at a time limit that grows
    linearly from limit_start_seconds to episode_seconds over this many env steps of the run
    (the learner's count, sent with its weights). 0: off, every episode lasts up to
    episode_seconds. Only actors told the count apply it; evaluation always runs full episodes."""
    fall_contact: bool = True
    """End the episode when any body but the feet and toes touches the ground."""
    ankle_contact_falls: bool = False
    """Count the ankle spheres (one per lower leg, centred on the ankle) among the bodies that
    fall on touching the ground. Off: they count as the feet, since the run and jump clips
    themselves put an ankle on the ground in 15 % and 12 % of their frames."""
    min_root_height: float = 0.4
    """End the episode when the pelvis drops below this height (m)."""
    max_tilt_rad: float = 1.0
    """End the episode when the pelvis' up axis strays this far from the reference's (rad)."""
    max_body_error_m: float = 0.5
    """End the episode when the mean distance of Bob's bodies to the reference exceeds this."""

    def __post_init__(self) -> None:
        """Refuse an episode-length curriculum that runs backwards or starts at nothing."""
        if not self.limit_anneal_steps >= 0:  # NaN included
            raise ValueError(f"limit_anneal_steps must be >= 0, got {self.limit_anneal_steps}")
        if self.limit_anneal_steps > 0 and not 0 < self.limit_start_seconds <= self.episode_seconds:
            raise ValueError(
                f"limit_start_seconds must be in (0, episode_seconds = {self.episode_seconds}] s, "
                f"got {self.limit_start_seconds}"
            )

    def time_limit(self, env_steps: float | None) -> float:
        """Return the episodes' time limit (s) after ``env_steps`` steps of training (None:
        not known, the full limit)."""
        if self.limit_anneal_steps <= 0 or env_steps is None:
            return self.episode_seconds
        done = min(max(env_steps / self.limit_anneal_steps, 0.0), 1.0)
        return self.limit_start_seconds + done * (self.episode_seconds - self.limit_start_seconds)


@dataclass(frozen=True)
class CommandConfig:
    """Velocity and heading commands (paper 3.5)."""

    enabled: bool = False
    """Draw a speed and heading per episode and reward following them."""
    speed_range: tuple[float, float] = (0.5, 2.0)
    """Commanded speed range (m/s)."""
    heading_range: tuple[float, float] = (0.0, 2.0 * math.pi)
    """Commanded heading range (rad, about +Z from +X)."""


@dataclass(frozen=True)
class PerturbationConfig:
    """Random pushes, observation noise and mass randomisation, off by default (the paper's
    future work)."""

    push_force: float = 0.0
    """Largest horizontal push on the pelvis (N); 0 disables pushes."""
    push_force_min: float = 0.0
    """Smallest push (N): each push's force is uniform in [push_force_min, push_force]."""
    push_seconds: float = 0.2
    """Duration of one push (s)."""
    push_interval_seconds: float = 2.0
    """Mean time between pushes (s)."""
    push_weighting: float = 0.0
    """Share of pushes whose direction is drawn where pushes have been failing (shared/env/
    events.py, PushSampler): per motion and phase bin at the push's start, the fall rate of
    each direction from Bob's heading within PUSH_OUTCOME_SECONDS; the rest uniform. 0: every
    direction alike."""
    observation_noise: float = 0.0
    """Standard deviation of Gaussian noise added to observations."""
    body_mass_spread: float = 0.0
    """Mass randomisation: at each episode's start every body's mass and inertia are scaled by
    a factor of its own, uniform in [1 - spread, 1 + spread], on top of the curriculum's mass
    scale. 0: Bob's real masses in every episode."""

    def __post_init__(self) -> None:
        """Refuse a push range that is empty or reaches below zero, a push weighting outside
        [0, 1], or a mass spread that could make a body weightless, naming them."""
        if self.push_force > 0 and not 0 <= self.push_force_min <= self.push_force:
            raise ValueError(
                f"push_force_min must be in [0, push_force = {self.push_force}] N, "
                f"got {self.push_force_min}"
            )
        if not 0.0 <= self.push_weighting <= 1.0:
            raise ValueError(f"push_weighting must lie in [0, 1], got {self.push_weighting}")
        if not 0.0 <= self.body_mass_spread < 1.0:
            raise ValueError(f"body_mass_spread must be in [0, 1), got {self.body_mass_spread}")


@dataclass(frozen=True)
class EnvConfig:
    """Everything an environment needs; actors fetch it from the learner as a plain dict."""

    motions: tuple[str, ...] = ("walk",)
    """Clips to imitate; more than one turns the skill selector on (one-hot in the state)."""
    control_dt: float = CONTROL_DT
    """Policy step (s): 60 Hz, the paper's."""
    sim_dt: float = SIM_DT
    """Physics step (s): 120 Hz, the paper's; control_dt must be a multiple of it."""
    mass_scale: float = 1.0
    """Initial mass scale in (0, 1]; the curriculum service changes it at run time."""
    action_mode: str = "range"
    """range: a in [-1, 1] spans each joint's range (the paper); residual: a scales half the
    range around the reference pose of the step being taken."""
    balance_motions: bool = False
    """With several motions: draw each episode's motion with probability inversely proportional
    to its recent mean episode length, so that every motion gets about the same share of the
    samples (uniform draws hand most samples to the motion whose episodes last longest)."""
    torque_limits: str = "paper"
    """paper: 50 N m on every servo; deepmimic: each servo gets the limit of the DeepMimic joint
    it reproduces (humanoid3d.txt), times Bob's mass over the humanoid's (72.3 / 45 kg)."""
    velocity_feedforward: bool = False
    """Servos damp toward the reference's joint velocity instead of toward rest:
    tau = kp (q_target - q) + kd (qdot_ref - qdot). The paper's servos (False) damp every joint
    toward zero velocity, which costs a run half its torque budget on a third of its steps."""
    start_weighting: float = 0.0
    """Share of episode starts drawn where episodes have been falling (failure-weighted random
    state initialisation, shared/env/starts.py): per motion, 20 phase bins weighted by their
    recent fall rates; the rest uniform. 0: the paper's uniform initialisation."""
    level_feet: bool = False
    """At a reset whose pose puts a foot into the floor, bend the knees to bring it up to the
    floor (shared/env/starts.py) before lifting Bob out of what is left. Off: all of Bob is
    lifted, onto the tips of his toes (held straight), up to 5 cm above the clip in the jump's
    crouch."""
    limit_ik: tuple[str, ...] = ()
    """Motions whose frames past Bob's joint limits are solved by whole-body IK instead of
    clamped (shared/motion/limit_ik.py): the root and the legs and chest move, within their
    limits, to put every body, and the feet above all, where the unclamped angles put them,
    with no foot in the floor. The jump's crouch clamps ankles by up to 0.58 rad, which leaves
    its feet 15-20 cm from the clip's and its toes 5 cm in the floor. Empty: clamped, as in the
    paper."""
    mend_seams: tuple[str, ...] = ()
    """Motions whose clip is mended where its two halves were stitched together before it is
    retargeted (shared/motion/seams.py): the frame step that departs most from its neighbours
    is spread over 0.2 s on each side. The run's mirrored halves meet with the pelvis turning
    0.19 rad in one frame, so a start there has Bob's pelvis spinning at 5.6 rad/s, and no
    action saves it. Empty: every clip as DeepMimic ships it."""
    held_stiffness: float = HOLD_STIFFNESS
    """Stiffness (N m/rad) of the springs that hold the 18 unmapped hinges at their default
    angles (the paper holds them still; damping is a tenth of it). At 300 a run or jump bends
    the lower back up to 0.64 rad, a pose no reset starts from; 3000 keeps it within 0.1 rad
    (stable at every mass scale: MuJoCo integrates the damping implicitly)."""
    servo_gain_scale: float = 1.0
    """Factor on every servo's kp and kd (kp 300 N m/rad, kd 50 N m s/rad; the torque limits
    unchanged). Per kilogram Bob's servos are about a third as stiff as DeepMimic's humanoid's
    (its hips and knees kp 500, on 45 kg). Doubled, the pushed walk learnt no faster and no
    sturdier (docs/results/walk.md). 1: Bob's own gains, as in the paper."""
    future_frames: tuple[int, ...] = ()
    """Control steps ahead whose reference pose the observation also holds, e.g. (1, 5, 15)
    (MimicKit's target frames): per frame the reference pelvis against Bob's and the
    reference's driven joint angles (shared/env/observation.py). Empty: the phase alone stands
    for what the clip does next, as in the paper."""
    velocity_history: tuple[int, ...] = ()
    """Control steps back whose pelvis velocities (linear and angular, in Bob's heading frame
    now) the observation also holds, e.g. (1, 2, 4): what changed from step to step, a push's
    onset among it, which one step's state does not show (shared/env/observation.py). At an
    episode's start every past step holds the start's velocities. Empty: the state of the step
    alone, as in the paper."""
    foot_heights: bool = False
    """Also observe how high each foot and each foot's toes are above the floor (the lowest of
    their collision spheres; 0 while down: shared/env/observation.py), after the past
    velocities: which foot is down and when it lands, read directly instead of through the
    legs' joint angles. Off: the paper's state."""
    critic_sees_push: bool = False
    """End the observation in inputs that only the value network reads: the push under way
    (force in Bob's heading frame and seconds left; shared/env/observation.py). The policy
    never sees them; the critic then need not guess how much of a push is still to come.
    Off: policy and critic read the same observation, as in the paper."""
    critic_sees_next_push: bool = False
    """Draw each random push one ahead and show the value network the next one: its force in
    Bob's heading frame and the seconds before it starts (after critic_sees_push's inputs,
    when both are on). The pushes come as often and as hard as without it (an idle step starts
    one with probability dt / push_interval_seconds); drawn ahead, their times and forces no
    longer count in the critic's error, a baseline that knows the disturbances to come (Mao et
    al. 2019, input-driven baselines). Needs push_weighting 0 (a weighted push's direction
    depends on the phase it comes at)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Reward weights and scales."""
    termination: TerminationConfig = field(default_factory=TerminationConfig)
    """Early termination and time limit."""
    commands: CommandConfig = field(default_factory=CommandConfig)
    """Velocity and heading commands."""
    perturbations: PerturbationConfig = field(default_factory=PerturbationConfig)
    """Pushes and observation noise."""
    assets: str | None = None
    """Assets directory (None: $BOBMIMIC_ASSETS or ../shared/assets)."""

    def __post_init__(self) -> None:
        """Refuse future frames and past steps that are not whole steps away, and absurd servo
        gains, naming them."""
        if any(int(k) != k or k < 1 for k in self.future_frames):
            raise ValueError(f"future_frames must be steps ahead >= 1, got {self.future_frames}")
        if any(int(k) != k or not 1 <= k <= MAX_HISTORY_STEPS for k in self.velocity_history):
            raise ValueError(
                f"velocity_history must be steps back in [1, {MAX_HISTORY_STEPS}], "
                f"got {self.velocity_history}"
            )
        if self.critic_sees_next_push and self.perturbations.push_weighting > 0.0:
            raise ValueError(
                "critic_sees_next_push draws pushes ahead, so their directions cannot be "
                "weighted by the phase they come at: set perturbations.push_weighting to 0"
            )
        if not 0.0 < self.servo_gain_scale <= MAX_SERVO_GAIN_SCALE:
            raise ValueError(
                f"servo_gain_scale must be in (0, {MAX_SERVO_GAIN_SCALE:g}], "
                f"got {self.servo_gain_scale}"
            )

    @property
    def obs_dim(self) -> int:
        """Return the observation's size, the critic's own inputs included."""
        return observation_dim(
            self.commands.enabled,
            len(self.motions),
            len(self.future_frames),
            self.critic_sees_push,
            len(self.velocity_history),
            self.critic_sees_next_push,
            feet=self.foot_heights,
        )

    @property
    def critic_inputs(self) -> int:
        """Return how many of the observation's last inputs only the critic reads."""
        return CRITIC_PUSH_DIM * (int(self.critic_sees_push) + int(self.critic_sees_next_push))

    @property
    def substeps(self) -> int:
        """Return the number of physics steps per control step."""
        ratio = self.control_dt / self.sim_dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(
                f"control_dt {self.control_dt} is not a multiple of sim_dt {self.sim_dt}"
            )
        return round(ratio)

    @property
    def skill_selector(self) -> bool:
        """Return whether the one-hot skill is part of the state."""
        return len(self.motions) > 1

    def to_dict(self) -> dict:
        """Return the config as JSON-able nested dicts (tuples become lists)."""
        return json.loads(json.dumps(asdict(self)))

    @classmethod
    def from_dict(cls, data: dict) -> EnvConfig:
        """Build a config from ``to_dict`` output, refusing unknown keys."""
        parts = {
            "reward": RewardConfig,
            "termination": TerminationConfig,
            "commands": CommandConfig,
            "perturbations": PerturbationConfig,
        }
        kwargs = {}
        for key, value in data.items():
            if key in parts:
                sub = parts[key]
                kwargs[key] = sub(
                    **{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
                )
            elif key in ("motions", "limit_ik", "mend_seams", "future_frames", "velocity_history"):
                kwargs[key] = tuple(value)
            else:
                kwargs[key] = value
        return cls(**kwargs)
