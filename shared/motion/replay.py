"""Replay a retargeted clip: Bob beside the DeepMimic humanoid, as poses for the renderer."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from shared.motion.clip import Clip, interpolate
from shared.motion.humanoid import humanoid_qpos, scene_model
from shared.motion.render import render_frames
from shared.motion.retarget import Reference

SIDE_OFFSET = np.array([0.0, -1.0, 0.0])


def replay_poses(
    clip: Clip, reference: Reference, assets: str | Path | None = None, cycles: int = 1
) -> tuple[mujoco.MjModel, list[np.ndarray]]:
    """Return the scene model and its qpos rows replaying ``cycles`` cycles of the clip."""
    model = scene_model(assets, SIDE_OFFSET)
    steps = int(np.ceil(cycles * reference.duration / reference.dt))
    times = np.arange(steps) * reference.dt
    bob_qpos = reference.at(times)[0]
    _, tau = reference.phase_time(times)
    samples = interpolate(clip, tau)
    cycle_index = np.floor(times / reference.duration) if clip.loop == "wrap" else 0 * times
    raw_offset = clip.root_pos[-1] - clip.root_pos[0]
    raw_offset[2] = 0.0
    poses = []
    for row in range(steps):
        qpos = np.zeros(model.nq)
        qpos[: len(bob_qpos[row])] = bob_qpos[row]
        offset = SIDE_OFFSET + cycle_index[row] * raw_offset * (clip.loop == "wrap")
        for address, values in humanoid_qpos(model, samples, row, offset).items():
            qpos[address : address + len(values)] = values
        poses.append(qpos)
    return model, poses


def midpoint_target(model: mujoco.MjModel):
    """Return a camera target between Bob's pelvis and the humanoid's root."""
    bob, humanoid = model.body("pelvis").id, model.body("dm_root").id

    def target(data: mujoco.MjData) -> np.ndarray:
        point = 0.5 * (data.xpos[bob] + data.xpos[humanoid])
        point[2] = 0.8
        return point

    return target


def render_replay(model, poses, target, width: int, height: int, quiet: bool = False):
    """Render the replay poses with a progress bar (on stderr) unless ``quiet``."""
    return render_frames(model, poses, target, width, height, progress=None if quiet else "render")
