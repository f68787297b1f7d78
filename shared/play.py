"""`bobmimic play`: run a trained policy deterministically, report it, and render it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from shared.env.config import EnvConfig
from shared.env.vec_env import BobVecEnv
from shared.rl.checkpoint import list_checkpoints, load_latest
from shared.rl.serialize import model_from_metadata


class PolicyError(RuntimeError):
    """No usable policy at the given path; the message says what was looked for."""


def load_policy(path: str | Path):
    """Return (model, version, env config) from a run directory or a checkpoints folder."""
    path = Path(path)
    folder = path / "checkpoints" if (path / "checkpoints").is_dir() else path
    if path.suffix == ".json" and path.is_file():
        folder = path.parent
    candidates = list_checkpoints(folder)
    if not candidates:
        raise PolicyError(f"no checkpoint (ckpt-*.json) in {folder}")
    model = model_from_metadata(json.loads(candidates[0].read_text())["model"])
    checkpoint = load_latest(folder, model)
    config_file = next(
        (
            p
            for p in (folder.parent / "learner_config.json", folder / "learner_config.json")
            if p.is_file()
        ),
        None,
    )
    env = EnvConfig()
    if config_file is not None:
        env = EnvConfig.from_dict(json.loads(config_file.read_text())["env"])
    model.eval()
    return model, checkpoint.version, env


def play(
    path: str | Path,
    motion: str | None,
    seconds: float,
    out: str | None,
    mass_scale: float = 1.0,
    seed: int = 0,
) -> dict:
    """Run one deterministic episode per motion and optionally render the first one."""
    model, version, env_config = load_policy(path)
    if motion is not None and motion not in env_config.motions:
        raise PolicyError(f"the policy was trained on {list(env_config.motions)}, not {motion!r}")
    env = BobVecEnv(env_config, 1, seed=seed)
    env.set_mass_scale(mass_scale)
    obs = env.reset()
    if motion is not None:  # restart until the drawn episode is the asked motion
        while env_config.motions[env.state.motion[0]] != motion:
            obs = env.reset()
    poses, steps, total = [], 0, 0.0
    errors, saturated, target_steps = [], [], []
    limits, targets = env.model.actuator_forcerange[:, 1], None
    for _ in range(int(seconds / env_config.control_dt)):
        poses.append(env.datas[0].qpos.copy())
        with torch.no_grad():
            action = model.act(torch.from_numpy(obs), deterministic=True)[0].numpy()
        obs, reward, terminated, truncated, info = env.step(action)
        steps, total = steps + 1, total + float(reward[0])
        errors.append(float(info["body_error_m"][0]))
        saturated.append(np.abs(env.datas[0].actuator_force) >= 0.99 * limits)
        if targets is not None:  # how far the PD targets jump per step (jitter shows here)
            target_steps.append(np.abs(env.datas[0].ctrl - targets))
        targets = env.datas[0].ctrl.copy()
        if terminated[0] or truncated[0]:
            break
    names = [env.model.actuator(i).name for i in range(env.model.nu)]
    saturation = np.mean(saturated, axis=0)
    jumps = np.mean(target_steps, axis=0) if target_steps else np.zeros(env.model.nu)
    summary = {
        "version": version,
        "motion": env_config.motions[int(info["motion"][0])],
        "steps": steps,
        "seconds": steps * env_config.control_dt,
        "return": total,
        "fell": bool(info["fell"][0]),
        "body_pos_error_mm": 1000 * float(np.mean(errors)),
        # servos at their torque limit: the share of steps, for the most saturated five
        "saturated": {names[i]: float(saturation[i]) for i in np.argsort(-saturation)[:5]},
        # mean |PD target change| per step (rad), for the five that jump most
        "target_step_rad": {names[i]: float(jumps[i]) for i in np.argsort(-jumps)[:5]},
    }
    if out:
        from shared.motion.render import render_frames, write_media

        images = render_frames(env.model, poses[::2], lambda d: d.xpos[1], progress="render")
        write_media(images, out, fps=1.0 / (2 * env_config.control_dt))
        summary["out"] = out
    return summary
