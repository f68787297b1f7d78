"""The seam of a clip stitched from two halves, found and mended before retargeting."""

import contextlib
import dataclasses
import io
import json

import numpy as np
import pytest

from services.cli import main
from services.distill import student_env
from shared.env.config import EnvConfig
from shared.env.vec_env import BobVecEnv
from shared.motion import quat
from shared.motion.cache import reference_key
from shared.motion.clip import Clip, load_clip
from shared.motion.seams import excess_steps, mend_seam
from shared.robot.constants import CONTROL_DT

Z, X = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])


def _turning(frames: int, step: float, jump: float, at: int, axis: np.ndarray) -> np.ndarray:
    """Return quaternions turning ``step`` rad a frame about ``axis``, ``jump`` more at step
    ``at`` (between frames at and at + 1)."""
    angles = step * np.arange(frames) + jump * (np.arange(frames) > at)
    return quat.from_axis_angle(axis, angles)


def _steps(q: np.ndarray) -> np.ndarray:
    """Return the angle of each frame-to-frame rotation."""
    return quat.angle(quat.mul(q[1:], quat.conj(q[:-1])))


def _stitched(frames: int = 30, at: int = 12) -> Clip:
    """A clip whose rotations and elbow turn evenly but for one jump at step ``at``."""
    return Clip(
        name="stitched",
        loop="wrap",
        durations=np.full(frames, 1.0 / 30.0),
        root_pos=np.zeros((frames, 3)),
        root_quat=_turning(frames, 0.05, 0.3, at, Z),
        spherical={"chest": _turning(frames, -0.02, 0.2, at, X)},
        revolute={"right_elbow": 0.01 * np.arange(frames) + 0.4 * (np.arange(frames) > at)},
    )


def test_the_jump_is_found_and_spread_over_the_span_on_each_side():
    """A jump of 0.3 rad at step 12 of an even turn of 0.05 a frame: after mending, the seam's
    step is its neighbours' (exactly, as turns about one axis commute), each step within the
    span (0.2 s: 6 frames a side) carries 1/12 of the jump, and frames farther away are
    untouched, so the clip's total turn is kept."""
    clip = _stitched()
    mended, seam = mend_seam(clip)
    assert seam == 12 and int(np.argmax(excess_steps(clip))) == 12
    steps = _steps(mended.root_quat)
    assert steps[12] == pytest.approx(0.05, abs=1e-9)
    within = [*range(6, 12), *range(13, 19)]
    assert steps[within] == pytest.approx(0.05 + 0.3 / 12, abs=1e-9)
    outside = [*range(0, 6), *range(19, 29)]
    assert steps[outside] == pytest.approx(0.05, abs=1e-9)
    far = [*range(0, 6), *range(19, 30)]
    assert np.allclose(mended.root_quat[far], clip.root_quat[far])
    assert _steps(mended.spherical["chest"])[12] == pytest.approx(0.02, abs=1e-9)
    elbow = np.diff(mended.revolute["right_elbow"])
    assert elbow[12] == pytest.approx(0.01) and elbow[within] == pytest.approx(0.01 + 0.4 / 12)
    assert np.allclose(np.linalg.norm(mended.root_quat, axis=1), 1.0)
    assert np.array_equal(mended.root_pos, clip.root_pos)


def test_an_even_clip_has_nothing_to_mend():
    """Without a jump every step matches its neighbours: mending changes nothing."""
    clip = _stitched()
    clip = dataclasses.replace(
        clip,
        root_quat=_turning(30, 0.05, 0.0, 12, Z),
        spherical={"chest": _turning(30, -0.02, 0.0, 12, X)},
        revolute={"right_elbow": 0.01 * np.arange(30)},
    )
    mended, _ = mend_seam(clip)
    assert np.allclose(mended.root_quat, clip.root_quat)
    assert np.allclose(mended.revolute["right_elbow"], clip.revolute["right_elbow"])
    with pytest.raises(ValueError, match="needs 4"):
        mend_seam(dataclasses.replace(clip, durations=np.ones(3)))


