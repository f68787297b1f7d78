"""Where episodes start: random state initialisation (RSI), uniform or weighted by failures.

Uniform RSI (DeepMimic, the paper) hands every start phase the same share of episodes, but not
of samples: a start that fails within 0.3 s adds 20 samples where one that lasts 10 s adds 600.
A jump policy trained so succeeds from every phase but the crouch and take-off, the 24 % of
starts it never learns because they are 2 % of what it trains on. Failure-weighted RSI draws a
share of the starts in proportion to each phase bin's recent fall rate, so the phases that fail
get the episodes, and the policy the samples, until they stop failing.
"""

from __future__ import annotations

import numpy as np

BINS = 20
"""Phase bins per motion."""
RATE = 0.05
"""Weight of one episode's outcome in its bin's running fall rate."""


class StartSampler:
    """Draw each episode's start as a fraction of its clip, and learn where starts fail."""

    def __init__(self, motions: int, weighting: float) -> None:
        """``weighting``: share of starts drawn by fall rate (0: the paper's uniform RSI)."""
        if not 0.0 <= weighting <= 1.0:
            raise ValueError(f"start_weighting must lie in [0, 1], got {weighting}")
        self.weighting = weighting
        self.fall_rate = np.zeros((motions, BINS))

    def draw(self, rng: np.random.Generator, motion: int, top: float) -> float:
        """Return a start fraction in [0, top) of motion's clip.

        Off, or before any fall, this is one uniform draw: the paper's RSI, draw for draw.
        """
        rates = self.fall_rate[motion]
        if self.weighting == 0.0 or rates.sum() == 0.0 or rng.random() >= self.weighting:
            return rng.uniform(0.0, top)
        b = rng.choice(BINS, p=rates / rates.sum())
        return (b + rng.random()) / BINS * top

    def record(self, motion: int, fraction: float, top: float, fell: bool) -> None:
        """Fold one episode's outcome (did it fall?) into the fall rate of its start's bin."""
        b = min(int(fraction / top * BINS), BINS - 1)
        self.fall_rate[motion, b] += RATE * (float(fell) - self.fall_rate[motion, b])
