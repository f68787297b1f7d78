"""`bobmimic export`: a trained policy as an ONNX graph, and that graph as a policy again.

The graph maps raw observations to the actor's deterministic mean action, with the learner's
running normaliser and its clip baked in:

    action = actor(clip((obs - mean) / sqrt(var + eps), -obs_clip, obs_clip))

- input ``obs``: float32 [batch, obs_dim], the environment's raw observation (SI units), laid
  out as the ``observation`` metadata says, less any critic-only inputs at its end (the policy
  never reads them; ``obs_dim`` counts the inputs the graph takes);
- output ``action``: float32 [batch, act_dim], the Gaussian mean: normalised PD targets of the
  driven joints (``action_joints``), to be clipped to [-1, 1] as the environment does.

The model's metadata (``metadata_props``, all strings) carries what another tool needs to build
the input and read the output: ``observation`` (the table of ``shared/env/observation.py``),
``obs_dim``, ``act_dim``, ``observation_joints`` and ``action_joints`` (JSON lists, MJCF order),
``motions`` (JSON list: the order of the skill one-hot), ``action_mode``, ``control_dt``,
``policy_version`` and ``env_config`` (the full environment config as JSON, from which
``bobmimic play FILE.onnx`` rebuilds the environment).
"""

from __future__ import annotations

import contextlib
import json
import logging
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from shared.env import observation
from shared.env.config import EnvConfig
from shared.rl.model import ActorCritic
from shared.robot.model import joint_table

FORMAT = "bobmimic.onnx_policy/1"
INPUT, OUTPUT = "obs", "action"
# torch 2.13's FutureWarning from inside its own torch.onnx.export, matched by its start
LEAFSPEC_WARNING = r"`?isinstance\(treespec, LeafSpec\)`? is deprecated"
ACTION_DOC = (
    "Gaussian mean action: normalised PD targets of the driven joints (action_joints order); "
    "clip to [-1, 1] before use. action_mode 'range' maps -1..1 over each joint's range, "
    "'residual' adds half the range times it to the reference pose."
)


class MeanAction(nn.Module):
    """The actor's deterministic path: normaliser, clip, MLP (what the ONNX graph holds)."""

    def __init__(self, model: ActorCritic) -> None:
        super().__init__()
        self.model = model

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Return the mean action for raw observations [batch, obs_dim]."""
        return self.model.mean_action(obs)


def observation_table() -> str:
    """Return the observation layout table of `shared.env.observation`, as its docstring has it."""
    lines = (observation.__doc__ or "").splitlines()
    return "\n".join(line for line in lines if line.startswith("|"))


def metadata(model: ActorCritic, env: EnvConfig, version: int) -> dict[str, str]:
    """Return the ONNX metadata properties of an exported policy (every value a string)."""
    table = joint_table()
    return {
        "format": FORMAT,
        "observation": observation_table(),
        "obs_dim": str(model.policy_dim),
        "act_dim": str(model.act_dim),
        "obs_clip": str(model.obs_clip),
        "observation_joints": json.dumps(list(table.names)),
        "action_joints": json.dumps(list(table.driven_names)),
        "action": ACTION_DOC,
        "motions": json.dumps(list(env.motions)),
        "action_mode": env.action_mode,
        "control_dt": repr(env.control_dt),
        "policy_version": str(version),
        "env_config": json.dumps(env.to_dict()),
    }


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Hide the exporter's notes about optional torchvision operators (not used here) and
    torch's warning about its own use of the deprecated ``LeafSpec`` (nothing a user can do)."""
    logger = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", LEAFSPEC_WARNING, FutureWarning)
            yield
    finally:
        logger.setLevel(level)


