"""The learner service: chunks in, `shared.rl` PPO updates, weights out, checkpoints.

Imports `shared` and `services.common`.
"""
