"""`bobmimic bench`: speed figures measured in one run, reported as ratios to raw physics."""
