"""Bob: the .rbs converter, the committed MJCF, joint tables and mass scaling.

Imports `shared.assets`, and `shared.motion`'s DeepMimic character for the torque limits.
"""
