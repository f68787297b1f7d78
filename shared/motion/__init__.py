"""DeepMimic clips, retargeting onto Bob, and reference trajectories."""
