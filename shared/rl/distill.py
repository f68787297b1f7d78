"""Policy distillation (DAgger): one skill-selector policy learns from single-skill teachers.

The paper's skill selector learnt only walking: PPO on several clips at once spends its samples
and its gradient on the clip that survives longest. Here each clip first gets its own policy (a
teacher); the student, which also sees the skill one-hot, then learns by regression on the states
that it visits itself (DAgger, Ross et al. 2011): at every step the teacher of the environment's
motion labels the mean action and the value there. The student acts as each teacher on its own
clip, and PPO can go on training it as one policy (its critic is distilled too).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from shared.env.observation import PHASE_DIM, STATE_DIM
from shared.env.vec_env import BobVecEnv
from shared.rl.model import ActorCritic


@dataclass(frozen=True)
class DistillConfig:
    """How long and how hard the student learns."""

    iterations: int = 30
    """Rounds of collecting states with the student and regressing on the teachers' labels."""
    envs: int = 32
    """Environments stepping together (motions drawn balanced by samples)."""
    steps_per_iteration: int = 64
    """Control steps per environment per round."""
    teacher_iterations: int = 2
    """The first rounds act with the teachers (the student knows nothing yet)."""
    epochs: int = 4
    """Passes over the aggregated data per round."""
    minibatch_size: int = 1024
    """Samples per gradient step."""
    learning_rate: float = 1e-3
    """Adam learning rate (of the first round, when it decays)."""
    final_learning_rate: float | None = None
    """The learning rate of the last round, reached linearly over the rounds, so that the
    student settles on the labels instead of moving by the first rounds' steps to the end
    (None: learning_rate throughout)."""
    buffer_samples: int = 300_000
    """Labelled states kept (the oldest are forgotten)."""
    value_coef: float = 0.5
    """Weight of the critic's regression (on values standardised by the labels' spread)."""

    def __post_init__(self) -> None:
        """Refuse a learning rate that is not positive, naming it."""
        for name in ("learning_rate", "final_learning_rate"):
            rate = getattr(self, name)
            if rate is not None and not rate > 0:
                raise ValueError(f"{name} must be positive, got {rate}")


class DistillError(ValueError):
    """The teachers cannot teach this student (shapes or environments disagree)."""


class _Buffer:
    """A ring of labelled states: observation, teacher mean action, teacher value."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        self.obs = torch.zeros(capacity, obs_dim)
        self.mean = torch.zeros(capacity, act_dim)
        self.value = torch.zeros(capacity)
        self.size = self.next = 0

    def add(self, obs: Tensor, mean: Tensor, value: Tensor) -> None:
        """Append a batch, overwriting the oldest rows once full."""
        rows = (self.next + torch.arange(len(obs))) % len(self.obs)
        self.obs[rows], self.mean[rows], self.value[rows] = obs, mean, value
        self.next = int(rows[-1] + 1) % len(self.obs)
        self.size = min(self.size + len(obs), len(self.obs))


SKILL_AT = STATE_DIM + PHASE_DIM
"""Where the student's skill one-hot starts: teachers know one motion and no commands, so
their observation is the student's less those columns (future frames and past velocities,
which follow the one-hot, included)."""


def skill_width(skills: int) -> int:
    """Return how many columns the one-hot of ``skills`` motions takes (none for one)."""
    return skills if skills > 1 else 0


def teacher_view(obs: Tensor, skills: int) -> Tensor:
    """Return the student's observations [N, dim] as its teachers see them: less the one-hot."""
    return torch.cat([obs[:, :SKILL_AT], obs[:, SKILL_AT + skill_width(skills) :]], dim=1)


@torch.no_grad()
def teacher_labels(
    teachers: Sequence[ActorCritic], obs: Tensor, motion: np.ndarray
) -> tuple[Tensor, Tensor]:
    """Return each row's teacher mean action and value, the teacher picked by its motion."""
    mean = torch.zeros(len(obs), teachers[0].act_dim)
    value = torch.zeros(len(obs))
    seen = teacher_view(obs, len(teachers))
    for m, teacher in enumerate(teachers):
        rows = torch.from_numpy(np.flatnonzero(motion == m))
        if len(rows):
            mean[rows], value[rows] = teacher.mean_action(seen[rows]), teacher.value(seen[rows])
    return mean, value


