"""Actor-critic, observation normaliser, chunk recording, rollout storage, GAE and PPO.

Imports `shared.env` (for distillation's rollouts) only, never Zenoh or services: the
learner, actor and evaluator services wrap this package.
"""

from shared.rl.checkpoint import Checkpoint, CheckpointError, load_latest, save_checkpoint
from shared.rl.chunk import ChunkBuilder
from shared.rl.config import PPOConfig
from shared.rl.device import resolve_device
from shared.rl.gae import compute_gae
from shared.rl.model import ActorCritic, RunningNormalizer
from shared.rl.ppo import PPO
from shared.rl.serialize import WeightsError, load_weights, model_from_bytes, weights_to_bytes
from shared.rl.storage import Batch, RolloutStorage, StorageFullError, iterate_minibatches
from shared.rl.tblog import UpdateLogger

__all__ = [
    "PPO",
    "ActorCritic",
    "Batch",
    "Checkpoint",
    "CheckpointError",
    "ChunkBuilder",
    "PPOConfig",
    "RolloutStorage",
    "RunningNormalizer",
    "StorageFullError",
    "UpdateLogger",
    "WeightsError",
    "compute_gae",
    "iterate_minibatches",
    "load_latest",
    "load_weights",
    "model_from_bytes",
    "resolve_device",
    "save_checkpoint",
    "weights_to_bytes",
]
