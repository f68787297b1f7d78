"""`bobmimic play`: run a trained policy deterministically, report it, render it or view it live.

A policy is a run directory, its checkpoints folder, a ``ckpt-*.json`` (`shared.policy`) or an
exported ``.onnx`` file (`shared.export`); all of them drive the environment through one episode
loop, `run_episode`. `render_policy` renders that episode with the reference pose as a translucent
ghost and the episode's figures on the frames and in a JSON file beside the video. Bob plays as
the evaluator runs him (`evaluation_config`: training's random pushes, observation noise and
mass spread off, uniform starts), and ``--push`` gives one push of its own, written on the
frames while it acts.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from services.evaluator.evaluate import Push, evaluation_config
from shared.env.config import EnvConfig
from shared.env.vec_env import BobVecEnv
from shared.policy import PolicyError, load_policy
from shared.rl.model import ActorCritic

Actor = Callable[[np.ndarray], np.ndarray]
"""A deterministic policy: observations [N, obs_dim] -> actions [N, act_dim]."""

GHOST_PLACES = {"over": 0.0, "beside": 1.0}
"""Where the reference ghost stands: its offset to Bob's left (+Y, metres)."""


@dataclass(frozen=True)
class PlayPush:
    """One horizontal push on the pelvis during a played episode."""

    newtons: float
    """Force (N)."""
    at_s: float = 2.0
    """When it starts (s from the episode's start)."""
    toward_deg: float = 90.0
    """Its direction against Bob's heading when it starts: 0 ahead, 90 to his left."""
    seconds: float = Push.seconds
    """How long it acts (the evaluator's)."""

    def __post_init__(self) -> None:
        """Refuse a force, start or length that is negative or not finite, or a direction that
        is not finite, naming it."""
        for name in ("newtons", "at_s", "seconds"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise PolicyError(f"the push's {name} must be finite and >= 0, got {value}")
        if not math.isfinite(self.toward_deg):
            raise PolicyError(f"the push's toward_deg must be finite, got {self.toward_deg}")


def torch_actor(model: ActorCritic) -> Actor:
    """Return the model's deterministic mean action as an `Actor`."""

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model.act(torch.from_numpy(obs), deterministic=True)[0].numpy()

    return act


def load_actor(path: str | Path) -> tuple[Actor, int, EnvConfig]:
    """Return (actor, version, env config) from a policy folder or an exported .onnx file."""
    if Path(path).suffix == ".onnx":
        from shared.export import OnnxPolicy

        if not Path(path).is_file():
            raise PolicyError(f"no ONNX file at {path}")
        policy = OnnxPolicy(path)
        return policy, policy.version, policy.env_config
    model, version, env_config = load_policy(path)
    return torch_actor(model), version, env_config


@dataclass
class Episode:
    """One played episode: its summary and, per control step, Bob's and the reference's pose."""

    summary: dict
    poses: list[np.ndarray] = field(default_factory=list)
    """Bob's qpos before each step."""
    reference: list[np.ndarray] = field(default_factory=list)
    """The reference qpos at the same times."""
    pushed: list[bool] = field(default_factory=list)
    """Whether the push acted during each step."""
    body_error_m: list[float] = field(default_factory=list)
    """Mean body distance to the reference after each step (m)."""
    rewards: list[float] = field(default_factory=list)
    """Reward of each step."""


def start_env(
    env_config: EnvConfig, motion: str | None, mass_scale: float = 1.0, seed: int = 0
) -> tuple[BobVecEnv, np.ndarray]:
    """Return one environment reset to an episode of ``motion`` (or a drawn one), and its obs,
    under the evaluator's conditions (`evaluation_config`)."""
    if motion is not None and motion not in env_config.motions:
        raise PolicyError(f"the policy was trained on {list(env_config.motions)}, not {motion!r}")
    env_config = evaluation_config(env_config)
    env = BobVecEnv(env_config, 1, seed=seed)
    env.set_mass_scale(mass_scale)
    obs = env.reset()
    if motion is not None:  # restart until the drawn episode is the asked motion
        while env_config.motions[env.state.motion[0]] != motion:
            obs = env.reset()
    return env, obs


def run_episode(
    act: Actor,
    version: int,
    env_config: EnvConfig,
    motion: str | None,
    seconds: float,
    mass_scale: float = 1.0,
    seed: int = 0,
    push: PlayPush | None = None,
) -> Episode:
    """Run one deterministic episode (at most ``seconds``) and return its record and summary."""
    env, obs = start_env(env_config, motion, mass_scale, seed)
    episode = Episode(summary={})
    saturated, target_steps = [], []
    limits, targets = env.model.actuator_forcerange[:, 1], None
    dt = env_config.control_dt
    push_steps = range(0)
    if push is not None:
        first = round(push.at_s / dt)
        push_steps = range(first, first + max(1, round(push.seconds / dt)))
    for step in range(int(seconds / dt)):
        episode.poses.append(env.sim.qpos[0].copy())
        episode.reference.append(env.reference_state()[0][0].copy())
        if push is not None and step == push_steps.start:
            rotation = env.sim.pelvis_rotation[0]
            angle = math.atan2(rotation[1, 0], rotation[0, 0]) + math.radians(push.toward_deg)
            force = push.newtons * np.array([[math.cos(angle), math.sin(angle)]])
            env.push(np.array([0]), force, len(push_steps))
        episode.pushed.append(step in push_steps)
        obs, reward, terminated, truncated, info = env.step(act(obs))
        episode.rewards.append(float(reward[0]))
        episode.body_error_m.append(float(info["body_error_m"][0]))
        data = env.snapshot(0)
        saturated.append(np.abs(data.actuator_force) >= 0.99 * limits)
        if targets is not None:  # how far the PD targets jump per step (jitter shows here)
            target_steps.append(np.abs(data.ctrl - targets))
        targets = data.ctrl.copy()
        if terminated[0] or truncated[0]:
            break
    names = [env.model.actuator(i).name for i in range(env.model.nu)]
    saturation = np.mean(saturated, axis=0)
    jumps = np.mean(target_steps, axis=0) if target_steps else np.zeros(env.model.nu)
    steps = len(episode.rewards)
    episode.summary = {
        "version": version,
        "motion": env_config.motions[int(info["motion"][0])],
        "steps": steps,
        "seconds": steps * env_config.control_dt,
        "return": float(np.sum(episode.rewards)),
        "fell": bool(info["fell"][0]),
        "body_pos_error_mm": 1000 * float(np.mean(episode.body_error_m)),
        # servos at their torque limit: the share of steps, for the most saturated five
        "saturated": {names[i]: float(saturation[i]) for i in np.argsort(-saturation)[:5]},
        # mean |PD target change| per step (rad), for the five that jump most
        "target_step_rad": {names[i]: float(jumps[i]) for i in np.argsort(-jumps)[:5]},
    }
    if push is not None:
        episode.summary["push"] = dataclasses.asdict(push)
    return episode


def frame_lines(episode: Episode, step: int, dt: float) -> list[str]:
    """Return the figures written on the frame of ``step``: time, error so far, return so far."""
    summary = episode.summary
    done = episode.body_error_m[:step]
    error = f"{1000 * done[-1]:.0f} mm (mean {1000 * np.mean(done):.0f})" if done else "-"
    lines = [
        f"{summary['motion']}  policy v{summary['version']}",
        f"t {step * dt:5.2f} s  return {sum(episode.rewards[:step]):6.1f}",
        f"body error {error}",
    ]
    if step < len(episode.pushed) and episode.pushed[step]:
        push = summary["push"]
        lines.append(f"PUSH {push['newtons']:.0f} N toward {push['toward_deg']:.0f} deg")
    return lines


def render_episode(
    episode: Episode,
    env_config: EnvConfig,
    out: str | Path,
    ghost: bool = True,
    ghost_offset: float = 0.0,
    width: int = 640,
    height: int = 360,
    stride: int = 2,
    progress: str | None = "render",
) -> Path:
    """Render an episode (every ``stride``-th step) with the reference ghost and the figures."""
    from shared.motion.render import annotate, follow, ghost_model, render_frames, write_media

    model = ghost_model()
    bob_nq = len(episode.poses[0])
    offset = np.zeros(model.nq - bob_nq)
    offset[1] = ghost_offset  # the ghost's root y
    steps = range(0, len(episode.poses), stride)
    poses = [
        np.r_[episode.poses[k], episode.reference[k] + offset if ghost else hidden_ghost(offset)]
        for k in steps
    ]
    bodies = ["pelvis", "ghost_pelvis"] if ghost and ghost_offset else ["pelvis"]
    images = render_frames(model, poses, follow(model, bodies), width, height, progress=progress)
    images = [
        annotate(image, frame_lines(episode, k, env_config.control_dt))
        for image, k in zip(images, steps, strict=True)
    ]
    return write_media(images, out, fps=1.0 / (stride * env_config.control_dt))


def hidden_ghost(like: np.ndarray) -> np.ndarray:
    """Return a ghost qpos far below the floor, out of every view."""
    qpos = np.zeros_like(like)
    qpos[2], qpos[3] = -100.0, 1.0
    return qpos


def render_policy(
    policy_path: str | Path,
    motion: str | None,
    out: str | Path,
    seconds: float = 10.0,
    ghost: bool = True,
    width: int = 640,
    height: int = 360,
    ghost_offset: float = 0.0,
    mass_scale: float = 1.0,
    seed: int = 0,
    progress: str | None = "render",
    stride: int = 2,
    push: PlayPush | None = None,
) -> dict:
    """Play one episode, render it to ``out`` (.mp4/.gif/.png) and write its summary beside it.

    Every ``stride``-th control step becomes a frame (2: 30 frames per second of the episode).
    """
    act, version, env_config = load_actor(policy_path)
    episode = run_episode(act, version, env_config, motion, seconds, mass_scale, seed, push)
    path = render_episode(
        episode, env_config, out, ghost, ghost_offset, width, height, stride, progress
    )
    summary = {**episode.summary, "out": str(path), "policy": str(policy_path)}
    summary_path = path.with_name(path.name + ".json")
    summary_path.write_text(json.dumps(summary, indent=2) + "\n")
    return {**summary, "summary_file": str(summary_path)}


def play(
    path: str | Path,
    motion: str | None,
    seconds: float,
    out: str | None,
    mass_scale: float = 1.0,
    seed: int = 0,
    push: PlayPush | None = None,
) -> dict:
    """Run one deterministic episode and optionally render it with the reference ghost."""
    if out:
        return render_policy(
            path, motion, out, seconds, mass_scale=mass_scale, seed=seed, push=push
        )
    act, version, env_config = load_actor(path)
    return run_episode(act, version, env_config, motion, seconds, mass_scale, seed, push).summary


def display_problem() -> str | None:
    """Return why MuJoCo's viewer cannot open a window here, or None where it can."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"
    import glfw  # what mujoco.viewer opens its window with; a failed init there exits Python

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        opened = glfw.init()
    if not opened:
        reason = "; ".join(str(w.message) for w in caught) or "glfw.init() failed"
        return f"cannot open a window ({reason})"
    glfw.terminate()
    return None


def view(
    path: str | Path,
    motion: str | None,
    mass_scale: float = 1.0,
    seed: int = 0,
    ghost_offset: float = 0.0,
    duration: float | None = None,
) -> int:
    """Run the policy live in MuJoCo's viewer, episode after episode, until the window closes.

    Returns the number of control steps shown; ``duration`` (s of wall time) ends it earlier.
    """
    import mujoco
    import mujoco.viewer

    from shared.motion.render import ghost_model

    act, _, env_config = load_actor(path)
    model = ghost_model()
    data = mujoco.MjData(model)
    end, shown = float("inf"), 0
    before = set(threading.enumerate())
    with mujoco.viewer.launch_passive(model, data) as viewer:
        window = set(threading.enumerate()) - before  # the viewer's own thread
        viewer.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING  # the camera follows Bob
        viewer.cam.trackbodyid = model.body("pelvis").id
        viewer.cam.distance, viewer.cam.azimuth, viewer.cam.elevation = 3.5, 150.0, -12.0
        while viewer.is_running() and time.monotonic() < end:
            env, obs = start_env(env_config, motion, mass_scale, seed)
            seed += 1
            done = False
            while viewer.is_running() and not done and time.monotonic() < end:
                started = time.perf_counter()
                bob, reference = env.sim.qpos[0], env.reference_state()[0][0]
                with viewer.lock():
                    data.qpos[: len(bob)] = bob
                    data.qpos[len(bob) :] = reference
                    data.qpos[len(bob) + 1] += ghost_offset
                    mujoco.mj_kinematics(model, data)
                viewer.sync()
                if shown == 0 and duration is not None:  # the clock starts with the window
                    end = time.monotonic() + duration
                obs, _, terminated, truncated, _ = env.step(act(obs))
                done = bool(terminated[0] or truncated[0])
                shown += 1
                time.sleep(max(0.0, env_config.control_dt - (time.perf_counter() - started)))
    for thread in window:  # let the window close before Python may exit (else it can crash)
        thread.join(timeout=10.0)
    return shown
