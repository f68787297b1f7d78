"""Clips, retargeting and reference trajectories, checked by computation."""

import json
import shutil

import mujoco
import numpy as np
import pytest

from shared.assets import AssetError, assets_dir, motion_names
from shared.motion import quat
from shared.motion.clip import load_clip, parse_clip
from shared.motion.humanoid import humanoid_model, humanoid_qpos
from shared.motion.retarget import bob_qpos, build_reference, hinge_angles
from shared.robot.model import load_model

ALL = motion_names()
SHOWN = ["walk", "run", "jump", "punch", "backflip"]


def test_all_twenty_clips_load():
    assert len(ALL) == 20
    for name in ALL:
        clip = load_clip(name)
        assert clip.frames >= 2 and clip.duration > 0
        assert np.allclose(np.linalg.norm(clip.root_quat, axis=1), 1.0)


def test_clips_are_z_up():
    clip = load_clip("walk")
    assert 0.8 < clip.root_pos[:, 2].mean() < 0.9  # the pelvis height, now on z
    assert clip.root_pos[-1, 0] - clip.root_pos[0, 0] > 1.0  # walks along +x


@pytest.mark.parametrize("name", ALL)
def test_three_hinge_decomposition_round_trips_every_frame(name, bob_model):
    angles = hinge_angles(bob_model, load_clip(name))
    assert angles.max_rotation_error < 1e-6


def test_decompose_random_rotations():
    rng = np.random.default_rng(0)
    q = quat.normalize(rng.normal(size=(500, 4)))
    for axes in (np.eye(3)[[1, 2, 0]], np.eye(3)[[1, 0, 2]], -np.eye(3)[[2, 0, 1]]):
        angles = quat.decompose(quat.to_matrix(q), axes)
        error = quat.angle(quat.mul(quat.conj(q), quat.compose(axes, angles)))
        assert error.max() < 1e-9


def bone(data, model, a, b):
    v = data.xpos[model.body(b).id] - data.xpos[model.body(a).id]
    return v / np.linalg.norm(v)


def test_bob_bones_point_where_the_humanoid_bones_point(bob_model):
    """Forward kinematics of both skeletons: on the walk (nothing clamped) the limbs agree."""
    clip = load_clip("walk")
    hinges = hinge_angles(bob_model, clip)
    assert hinges.clamped == 0
    qpos = bob_qpos(clip, hinges.angles, 1.0, 0.0)
    hm = humanoid_model()
    db, dh = mujoco.MjData(bob_model), mujoco.MjData(hm)
    pairs = [
        (("lUpperLeg_tmp1", "lLowerLeg"), ("dm_left_hip", "dm_left_knee")),
        (("rLowerLeg", "rFoot_tmp"), ("dm_right_knee", "dm_right_ankle")),
        (("lUpperArm_tmp1", "lLowerArm"), ("dm_left_shoulder", "dm_left_elbow")),
        (("rLowerArm", "rHand_tmp"), ("dm_right_elbow", "dm_right_wrist")),
        (("torso", "neck_tmp1"), ("dm_chest", "dm_neck")),
    ]
    for frame in range(clip.frames):
        db.qpos[:] = qpos[frame]
        mujoco.mj_kinematics(bob_model, db)
        for address, values in humanoid_qpos(hm, clip, frame).items():
            dh.qpos[address : address + len(values)] = values
        mujoco.mj_kinematics(hm, dh)
        for (ba, bb), (ha, hb) in pairs:
            cos = bone(db, bob_model, ba, bb) @ bone(dh, hm, ha, hb)
            assert cos > np.cos(np.radians(0.5)), (frame, ba)


@pytest.fixture(scope="module")
def references():
    return {name: build_reference(load_clip(name)) for name in SHOWN}


@pytest.mark.parametrize("name", SHOWN)
def test_fk_agrees_with_mujoco(references, name):
    assert references[name].stats["fk_agreement_m"] < 1e-3


@pytest.mark.parametrize("name", ["walk", "run", "jump"])
def test_loop_seam_is_continuous(references, name):
    ref = references[name]
    eps = 1e-6
    before, vel_before, body_before = ref.at(np.array([ref.duration - eps]))
    after, vel_after, body_after = ref.at(np.array([ref.duration + eps]))
    assert np.abs(after[0, :3] - before[0, :3]).max() < 1e-3  # root carried on, no jump
    assert np.abs(after[0, 7:] - before[0, 7:]).max() < 1e-3
    assert np.abs(body_after - body_before).max() < 1e-3
    # Two cycles later the root has advanced by twice the cycle displacement.
    assert np.linalg.norm(ref.cycle_offset[:2]) > 0.5
    two = ref.at(np.array([0.3, 0.3 + 2 * ref.duration]))[0]
    assert np.allclose(two[1, :3] - two[0, :3], 2 * ref.cycle_offset)


