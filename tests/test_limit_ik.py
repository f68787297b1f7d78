"""Frames past Bob's joint limits solved by whole-body IK (`env.limit_ik`), checked on the jump."""

import contextlib
import dataclasses
import io
import json

import mujoco
import numpy as np
import pytest

from services.cli import main
from shared.env.config import EnvConfig
from shared.env.vec_env import BobVecEnv
from shared.motion.clip import load_clip
from shared.motion.limit_ik import solve_clamped_frames
from shared.motion.retarget import build_reference, hinge_angles
from shared.robot.model import foot_sphere_geoms, joint_table


@pytest.fixture(scope="module")
def jump():
    """The jump's reference clamped (the paper's) and solved."""
    clip = load_clip("jump")
    return build_reference(clip), build_reference(clip, limit_ik=True)


def _spheres(model, qpos):
    """Return the foot spheres' centres [T, S, 3] and their bottoms' heights [T, S]."""
    data, spheres = mujoco.MjData(model), foot_sphere_geoms(model)
    centres = []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        centres.append(data.geom_xpos[spheres].copy())
    centres = np.array(centres)
    return centres, centres[..., 2] - model.geom_size[spheres, 0]


def test_the_solve_keeps_every_hinge_within_its_limits(jump):
    table = joint_table()
    solved = jump[1].qpos[:, 7:]
    assert (solved >= table.lower - 1e-9).all() and (solved <= table.upper + 1e-9).all()


def test_the_crouch_feet_leave_the_floor_and_come_back_where_the_clip_has_them(jump, bob_model):
    """In the crouch (the clip's frames 24-40, where the ankles clamp by 0.2-0.58 rad) the clamped
    toes are 4-5 cm in the floor and the feet 15-20 cm from where the unclamped angles put them;
    solved, neither."""
    clamped, solved = jump
    crouch = slice(24, 41)
    unclamped = clamped.qpos.copy()
    # the same frames unclamped: the hinge angles before clamping, on the clamped reference's
    # root (the reference's rows are the clip's frames at the clip's own 1/60 s here)
    assert clamped.qpos.shape[0] == load_clip("jump").frames
    unclamped[:, 7:] = hinge_angles(bob_model, load_clip("jump")).unclamped
    targets, _ = _spheres(bob_model, unclamped[crouch])
    for reference, deepest_mm, far_mm in ((clamped, -40, 100), (solved, -10, 60)):
        centres, bottoms = _spheres(bob_model, reference.qpos[crouch])
        distance = np.linalg.norm(centres - targets, axis=2).mean(axis=1)
        if reference is clamped:
            assert bottoms.min() * 1000 < deepest_mm and distance.mean() * 1000 > far_mm
        else:
            assert bottoms.min() * 1000 > deepest_mm and distance.mean() * 1000 < far_mm


def test_frames_that_clamp_nothing_come_out_unchanged(jump):
    """The first half of the flight (frames 50-60) clamps nothing, and neither do its neighbours
    (the second half does: the loop's closing ramp pushes a hip past its limit there)."""
    clamped, solved = jump
    flight = slice(50, 61)
    assert np.abs(solved.qpos[flight] - clamped.qpos[flight]).max() < 1e-9
    assert np.abs(solved.qpos - clamped.qpos).max() > 0.05  # and the crouch did change


def test_a_pose_within_the_limits_is_its_own_solution(bob_model):
    qpos = np.zeros((3, bob_model.nq))
    qpos[:, 2], qpos[:, 3] = 0.9, 1.0
    assert np.array_equal(solve_clamped_frames(bob_model, qpos, qpos.copy()), qpos)


def test_the_environment_solves_only_the_motions_it_names():
    config = EnvConfig(motions=("walk", "jump"), limit_ik=("jump",))
    env = BobVecEnv(config, num_envs=1)
    assert env.references[1].stats["limit_ik"] and not env.references[0].stats["limit_ik"]
    plain = BobVecEnv(dataclasses.replace(config, limit_ik=()), num_envs=1)
    assert np.array_equal(env.references[0].qpos, plain.references[0].qpos)
    assert not np.array_equal(env.references[1].qpos, plain.references[1].qpos)
    assert EnvConfig.from_dict(config.to_dict()) == config


def test_retarget_reports_the_solved_clip():
    """`bobmimic retarget --limit-ik --json` prints the solved reference's figures."""
    figures = {}
    for flags in ((), ("--limit-ik",)):
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            assert main(["retarget", "--motion", "jump", "--json", *flags]) == 0
        figures[flags] = json.loads(out.getvalue())
    plain, solved = figures[()], figures[("--limit-ik",)]
    assert not plain["limit_ik"] and solved["limit_ik"]
    assert solved["foot_penetration_m"] < 0.6 * plain["foot_penetration_m"]
    assert plain["feet_off_clip_m"] > 0.15 and solved["feet_off_clip_m"] < 0.05
    # what clamping did, in the clip's own frames: the ankles most, then the hips
    largest = plain["largest_clamp_rad"]
    assert list(largest)[0].endswith("Ankle_1") and 0.5 < largest[list(largest)[0]] < 0.7
    assert 0.2 < largest["lHip_1"] < 0.3 and largest == solved["largest_clamp_rad"]
