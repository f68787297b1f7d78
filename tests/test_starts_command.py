"""`bobmimic starts`: Bob's own state against the clip's, one part at a time."""

import contextlib
import io
import json

import numpy as np

from services.cli import main
from services.starts import CLIP, OWN, compose, state_parts
from shared.robot.model import joint_table


def random_states(seed: int):
    """Return Bob's parts and two random (qpos, qvel) states, his own and the clip's."""
    table = joint_table()
    nq, nv = 7 + len(table.names), 6 + len(table.names)
    rng = np.random.default_rng(seed)
    own = (rng.normal(size=nq), rng.normal(size=nv))
    clip = (rng.normal(size=nq), rng.normal(size=nv))
    return state_parts(table), own, clip


def test_each_start_is_bobs_own_state_with_one_part_of_the_clips():
    parts, own, clip = random_states(0)
    nq, nv = len(own[0]), len(own[1])
    starts = compose(own, clip, parts)
    assert len(starts) == 2 + len(parts)
    # every coordinate but the root's horizontal place is in exactly one part
    for field, size, first in (("qpos", nq, 2), ("qvel", nv, 0)):
        covered = np.concatenate([i for f, i in parts.values() if f == field])
        assert sorted(covered) == list(range(first, size))
    for name, (field, index) in parts.items():
        qpos, qvel = starts[f"{OWN} + clip's {name}"]
        want_qpos, want_qvel = own[0].copy(), own[1].copy()
        (want_qpos if field == "qpos" else want_qvel)[index] = clip[0 if field == "qpos" else 1][
            index
        ]
        want_qpos[:2] = clip[0][:2]  # every start on the clip's horizontal place
        assert np.array_equal(qpos, want_qpos) and np.array_equal(qvel, want_qvel), name
    assert np.array_equal(starts[CLIP][0], clip[0]) and np.array_equal(starts[CLIP][1], clip[1])
    assert np.array_equal(starts[OWN][0][2:], own[0][2:])


def test_into_the_clip_each_start_is_the_clips_state_with_one_part_of_bobs_own():
    parts, own, clip = random_states(1)
    starts = compose(own, clip, parts, into=CLIP)
    assert len(starts) == 2 + len(parts)
    for name, (field, index) in parts.items():
        qpos, qvel = starts[f"{CLIP} + own's {name}"]
        want = [clip[0].copy(), clip[1].copy()]
        slot = 0 if field == "qpos" else 1
        want[slot][index] = own[slot][index]
        assert np.array_equal(qpos, want[0]) and np.array_equal(qvel, want[1]), name
    assert np.array_equal(starts[OWN][1], own[1]) and np.array_equal(starts[CLIP][0], clip[0])


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["starts", *argv])
    return code, out.getvalue(), err.getvalue()


def test_the_walk_starts_from_every_state_it_is_given():
    """The shipped walk lasts from its own states and from the clip's (success 1.0 from every
    phase), and the report has every start at every phase asked."""
    code, out, _ = run("policies/walk", "--phases", "0.3,0.6", "--seconds", "0.5", "--json")
    assert code == 0
    report = json.loads(out)
    assert list(report["lasted_s"]) == ["0.30", "0.60"]
    for lasted in report["lasted_s"].values():
        assert len(lasted) == 2 + len(state_parts(joint_table()))
        assert lasted[OWN] == report["seconds"] and lasted[CLIP] == report["seconds"]
    assert list(report["root_velocity"]) == ["0.30", "0.60"]
    for velocities in report["root_velocity"].values():
        clip, own = velocities[CLIP], velocities[OWN]
        assert len(clip) == len(own) == 6 and clip != own
        assert clip[0] > 0.3 and own[0] > 0.3  # both walk forward along +x
    code, out, _ = run("policies/walk", "--phases", "0.3", "--seconds", "0.2")
    assert code == 0 and "own + clip's root velocity" in out and "all" in out
    code, out, _ = run("policies/walk", "--phases", "0.3", "--seconds", "0.2", "--into", "clip")
    assert code == 0 and "clip + own's root velocity" in out and "own + clip's" not in out


def test_a_phase_before_the_rollout_or_not_a_number_is_refused():
    code, _, err = run("policies/walk", "--phases", "0.01", "--from-phase", "0.05")
    assert code == 2 and "between --from-phase" in err
    code, _, err = run("policies/walk", "--phases", "x")
    assert code == 2 and "--phases" in err
    code, _, err = run("policies/walk", "--motion", "jump")
    assert code == 2 and "not 'jump'" in err


def test_place_starts_an_episode_where_it_is_told():
    """From given states: Bob is in exactly them; from the reference: exactly where a reset at
    that time puts him."""
    from shared.env.config import EnvConfig
    from shared.env.vec_env import BobVecEnv

    env = BobVecEnv(EnvConfig(motions=("walk",)), num_envs=2, seed=3)
    env.reset()
    reset_qpos, reset_qvel = env.sim.qpos.copy(), env.sim.qvel.copy()
    times = env.state.start_time.copy()
    other = BobVecEnv(EnvConfig(motions=("walk",)), num_envs=2, seed=4)
    other.reset()
    other.place(np.arange(2), times)
    assert np.allclose(other.sim.qpos, reset_qpos) and np.allclose(other.sim.qvel, reset_qvel)
    qpos, qvel = reset_qpos[::-1].copy(), reset_qvel[::-1].copy()
    qvel[:, 6:] += 0.1
    other.place(np.arange(2), times[::-1].copy(), qpos, qvel)
    assert np.allclose(other.sim.qpos, qpos) and np.allclose(other.sim.qvel, qvel)
    assert (other.state.steps == 0).all() and np.array_equal(other.state.start_time, times[::-1])
