"""Where a clip's flights begin, and how high Bob's feet are at the humanoid's take-off."""

import mujoco
import numpy as np

from shared.motion.clip import load_clip
from shared.motion.humanoid import humanoid_lowest_points, humanoid_poses
from shared.motion.retarget import build_reference
from shared.motion.takeoff import FLIGHT_HEIGHT, flights, takeoff_gaps
from shared.robot.model import foot_sphere_geoms, load_model

DT = 1.0 / 60.0


def test_a_flight_runs_from_the_last_frame_on_the_ground_to_the_first_after():
    low = np.zeros(60)
    low[20:40] = 0.2  # 20 frames, 0.33 s, in the air
    low[50:53] = 0.2  # 3 frames, 0.05 s: a step, not a flight
    assert flights(low, DT) == [(19, 40)]
    assert takeoff_gaps(np.arange(60) / 1000.0, flights(low, DT)) == [0.019]


def test_a_clip_that_ends_or_starts_in_the_air_has_no_flight_there():
    low = np.zeros(40)
    low[:10] = low[30:] = 0.2
    assert flights(low, DT) == []
    low[15:25] = FLIGHT_HEIGHT  # at the threshold: still on the ground
    assert flights(low, DT) == []


def test_bob_leaves_the_floor_before_the_humanoid_in_the_jump():
    """His ankle stops 0.5 rad short of the humanoid's push-off: at the humanoid's last frame
    on the ground his feet are already 4-5 cm up, clamped or solved by IK; the walk never
    flies."""
    clip = load_clip("jump")
    plain, solved = build_reference(clip), build_reference(clip, limit_ik=True)
    assert 0.03 < plain.stats["feet_up_at_takeoff_m"] < 0.08
    assert 0.03 < solved.stats["feet_up_at_takeoff_m"] < 0.08
    assert build_reference(load_clip("walk")).stats["feet_up_at_takeoff_m"] == 0.0

    # the figure independently: the humanoid's take-off frame, Bob's spheres there
    ((takeoff, landing),) = flights(
        humanoid_lowest_points(humanoid_poses(clip)), float(clip.durations.mean())
    )
    assert 0.3 < takeoff / clip.frames < 0.5 < landing / clip.frames < 0.8
    model = load_model()
    data = mujoco.MjData(model)
    spheres = foot_sphere_geoms(model)
    data.qpos[:] = plain.at(clip.times[takeoff : takeoff + 1])[0][0]
    mujoco.mj_kinematics(model, data)
    assert (data.geom_xpos[spheres, 2] - model.geom_size[spheres, 0]).min() > 0.02