def write_onnx(model: ActorCritic, env: EnvConfig, version: int, out: str | Path) -> Path:
    """Export the model's mean action (normaliser inside) to ``out`` with its metadata."""
    import onnx

    module = MeanAction(model).eval()
    example = torch.zeros(2, model.policy_dim)
    with _quiet_exporter(), torch.no_grad():
        program = torch.onnx.export(
            module,
            (example,),
            input_names=[INPUT],
            output_names=[OUTPUT],
            dynamic_shapes={"obs": {0: torch.export.Dim("batch")}},
            dynamo=True,
            verbose=False,
        )
    proto = program.model_proto
    proto.doc_string = (__doc__ or "").strip()
    shapes = f"{INPUT} [batch, {model.policy_dim}] -> {OUTPUT} [batch, {model.act_dim}]"
    proto.graph.doc_string = shapes
    onnx.helper.set_model_props(proto, metadata(model, env, version))
    onnx.checker.check_model(proto)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(proto, out)
    return out


class OnnxPolicy:
    """An exported policy run by onnxruntime: raw observations in, mean actions out."""

    def __init__(self, path: str | Path) -> None:
        import onnxruntime

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 1  # one small MLP: threads cost more than they give
        self.session = onnxruntime.InferenceSession(
            str(path), options, providers=["CPUExecutionProvider"]
        )
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        if self.metadata.get("format") != FORMAT:
            raise ValueError(f"{path} is not a bobmimic policy (format {FORMAT!r} missing)")
        self.obs_dim = int(self.metadata["obs_dim"])
        """The inputs the graph takes: the observation less any critic-only ones at its end."""

    @property
    def env_config(self) -> EnvConfig:
        """Return the environment config the policy was trained in."""
        return EnvConfig.from_dict(json.loads(self.metadata["env_config"]))

    @property
    def version(self) -> int:
        """Return the policy version the file was exported from."""
        return int(self.metadata["policy_version"])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Return the mean actions [batch, act_dim] for observations [batch, obs_dim] (an
        environment's whole observation: critic-only inputs at its end are left out)."""
        inputs = np.asarray(obs, dtype=np.float32)[:, : self.obs_dim]
        return self.session.run([OUTPUT], {INPUT: inputs})[0]


def real_observations(
    model: ActorCritic, env_config: EnvConfig, motions: Sequence[str], steps: int, seed: int = 0
) -> np.ndarray:
    """Return observations [n, obs_dim] of the policy driving 4 environments per motion."""
    from shared.env.vec_env import BobVecEnv

    rows = []
    for motion in motions:
        env = BobVecEnv(env_config, 4, seed=seed, diagnostics=False)
        env.pinned_motion = env_config.motions.index(motion)
        obs = env.reset()
        for _ in range(steps):
            rows.append(obs)
            with torch.no_grad():
                action = model.mean_action(torch.from_numpy(obs)).numpy()
            obs = env.step(action)[0]
    return np.concatenate(rows)


def export(
    policy: str | Path, out: str | Path, motions: Sequence[str] | None = None, steps: int = 100
) -> dict:
    """Export a policy folder to ONNX and check the file against torch on real observations."""
    from shared.policy import PolicyError, load_policy

    model, version, env_config = load_policy(policy)
    motions = list(motions or env_config.motions)
    unknown = [m for m in motions if m not in env_config.motions]
    if unknown:
        raise PolicyError(f"the policy was trained on {list(env_config.motions)}, not {unknown}")
    path = write_onnx(model, env_config, version, out)
    obs = real_observations(model, env_config, motions, steps)
    with torch.no_grad():
        expected = model.mean_action(torch.from_numpy(obs)).numpy()
    difference = float(np.abs(OnnxPolicy(path)(obs) - expected).max())
    return {
        "onnx": str(path),
        "bytes": path.stat().st_size,
        "version": version,
        INPUT: [-1, model.policy_dim],
        OUTPUT: [-1, model.act_dim],
        "motions": list(env_config.motions),
        "checked_observations": len(obs),
        "checked_motions": motions,
        "max_abs_difference": difference,
    }
