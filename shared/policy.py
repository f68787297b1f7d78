"""A trained policy on disk: a run directory, its checkpoints folder or a ``ckpt-*.json``.

`load_policy` returns the newest checkpoint's model with the environment config it was trained
in (the ``learner_config.json`` beside it); the learner's warm start, distillation, offline
evaluation, export and `bobmimic play` all read policies through it.
"""

from __future__ import annotations

import json
from pathlib import Path

from shared.env.config import EnvConfig
from shared.rl.checkpoint import list_checkpoints, load_latest
from shared.rl.model import ActorCritic
from shared.rl.serialize import model_from_metadata
from shared.rundir import RunDir


class PolicyError(RuntimeError):
    """No usable policy at the given path; the message says what was looked for."""


def load_policy(path: str | Path) -> tuple[ActorCritic, int, EnvConfig]:
    """Return (model, version, env config) from a run directory or a checkpoints folder."""
    path = Path(path)
    folder = RunDir(path).checkpoint_folder()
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
            for p in (RunDir(folder.parent).config("learner"), RunDir(folder).config("learner"))
            if p.is_file()
        ),
        None,
    )
    env = EnvConfig()
    if config_file is not None:
        env = EnvConfig.from_dict(json.loads(config_file.read_text())["env"])
    model.eval()
    return model, checkpoint.version, env
