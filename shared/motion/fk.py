"""Batched forward kinematics of Bob with pytorch-kinematics, loaded from the committed MJCF."""

from __future__ import annotations

import mujoco
import numpy as np
import pytorch_kinematics as pk
import pytorch_kinematics.mjcf
import torch

from shared.motion import quat
from shared.robot.mjcf import MODEL_PATH
from shared.robot.model import ROOT_QPOS

# pytorch-kinematics keys its joint-type table by MuJoCo enum members, which recent MuJoCo's
# numpy joint types do not compare equal to: key the same table by plain integers.
pk.mjcf.JOINT_TYPE_MAP = {int(kind): name for kind, name in pk.mjcf.JOINT_TYPE_MAP.items()}


class BobFK:
    """World positions of all Bob bodies for batches of qpos, on the CPU in float64."""

    def __init__(self, model: mujoco.MjModel):
        self.chain = pk.build_chain_from_mjcf(MODEL_PATH.read_text(), body="pelvis")
        self.chain = self.chain.to(dtype=torch.float64)
        names = self.chain.get_joint_parameter_names()
        hinges = [model.joint(j).name for j in range(1, model.njnt)]
        self.order = [hinges.index(n) for n in names]  # chain parameter -> MJCF hinge index
        self.bodies = [model.body(b).name for b in range(1, model.nbody)]
        self.model = model
        self.pelvis_offset = model.body("pelvis").pos.copy()

    def body_positions(self, qpos: np.ndarray) -> np.ndarray:
        """Return [T, nbody-1, 3] world body positions for qpos rows [T, nq]."""
        hinges = torch.as_tensor(qpos[:, ROOT_QPOS:][:, self.order], dtype=torch.float64)
        frames = self.chain.forward_kinematics(hinges)
        # The chain is rooted at the pelvis body placed at its MJCF offset: re-root at the origin.
        local = (
            np.stack([frames[b].get_matrix()[:, :3, 3].numpy() for b in self.bodies], axis=1)
            - self.pelvis_offset
        )
        rotation = quat.to_matrix(qpos[:, 3:7])
        return np.einsum("tij,tbj->tbi", rotation, local) + qpos[:, None, :3]

    def agreement(self, qpos: np.ndarray, body_pos: np.ndarray, data: mujoco.MjData) -> float:
        """Return the largest distance between these positions and MuJoCo's own kinematics."""
        worst = 0.0
        for row, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_kinematics(self.model, data)
            worst = max(worst, float(np.abs(data.xpos[1:] - body_pos[row]).max()))
        return worst