def check_teachers(student: ActorCritic, teachers: Sequence[ActorCritic]) -> None:
    """Refuse teachers whose actions or observations do not fit the student."""
    seen = student.obs_dim - skill_width(len(teachers))
    for teacher in teachers:
        if teacher.critic_inputs:
            raise DistillError(
                f"a teacher whose critic reads {teacher.critic_inputs} inputs of its own (a push "
                "under way) cannot label the student's values: distill from teachers without them"
            )
        if teacher.act_dim != student.act_dim or teacher.obs_dim != seen:
            raise DistillError(
                f"a teacher with {teacher.obs_dim} inputs and {teacher.act_dim} actions cannot "
                f"teach a student with {student.obs_dim} and {student.act_dim} (its teachers "
                f"read {seen}: the student's observation less its skill one-hot)"
            )


def distill(
    student: ActorCritic,
    teachers: Sequence[ActorCritic],
    env: BobVecEnv,
    config: DistillConfig,
    seed: int = 0,
    on_round: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Train ``student`` on ``env`` (teacher m for env.config.motions[m]); return round stats."""
    check_teachers(student, teachers)
    torch.manual_seed(seed)
    with torch.no_grad():  # the teachers' exploration noise: the states PPO's actors will see
        student.log_std.copy_(torch.stack([t.log_std for t in teachers]).mean(0))
    optimizer = torch.optim.Adam(
        [p for name, p in student.named_parameters() if name != "log_std"],
        lr=config.learning_rate,
    )
    buffer = _Buffer(config.buffer_samples, student.obs_dim, student.act_dim)
    obs = env.reset()
    history = []
    for round_ in range(config.iterations):
        by_teacher = round_ < config.teacher_iterations
        obs, lengths = _collect(student, teachers, env, obs, buffer, config, by_teacher)
        rate = round_learning_rate(config, round_)
        for group in optimizer.param_groups:
            group["lr"] = rate
        losses = _regress(student, optimizer, buffer, config)
        stats = {"round": round_ + 1, "samples": buffer.size, "learning_rate": rate, **losses}
        stats["episode_steps"] = {
            env.config.motions[m]: float(np.mean(v)) for m, v in lengths.items() if v
        }
        history.append(stats)
        if on_round is not None:
            on_round(stats)
    return history


def round_learning_rate(config: DistillConfig, round_: int) -> float:
    """Return the learning rate of round ``round_`` (from 0): constant, or linear from
    learning_rate at the first round to final_learning_rate at the last."""
    final = config.final_learning_rate
    if final is None or config.iterations == 1:
        return config.learning_rate
    share = round_ / (config.iterations - 1)
    return config.learning_rate + share * (final - config.learning_rate)


def _collect(student, teachers, env, obs, buffer, config, by_teacher):
    """Step the environments with the student (or the teachers); label and store each state."""
    lengths: dict[int, list[int]] = {m: [] for m in range(len(teachers))}
    std = torch.exp(student.log_std.detach())
    first = buffer.next
    for _ in range(config.steps_per_iteration):
        x = torch.as_tensor(obs, dtype=torch.float32)
        mean, value = teacher_labels(teachers, x, env.state.motion)
        with torch.no_grad():
            acting = mean if by_teacher else student.mean_action(x)
        buffer.add(x, mean, value)
        action = acting + std * torch.randn_like(acting)
        obs, _reward, terminated, truncated, info = env.step(action.numpy())
        if "episode_length" in info:
            for i in np.flatnonzero(terminated | truncated):
                lengths[int(info["motion"][i])].append(int(info["episode_length"][i]))
    added = (first + torch.arange(config.steps_per_iteration * len(obs))) % len(buffer.obs)
    student.normalizer.update(buffer.obs[added])  # this round's states
    return obs, lengths


def _regress(student, optimizer, buffer, config) -> dict[str, float]:
    """Fit the student's mean action and value to the labels; return the mean losses."""
    n = buffer.size
    scale = buffer.value[:n].std().clamp(min=1e-3)
    action_loss = value_loss = 0.0
    steps = 0
    for _ in range(config.epochs):
        for rows in torch.randperm(n).split(config.minibatch_size):
            obs = buffer.obs[rows]
            # L = |mu_s(o) - mu_t(o)|^2 + c ((V_s(o) - V_t(o)) / sigma_V)^2
            a = (student.mean_action(obs) - buffer.mean[rows]).square().sum(-1).mean()
            v = ((student.value(obs) - buffer.value[rows]) / scale).square().mean()
            optimizer.zero_grad(set_to_none=True)
            (a + config.value_coef * v).backward()
            optimizer.step()
            action_loss, value_loss, steps = (
                action_loss + a.item(),
                value_loss + v.item(),
                steps + 1,
            )
    return {"action_loss": action_loss / steps, "value_loss": value_loss / steps}
