"""The seed-stack part: stable-baselines3 PPO on SubprocVecEnv, beside `up` (issue 12, item 5).

The seed trained ``BobMimic-v0`` (the paper's settings) with SB3's PPO over 16 SubprocVecEnv
processes and 2 x 256 networks. This part does the same on this machine for a fixed wall time
and reports the env steps it trained per second; `run_benchmarks` sets it beside the system
part's `up` (the same settings, `--no-curriculum`) measured in the same run. stable-baselines3
is a benchmark dependency (the `bench` extra), not a runtime one.
"""

from __future__ import annotations

import time


def sb3_steps_per_s(seconds: float = 90.0, envs: int = 16) -> dict[str, float]:
    """Train SB3 PPO on ``envs`` SubprocVecEnv workers for ``seconds`` of wall time (after the
    workers are up); return its env steps per second."""
    try:
        from stable_baselines3 import PPO
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.vec_env import SubprocVecEnv
    except ImportError:
        raise SystemExit(
            "bobmimic bench sb3 needs stable-baselines3: pip install -e '.[bench]'"
        ) from None
    from shared.env.gym_env import BobMimicEnv  # BobMimic-v0's class: the workers import it

    class Clock(BaseCallback):
        """Stop training once ``seconds`` passed since the first step; keep the count."""

        def _on_training_start(self) -> None:
            self.started, self.first = time.monotonic(), self.num_timesteps

        def _on_step(self) -> bool:
            return time.monotonic() - self.started < seconds

    vec = make_vec_env(BobMimicEnv, n_envs=envs, vec_env_cls=SubprocVecEnv)
    try:
        model = PPO(
            "MlpPolicy",
            vec,
            n_steps=512,  # 8192 samples a batch at 16 workers, as the learner's
            batch_size=1024,
            n_epochs=5,
            policy_kwargs={"net_arch": [256, 256]},
            verbose=0,
        )
        clock = Clock()
        model.learn(total_timesteps=10**9, callback=clock)
        elapsed = time.monotonic() - clock.started
        return {"sb3_steps_per_s": (model.num_timesteps - clock.first) / elapsed, "envs": envs}
    finally:
        vec.close()
