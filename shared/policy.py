"""A trained policy on disk: a run directory, its checkpoints folder or a ``ckpt-*.json``.

`load_policy` returns the newest checkpoint's model (or the one named by a ``ckpt-*.json``
path) with the environment config it was trained in (the ``learner_config.json`` beside it; a
policy without one is refused, since its actions mean nothing in another config); the learner's
warm start, distillation, offline evaluation, export and `bobmimic play` all read policies
through it.
"""

from __future__ import annotations

import json
from pathlib import Path

from shared.env.config import EnvConfig
from shared.rl.checkpoint import CheckpointError, list_checkpoints, load_checkpoint, load_latest
from shared.rl.model import ActorCritic
from shared.rl.serialize import model_from_metadata
from shared.rundir import RunDir


class PolicyError(RuntimeError):
    """No usable policy at the given path; the message says what was looked for."""


def learner_config_file(path: str | Path) -> Path:
    """Return the learner_config.json of the policy at ``path`` (as `load_policy` takes it):
    the run directory's, or the one beside its checkpoints."""
    path = Path(path)
    named = path.suffix == ".json" and path.is_file()
    folder = path.parent if named else RunDir(path).checkpoint_folder()
    configs = (RunDir(folder.parent).config("learner"), RunDir(folder).config("learner"))
    config_file = next((p for p in configs if p.is_file()), None)
    if config_file is None:
        looked = " and ".join(map(str, configs))
        raise PolicyError(
            f"no learner_config.json beside {folder} (looked for {looked}): the environment the "
            "policy was trained in is unknown; copy the run's learner_config.json beside it"
        )
    return config_file


def load_policy(path: str | Path) -> tuple[ActorCritic, int, EnvConfig]:
    """Return (model, version, env config) from a run directory, a checkpoints folder (their
    newest valid checkpoint) or a ``ckpt-*.json`` (that one)."""
    path = Path(path)
    named = path.suffix == ".json" and path.is_file()
    folder = path.parent if named else RunDir(path).checkpoint_folder()
    candidates = [path] if named else list_checkpoints(folder)
    if not candidates:
        raise PolicyError(f"no checkpoint (ckpt-*.json) in {folder}")
    env = EnvConfig.from_dict(json.loads(learner_config_file(path).read_text())["env"])
    model = _model_of(candidates)
    try:  # load_latest itself falls back past corrupt checkpoints
        checkpoint = load_checkpoint(path, model) if named else load_latest(folder, model)
    except (CheckpointError, OSError) as err:
        raise PolicyError(f"no usable checkpoint at {path}: {err}") from err
    model.eval()
    return model, checkpoint.version, env


def _model_of(candidates: list[Path]) -> ActorCritic:
    """Return a fresh model of the shape the first readable checkpoint JSON describes (newest
    first: a torn newest falls back to the one before it)."""
    errors = []
    for candidate in candidates:
        try:
            return model_from_metadata(json.loads(candidate.read_text())["model"])
        except (OSError, ValueError, KeyError, TypeError) as err:
            errors.append(f"{candidate.name}: {err!r}")
    raise PolicyError(f"no readable checkpoint: {'; '.join(errors)}")