def test_the_runs_seam_lies_where_its_mirrored_halves_meet():
    """DeepMimic's run: frame 12 is frame 0 mirrored, and the step from 11 to 12 turns the
    pelvis 0.19 rad, three times the clip's median step; mended, it turns no more than the
    clip's other steps do."""
    run = load_clip("run")
    steps = _steps(run.root_quat)
    assert int(np.argmax(steps)) == 11 and steps[11] > 3 * np.median(steps)
    mended, seam = mend_seam(run)
    assert seam == 11
    after = _steps(mended.root_quat)
    assert after[11] < 0.1 and after[11] <= np.delete(steps, 11).max()


def _spin(env: BobVecEnv, motion: int, phases: np.ndarray) -> np.ndarray:
    """Return the reference pelvis' angular speed (rad/s) at each of ``phases``."""
    times = phases * env.references[motion].duration
    _qpos, qvel, _ = env.references[motion].at(times)
    return np.linalg.norm(qvel[:, 3:6], axis=1)


def test_the_environment_mends_only_the_clips_it_names():
    """With the run's seam mended the starts across it no longer spin Bob's pelvis at 5.5
    rad/s, twice as fast as anywhere else in the clip (the rate no action arrests before the
    0.5 m rule), but no faster than elsewhere; the walk beside it, not named, is the walk as
    shipped; the setting survives the config's round trip and keys the cache."""
    phases = np.linspace(0.0, 1.0, 400, endpoint=False)
    across = (phases >= 0.44) & (phases <= 0.5)
    config = EnvConfig(motions=("walk", "run"), mend_seams=("run",))
    mended = BobVecEnv(config, num_envs=1)
    plain = BobVecEnv(dataclasses.replace(config, mend_seams=()), num_envs=1)
    shipped, spread = _spin(plain, 1, phases), _spin(mended, 1, phases)
    elsewhere = shipped[(phases < 0.4) | (phases > 0.55)].max()
    assert shipped[across].max() > 1.8 * elsewhere
    assert spread[across].max() <= elsewhere
    assert np.array_equal(mended.references[0].qpos, plain.references[0].qpos)
    assert EnvConfig.from_dict(config.to_dict()) == config
    assert reference_key("run", CONTROL_DT, None, False, True) != reference_key(
        "run", CONTROL_DT, None, False, False
    )


def test_the_student_learns_each_clip_as_its_teacher_did():
    run = (None, EnvConfig(motions=("run",), mend_seams=("run",)))
    walk = (None, EnvConfig(motions=("walk",), mend_seams=("run",)))
    assert student_env([walk, run]).mend_seams == ("run",)
    assert student_env([walk]).mend_seams == ()


def _retarget(*flags: str) -> str:
    """Return what `bobmimic retarget --motion run` prints with ``flags``."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["retarget", "--motion", "run", *flags]) == 0
    return out.getvalue()


def test_retarget_says_where_it_mended_and_how_fast_the_pelvis_spins():
    """The figures name the reference's fastest pelvis spin and its phase: the run's seam
    (phase 0.46-0.5) as shipped, somewhere else once mended, and slower; with the mend, what
    it did at the pelvis, as the clip's own steps give it (`_steps`)."""
    assert "seam mended between frames 11 and 12" in _retarget("--mend-seam")
    shipped, mended = (
        json.loads(_retarget("--json")),
        json.loads(_retarget("--json", "--mend-seam")),
    )
    steps = _steps(load_clip("run").root_quat)
    assert shipped["seam"] is None
    assert mended["seam"] == pytest.approx(
        {
            "frame": 11,
            "root_step_rad": steps[11],
            "median_root_step_rad": np.median(steps),
            "mended_root_step_rad": _steps(mend_seam(load_clip("run"))[0].root_quat)[11],
        }
    )
    assert 0.46 < shipped["root_spin_max_phase"] < 0.5 and shipped["root_spin_max_rad_s"] > 5.0
    assert mended["root_spin_max_rad_s"] < 0.6 * shipped["root_spin_max_rad_s"]
    assert not 0.46 < mended["root_spin_max_phase"] < 0.5
