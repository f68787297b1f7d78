"""Renders of a policy: Bob with his reference as a ghost, figures on the frames, MP4 and GIF."""

import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from services.play import render_policy
from shared.motion.render import GHOST_RGBA, ghost_model

POLICY = Path(__file__).resolve().parents[1] / "policies" / "walk"


def green_share(frame: np.ndarray) -> float:
    """Return the share of pixels where green clearly dominates (the ghost's colour)."""
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return float(np.mean((g > r + 40) & (g > b + 40)))


def test_the_ghost_model_is_bob_twice_and_the_ghost_touches_nothing(bob_model):
    model = ghost_model()
    assert model.nq == 2 * bob_model.nq and model.nu == bob_model.nu
    ghost = model.geom_bodyid >= bob_model.nbody  # the ghost's bodies follow Bob's
    assert ghost.sum() == 23  # Bob's visual geoms, without his 30 collision spheres
    assert not model.geom_contype[ghost].any() and not model.geom_conaffinity[ghost].any()
    assert np.all(model.geom_rgba[ghost, 3] == float(GHOST_RGBA.split()[3]))
    assert np.all(model.geom_rgba[~ghost, 3] > 0.35)  # Bob himself is unchanged


def test_render_policy_writes_a_gif_with_the_ghost_and_an_mp4_without(tmp_path):
    gif = render_policy(
        POLICY,
        "walk",
        tmp_path / "walk.gif",
        seconds=0.5,
        ghost=True,
        width=640,
        height=360,
        ghost_offset=1.0,
        progress=None,
    )
    mp4 = render_policy(
        POLICY, "walk", tmp_path / "walk.mp4", seconds=0.5, ghost=False, progress=None
    )
    frames = iio.imread(gif["out"], index=None)[..., :3]
    assert frames.shape == (15, 360, 640, 3)  # 30 steps, every second one
    assert green_share(frames[-1]) > 0.005
    video = iio.imread(mp4["out"], index=None)
    assert video.shape[1:] == (360, 640, 3) and green_share(video[-1]) < 0.0005
    assert video[-1][8:60, 8:200].max() > 240  # the figures, in white, top left
    beside = json.loads(Path(gif["summary_file"]).read_text())
    assert beside["steps"] == 30 and beside["motion"] == "walk" and beside["out"] == gif["out"]
    assert gif["summary_file"] == str(tmp_path / "walk.gif.json")
