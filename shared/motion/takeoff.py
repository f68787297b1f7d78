"""Where a clip's flights begin: Bob's feet against the humanoid's at its take-off.

At the end of the jump's push-off the humanoid stands on its fully extended ankles; Bob's ankles
stop at 0.5 rad, short of that (retargeting clamps or, with `limit_ik`, solves around the rest),
so on the retargeted clip his feet are off the floor before the humanoid's leave it, while the
clip's centre of mass goes on accelerating upward: a reset there starts Bob in the air, slower
than the clip's flight. ``feet_up_at_takeoff_m`` (each reference's figures) says how high his
feet are at the humanoid's last frame on the ground.

Keeping his feet down until then does not fit his legs either (tried, not kept:
docs/results/jump.md): his crouch is already at his knee and hip limits, so the pelvis cannot
come down over the push-off: it stalls short of the take-off and would have to leave the floor
at about 2 m/s from there.
"""

from __future__ import annotations

import numpy as np

FLIGHT_HEIGHT = 0.04
"""The humanoid is in the air where its lowest foot point is above this (m); on the ground
it stays below 0.035 m through the jump's crouch and push-off (its crouch floats 2-3 cm)."""
MIN_FLIGHT_SECONDS = 0.1
"""Shorter runs of frames above FLIGHT_HEIGHT are steps, not flights."""


def flights(humanoid_low: np.ndarray, dt: float) -> list[tuple[int, int]]:
    """Return the clip's flights as (take-off, landing) frame pairs: the last frame before
    each run of frames in the air and the first after it (frames: rows of ``humanoid_low``)."""
    air = humanoid_low > FLIGHT_HEIGHT
    out = []
    row = 1
    while row < len(air):
        if air[row] and not air[row - 1]:
            end = row
            while end < len(air) and air[end]:
                end += 1
            if end < len(air) and (end - row) * dt >= MIN_FLIGHT_SECONDS:
                out.append((row - 1, end))
            row = end
        row += 1
    return out


def takeoff_gaps(lows: np.ndarray, humanoid_flights: list[tuple[int, int]]) -> list[float]:
    """Return, per flight of the humanoid (`flights`), how far Bob's feet (his lowest foot
    points ``lows``, per frame) are above the floor at its take-off."""
    return [float(lows[a]) for a, _ in humanoid_flights]
