"""DeepMimic clips, retargeting onto Bob, and reference trajectories.

Imports `shared.assets` and `shared.robot`.
"""
