"""`bobmimic distill`: one skill-selector policy from single-skill teachers (DAgger).

Each ``--teacher`` is a trained single-motion policy folder; their motions become the student's
skills, in the order given. The student is written as a policy folder (checkpoint and
learner_config.json) that `play`, `evaluate` and `learner --init-from` read, so PPO can go on
training it as one policy.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import torch

from services.common import write_json_atomic
from services.flags import add_config_flags, given
from shared.configs import replace_fields
from shared.env.config import EnvConfig, PerturbationConfig
from shared.env.vec_env import BobVecEnv
from shared.policy import PolicyError, load_policy
from shared.rl.checkpoint import save_checkpoint
from shared.rl.config import PPOConfig
from shared.rl.distill import DistillConfig, DistillError, distill
from shared.rl.model import ActorCritic
from shared.rundir import RunDir

_SAME = (
    "action_mode",
    "torque_limits",
    "velocity_feedforward",
    "held_stiffness",
    "servo_gain_scale",
    "future_frames",
    "velocity_history",
    "foot_heights",
    "control_dt",
    "sim_dt",
)
"""Environment fields on which every teacher must agree: the student acts in one environment."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of `bobmimic distill`."""
    parser.add_argument(
        "--teacher",
        action="append",
        required=True,
        metavar="POLICY",
        help="a single-motion policy folder or run directory (repeat: one per skill)",
    )
    parser.add_argument("--out", type=Path, required=True, help="policy folder to write")
    parser.add_argument(
        "--hidden",
        default="256,256",
        help="the student's hidden layer widths (default 256,256, the learner's)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the student and the envs")
    add_config_flags(parser, DistillConfig(), title="distill")


def student_env(teachers: list[tuple[ActorCritic, EnvConfig]]) -> EnvConfig:
    """Return the student's environment: the teachers' own, over all their motions."""
    first = teachers[0][1]
    for _model, env in teachers:
        if len(env.motions) != 1 or env.commands.enabled:
            raise DistillError(f"a teacher must know one motion, no commands; got {env.motions}")
        differ = [f for f in _SAME if getattr(env, f) != getattr(first, f)]
        if differ:
            raise DistillError(f"the teachers' environments differ in {differ}")
    motions = tuple(env.motions[0] for _model, env in teachers)
    if len(set(motions)) != len(motions):
        raise DistillError(f"one teacher per motion, got {motions}")

    def as_taught(field: str) -> tuple[str, ...]:
        """The motions whose teacher named its own in ``field`` (limit_ik, mend_seams): each
        reference as its teacher learnt it, solved by IK or its seam mended where that one's was."""
        return tuple(
            env.motions[0] for _model, env in teachers if env.motions[0] in getattr(env, field)
        )

    # no pushes or noise: the teachers label the states of their own, unperturbed clips
    return dataclasses.replace(
        first,
        motions=motions,
        limit_ik=as_taught("limit_ik"),
        mend_seams=as_taught("mend_seams"),
        balance_motions=True,
        perturbations=PerturbationConfig(),
    )


def round_line(stats: dict, iterations: int) -> str:
    """Return the progress line of one round: losses, and mean episode length per motion."""
    lengths = " ".join(f"{m} {s / 60:.2f} s" for m, s in stats["episode_steps"].items())
    return (
        f"round {stats['round']}/{iterations}: action loss {stats['action_loss']:.4f}, "
        f"value loss {stats['value_loss']:.3f}, lr {stats['learning_rate']:.2g}; "
        f"episodes {lengths or '-'}"
    )


def main(args: argparse.Namespace) -> int:
    """Distill the teachers into one student and write it as a policy folder."""
    try:
        loaded = [load_policy(path) for path in args.teacher]  # (model, version, env)
        teachers = [(model, env) for model, _version, env in loaded]
        env_config = student_env(teachers)
    except (PolicyError, DistillError) as error:
        print(f"bobmimic distill: {error}", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    hidden = tuple(int(h) for h in args.hidden.split(","))
    ppo = PPOConfig(hidden_sizes=hidden, surrogate="decoupled", device="cpu")
    student = ActorCritic.from_config(env_config.obs_dim, teachers[0][0].act_dim, ppo)
    config = replace_fields(DistillConfig(), given(args))
    env = BobVecEnv(env_config, config.envs, seed=args.seed, diagnostics=False)

    def report(stats: dict) -> None:
        print(round_line(stats, config.iterations), file=sys.stderr, flush=True)

    history = distill(student, [t for t, _env in teachers], env, config, args.seed, report)
    optimizer = torch.optim.Adam(student.parameters(), lr=ppo.learning_rate, eps=ppo.adam_eps)
    args.out.mkdir(parents=True, exist_ok=True)
    counters = {"distill_rounds": float(config.iterations)}
    save_checkpoint(args.out, student, optimizer, version=config.iterations, counters=counters)
    write_json_atomic(
        RunDir(args.out).config("learner"),
        {
            "env": env_config.to_dict(),
            "ppo": dataclasses.asdict(ppo),
            "distill": dataclasses.asdict(config),
            "teachers": list(args.teacher),
        },
    )
    write_json_atomic(RunDir(args.out).distill_history, history)
    print(json.dumps({"out": str(args.out), "last_round": history[-1]}))
    return 0