@pytest.mark.parametrize("name", ["walk", "run"])
def test_velocities_are_central_differences_of_the_positions(references, name):
    ref = references[name]
    model = load_model()
    steps = np.arange(0, 2 * int(ref.duration / ref.dt))  # two cycles: across the seam too
    before, _, _ = ref.at((steps - 1) * ref.dt)
    after, _, _ = ref.at((steps + 1) * ref.dt)
    _, qvel, _ = ref.at(steps * ref.dt)
    for row in range(len(steps)):
        numeric = np.zeros(model.nv)
        mujoco.mj_differentiatePos(model, numeric, 2 * ref.dt, before[row], after[row])
        # exact on the first cycle's grid; off-grid rows (later cycles) interpolate
        assert np.abs(numeric - qvel[row]).max() < 0.01 * (1 + np.abs(numeric).max()), row


def test_feet_meet_the_ground(references):
    walk = references["walk"].stats
    assert walk["foot_penetration_m"] < 0.01 and walk["foot_float_m"] < 0.01


# --- bad input: every case gives a clear error naming the file -------------------------------


@pytest.fixture()
def clip_path(tmp_path):
    source = assets_dir() / "deepmimic/motions/humanoid3d_walk.txt"
    return source, tmp_path / "humanoid3d_walk.txt"


def test_truncated_clip(clip_path):
    source, path = clip_path
    path.write_text(source.read_text()[:5000])
    with pytest.raises(AssetError, match="not valid JSON"):
        parse_clip(path)


def test_non_finite_clip_names_the_frame(clip_path):
    source, path = clip_path
    doc = json.loads(source.read_text())
    doc["Frames"][7][10] = float("nan")
    path.write_text(json.dumps(doc))
    with pytest.raises(AssetError, match="frame 7: contains a non-finite"):
        parse_clip(path)


def test_short_frame_names_the_frame(clip_path):
    source, path = clip_path
    doc = json.loads(source.read_text())
    doc["Frames"][3] = doc["Frames"][3][:40]
    path.write_text(json.dumps(doc))
    with pytest.raises(AssetError, match="frame 3: expected 44 numbers, got 40"):
        parse_clip(path)


def test_checksum_mismatch_and_missing_files(tmp_path, monkeypatch):
    copy = tmp_path / "assets"
    shutil.copytree(assets_dir(), copy)
    target = copy / "deepmimic/motions/humanoid3d_walk.txt"
    target.chmod(0o644)
    target.write_text(target.read_text().replace("0.0333320000", "0.0333320001", 1))
    with pytest.raises(AssetError, match="does not match SHA256SUMS"):
        load_clip("walk", copy)
    with pytest.raises(AssetError, match="no clip .* for motion 'nope'"):
        load_clip("nope", copy)
    monkeypatch.setenv("BOBMIMIC_ASSETS", str(tmp_path / "missing"))
    with pytest.raises(AssetError, match="BOBMIMIC_ASSETS"):
        assets_dir()


def test_quaternion_rotation_helpers_agree_with_the_matrix():
    rng = np.random.default_rng(3)
    q = quat.normalize(rng.normal(size=(100, 4)))
    v = rng.normal(size=(100, 3))
    matrices = quat.to_matrix(q)
    assert np.allclose(quat.rotate(q, v), np.einsum("nij,nj->ni", matrices, v))
    assert np.allclose(quat.up_axis(q), matrices[:, :, 2])
    assert np.allclose(
        quat.to_matrix(quat.from_yaw(np.array([0.3])))[0, :2, 0], [np.cos(0.3), np.sin(0.3)]
    )


def test_quaternion_product_and_rotation_vector():
    rng = np.random.default_rng(4)
    a, b = quat.normalize(rng.normal(size=(2, 50, 4)))
    # The product's matrix is the matrices' product, for batches and for a single quaternion.
    assert np.allclose(quat.to_matrix(quat.mul(a, b)), quat.to_matrix(a) @ quat.to_matrix(b))
    assert np.allclose(quat.mul(a[0], b), quat.mul(np.repeat(a[:1], 50, axis=0), b))
    assert np.allclose(quat.conj_mul(a, b), quat.mul(quat.conj(a), b))
    axis = quat.normalize(rng.normal(size=(50, 4)))[:, 1:]
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.r_[rng.uniform(0.0, np.pi, 45), 0.0, 1e-9, 1e-5, np.pi - 1e-6, 0.5]
    q = quat.from_axis_angle(axis, angle)
    q[-1] *= -1.0  # -q is the same rotation: the same rotation vector
    assert np.allclose(quat.to_rotvec(q), axis * angle[:, None], atol=1e-9)


@pytest.mark.parametrize("name", SHOWN)
def test_root_orientation_between_rows_matches_slerp(references, name):
    ref = references[name]
    assert np.all(np.sum(ref.qpos[:-1, 3:7] * ref.qpos[1:, 3:7], axis=1) > 0)  # sign-continuous
    t = np.linspace(0.0, 1.99 * ref.duration, 400)
    _, tau = ref.phase_time(t)
    position = tau / ref.dt
    i0 = np.minimum(position.astype(int), len(ref.qpos) - 2)
    expected = quat.slerp(ref.qpos[i0, 3:7], ref.qpos[i0 + 1, 3:7], position - i0)
    got = ref.at(t)[0][:, 3:7]
    assert quat.angle(quat.mul(quat.conj(expected), got)).max() < 1e-4
