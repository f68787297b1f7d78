"""`bobmimic starts`: which part of a reset state a policy cannot start from, phase by phase.

Random state initialisation starts Bob on the clip's state at a random phase. Where episodes
that start at some phase fail while episodes that reach it from earlier do not (the jump's
crouch, `bobmimic evaluate --by-start`), the two states differ somewhere: this command finds
where. It rolls the policy out deterministically from an early phase, records Bob's own state
at each asked phase, and starts episodes at that phase from: the clip's state (what a reset
does), Bob's own state, and Bob's own state with one part taken from the clip's (the root's
height, orientation or velocity, the driven joints' angles or velocities, the held joints'
angles or velocities). Each start runs for ``--seconds``; the table says how long it lasted. A
part whose swap alone ends an episode that Bob's own state survives is one the policy cannot
start from. With ``--into clip`` the swaps go the other way: the clip's state with one part
taken from Bob's own, so a part whose swap alone lets a failing reset last is what stops him.
Every start stands on the reference's horizontal place, so only the states differ.
The JSON report also gives each phase's root velocity, the clip's and Bob's own (MuJoCo's free
joint: linear in the world frame, angular in the pelvis' own), the part a reset most often
gets wrong for a fast clip.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch

from services.evaluator.evaluate import evaluation_config
from shared.env.config import EnvConfig
from shared.env.vec_env import BobVecEnv
from shared.policy import PolicyError, load_policy
from shared.rl import ActorCritic
from shared.robot.model import ROOT_QPOS, ROOT_QVEL, JointTable, joint_table

CLIP, OWN = "clip", "own"
"""The two whole states; every other start is OWN with one part of CLIP's."""
State = tuple[np.ndarray, np.ndarray]
"""A start state: (qpos, qvel)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of `bobmimic starts`."""
    parser.add_argument("policy", help="policy folder (policies/*), run directory or ckpt-*.json")
    parser.add_argument("--motion", help="motion to look at (default: the policy's first)")
    parser.add_argument(
        "--phases",
        default="0.2,0.25,0.3,0.35,0.4",
        help="comma-separated start phases (default: the jump's crouch and take-off)",
    )
    parser.add_argument(
        "--from-phase",
        type=float,
        default=0.05,
        help="where the rollout that gives Bob's own states starts (before every asked phase)",
    )
    parser.add_argument("--seconds", type=float, default=2.0, help="how long each start runs")
    parser.add_argument(
        "--into",
        choices=(OWN, CLIP),
        default=OWN,
        help="the whole state each part is swapped into: Bob's own, each part from the clip's "
        "(default), or the clip's, each part from Bob's own",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON document")


def state_parts(table: JointTable) -> dict[str, tuple[str, np.ndarray]]:
    """Return the parts a start can take from the clip: name -> ("qpos" or "qvel", indices)."""
    names = table.names
    held = {
        "lower back": [i for i in table.held if names[i].startswith("lowerback")],
        "toes": [i for i in table.held if "Toe" in names[i]],
    }
    held["other held"] = sorted(set(table.held) - {i for joints in held.values() for i in joints})
    parts = {
        "root height": ("qpos", np.array([2])),
        "root orientation": ("qpos", np.arange(3, ROOT_QPOS)),
        "root velocity": ("qvel", np.arange(ROOT_QVEL)),
        "driven angles": ("qpos", ROOT_QPOS + table.driven),
        "driven velocities": ("qvel", ROOT_QVEL + table.driven),
    }
    for name, joints in held.items():
        parts[f"{name} angles"] = ("qpos", ROOT_QPOS + np.array(joints, dtype=int))
        parts[f"{name} velocities"] = ("qvel", ROOT_QVEL + np.array(joints, dtype=int))
    return parts


def compose(own: State, clip: State, parts: dict, into: str = OWN) -> dict[str, State]:
    """Return the starts {name: (qpos, qvel)}: CLIP, OWN and, for each part, ``into`` (OWN or
    CLIP) with that part from the other, every one on the clip's horizontal place."""
    starts = {CLIP: (clip[0].copy(), clip[1].copy()), OWN: (own[0].copy(), own[1].copy())}
    base, donor, other = (own, clip, CLIP) if into == OWN else (clip, own, OWN)
    for name, (field, index) in parts.items():
        qpos, qvel = base[0].copy(), base[1].copy()
        target, source = (qpos, donor[0]) if field == "qpos" else (qvel, donor[1])
        target[index] = source[index]
        starts[f"{into} + {other}'s {name}"] = (qpos, qvel)
    for qpos, _qvel in starts.values():
        qpos[:2] = clip[0][:2]
    return starts


def starts(
    policy: str,
    motion: str | None,
    phases: list[float],
    from_phase: float,
    seconds: float,
    into: str = OWN,
) -> dict:
    """Return the report: each start's seconds lasted (of ``seconds``) at each phase; ``into``:
    the whole state the parts are swapped into (`compose`)."""
    model, version, config = load_policy(policy)
    motion = motion or config.motions[0]
    if motion not in config.motions:
        raise PolicyError(f"the policy was trained on {list(config.motions)}, not {motion!r}")
    if not phases or not all(from_phase < p < 1.0 for p in phases):
        raise PolicyError(f"every phase must lie between --from-phase {from_phase} and 1")
    if config.commands.enabled:
        raise PolicyError("a policy under commands has no one reference state per phase")
    torch.set_num_threads(1)
    # as the evaluator runs: no training pushes or noise, uniform starts
    config = evaluation_config(config)
    parts = state_parts(joint_table())
    steps = round(seconds / config.control_dt)
    lasted, root_velocity = {}, {}
    for phase, (time, own) in _own_states(model, config, motion, from_phase, phases).items():
        env = _pinned(config, motion, 2 + len(parts))
        env.place(np.array([0]), np.array([time]))  # on the reference: what a reset starts from
        clip = tuple(x[0].copy() for x in env.reference_state()[:2])
        lasted[f"{phase:.2f}"] = _run(model, env, time, compose(own, clip, parts, into), steps)
        root_velocity[f"{phase:.2f}"] = {
            CLIP: clip[1][:ROOT_QVEL].tolist(),
            OWN: own[1][:ROOT_QVEL].tolist(),
        }
    return {
        "policy": str(policy),
        "version": version,
        "motion": motion,
        "from_phase": from_phase,
        "into": into,
        "seconds": steps * config.control_dt,
        "lasted_s": lasted,
        "root_velocity": root_velocity,
    }


def _pinned(config: EnvConfig, motion: str, rows: int) -> BobVecEnv:
    """Return a reset environment of ``rows`` episodes, every one of ``motion``."""
    env = BobVecEnv(config, rows, seed=0)
    env.pinned_motion = config.motions.index(motion)
    env.reset()
    return env


def _act(model: ActorCritic, obs: np.ndarray) -> np.ndarray:
    """Return the policy's deterministic actions."""
    return model.act(torch.as_tensor(obs, dtype=torch.float32), deterministic=True)[0].numpy()


def _own_states(
    model: ActorCritic, config: EnvConfig, motion: str, from_phase: float, phases: list[float]
) -> dict[float, tuple[float, State]]:
    """Roll out from ``from_phase``; return {phase: (time, Bob's state)} at the first control
    step at or past each of ``phases``."""
    env = _pinned(config, motion, 1)
    duration = env.references[env.pinned_motion].duration
    obs = env.place(np.array([0]), np.array([from_phase * duration]))
    wanted, found = sorted(phases), {}
    while wanted:
        if env.phase()[0] >= wanted[0]:
            time = float(env.state.start_time[0] + env.state.steps[0] * config.control_dt)
            found[wanted.pop(0)] = (time, (env.sim.qpos[0].copy(), env.sim.qvel[0].copy()))
            continue
        obs, _, terminated, truncated, _ = env.step(_act(model, obs))
        if terminated[0] or truncated[0]:
            raise PolicyError(
                f"the rollout from phase {from_phase} ended before phase {wanted[0]}: Bob's own "
                "state is not there to compare with (try another --from-phase)"
            )
    return found


def _run(
    model: ActorCritic, env: BobVecEnv, time: float, variants: dict[str, State], steps: int
) -> dict[str, float]:
    """Start every variant at ``time``, one per row of ``env``; return the seconds each lasted,
    up to ``steps``."""
    rows = np.arange(len(variants))
    qpos = np.stack([state[0] for state in variants.values()])
    qvel = np.stack([state[1] for state in variants.values()])
    obs = env.place(rows, np.full(len(rows), time), qpos, qvel)
    lasted = np.full(len(rows), steps)
    for step in range(steps):
        obs, _, terminated, truncated, _ = env.step(_act(model, obs))
        ended = (terminated | truncated) & (lasted == steps)
        lasted[ended] = step + 1
    dt = env.config.control_dt
    return {name: float(n * dt) for name, n in zip(variants, lasted, strict=True)}


def table(report: dict) -> str:
    """Format a report: one row per start, one column per phase, "all" where it lasted."""
    lasted, full = report["lasted_s"], report["seconds"]
    phases = list(lasted)
    names = list(next(iter(lasted.values())))
    width = max(len(n) for n in names)
    title = (
        f"{report['policy']} v{report['version']}, {report['motion']}: seconds each start "
        f"lasted (of {full:.1f}; Bob's own states from phase {report['from_phase']:.2f})"
    )
    lines = [title, "start".ljust(width) + "".join(f"{p:>7}" for p in phases)]
    for name in names:
        cells = [lasted[p][name] for p in phases]
        lines.append(
            name.ljust(width) + "".join(f"{'all' if c >= full else f'{c:.2f}':>7}" for c in cells)
        )
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    """Print the report as a table or JSON; 2 on a policy or phase that cannot be used."""
    try:
        phases = [float(p) for p in args.phases.split(",")]
        report = starts(args.policy, args.motion, phases, args.from_phase, args.seconds, args.into)
    except ValueError:
        print(f"bobmimic starts: --phases must be numbers, got {args.phases!r}", file=sys.stderr)
        return 2
    except PolicyError as error:
        print(f"bobmimic starts: {error}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2) if args.json else table(report))
    return 0
