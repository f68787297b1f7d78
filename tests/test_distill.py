"""DAgger distillation: each row is labelled by its motion's teacher; the student learns them."""

import numpy as np
import pytest
import torch

from services.cli import main
from services.distill import round_line, student_env
from shared.env.config import EnvConfig, PerturbationConfig
from shared.env.vec_env import BobVecEnv
from shared.policy import load_policy
from shared.rl.distill import (
    DistillConfig,
    DistillError,
    check_teachers,
    distill,
    round_learning_rate,
    teacher_labels,
)
from shared.rl.model import ActorCritic


def _net(obs_dim: int, seed: int) -> ActorCritic:
    torch.manual_seed(seed)
    return ActorCritic(obs_dim, 26, (32, 32))


def test_each_row_gets_the_label_of_its_own_motions_teacher():
    teachers = [_net(102, 0), _net(102, 1)]
    obs = torch.randn(6, 104)  # the student's observation: the teachers' plus a 2-skill one-hot
    motion = np.array([0, 1, 1, 0, 1, 0])
    mean, value = teacher_labels(teachers, obs, motion)
    for i, m in enumerate(motion):
        assert torch.allclose(mean[i], teachers[m].mean_action(obs[i, :102]))
        assert torch.allclose(value[i], teachers[m].value(obs[i, :102]))
    with pytest.raises(DistillError):
        check_teachers(_net(100, 0), teachers)  # the student would not see all they see


def test_the_student_learns_the_committed_walk():
    walk, _version, env_config = load_policy("policies/walk")
    student = ActorCritic(walk.obs_dim, walk.act_dim, (64, 64))
    env = BobVecEnv(env_config, 8, seed=3, diagnostics=False)
    held_out = torch.from_numpy(BobVecEnv(env_config, 64, seed=11).reset())  # start states

    def error() -> float:
        with torch.no_grad():
            gap = student.mean_action(held_out) - walk.mean_action(held_out)
        return float(gap.square().sum(-1).mean())

    before = error()
    config = DistillConfig(iterations=4, envs=8, steps_per_iteration=32, minibatch_size=64)
    distill(student, [walk], env, config)
    assert error() < 0.3 * before
    assert torch.equal(student.log_std, walk.log_std)  # the teachers' exploration noise


def test_the_learning_rate_decays_linearly_to_the_last_round_when_asked():
    constant = DistillConfig(iterations=5)
    assert [round_learning_rate(constant, r) for r in range(5)] == [1e-3] * 5
    decaying = DistillConfig(iterations=4, learning_rate=1e-3, final_learning_rate=1e-4)
    rates = [round_learning_rate(decaying, r) for r in range(4)]
    assert rates == pytest.approx([1e-3, 7e-4, 4e-4, 1e-4])
    one = DistillConfig(iterations=1, final_learning_rate=1e-4)
    assert round_learning_rate(one, 0) == 1e-3
    with pytest.raises(ValueError, match="final_learning_rate must be positive"):
        DistillConfig(final_learning_rate=0.0)
    with pytest.raises(ValueError, match="learning_rate must be positive"):
        DistillConfig(learning_rate=-1e-3)


def test_each_round_regresses_at_its_own_rate_and_records_it(monkeypatch):
    walk, _version, env_config = load_policy("policies/walk")
    student = ActorCritic(walk.obs_dim, walk.act_dim, (16, 16))
    env = BobVecEnv(env_config, 4, seed=3, diagnostics=False)
    config = DistillConfig(
        iterations=3, envs=4, steps_per_iteration=8, minibatch_size=16, final_learning_rate=2e-4
    )
    rates = []  # the rate of every optimiser step taken
    step = torch.optim.Adam.step

    def counted_step(optimizer, *args, **kwargs):
        rates.append(optimizer.param_groups[0]["lr"])
        return step(optimizer, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", counted_step)
    history = distill(student, [walk], env, config)
    assert [h["learning_rate"] for h in history] == pytest.approx([1e-3, 6e-4, 2e-4])
    assert rates[0] == pytest.approx(1e-3) and rates[-1] == pytest.approx(2e-4)


def test_teachers_must_share_their_environment_and_know_one_motion_each():
    walk = (None, EnvConfig(motions=("walk",), action_mode="residual"))
    run = (None, EnvConfig(motions=("run",), action_mode="residual"))
    assert student_env([walk, run]).motions == ("walk", "run")
    assert student_env([walk, run]).balance_motions
    pushed = (None, EnvConfig(motions=("walk",), perturbations=PerturbationConfig(push_force=300)))
    calm = (None, EnvConfig(motions=("run",)))
    assert student_env([pushed, calm]).perturbations == PerturbationConfig()
    with pytest.raises(DistillError, match="action_mode"):
        student_env([walk, (None, EnvConfig(motions=("run",)))])
    with pytest.raises(DistillError, match="one teacher per motion"):
        student_env([walk, walk])
    with pytest.raises(DistillError, match="one motion"):
        student_env([(None, EnvConfig(motions=("walk", "run")))])
    stiff = (None, EnvConfig(motions=("run",), action_mode="residual", held_stiffness=3000.0))
    with pytest.raises(DistillError, match="held_stiffness"):
        student_env([walk, stiff])
    geared = (None, EnvConfig(motions=("run",), action_mode="residual", servo_gain_scale=2.0))
    with pytest.raises(DistillError, match="servo_gain_scale"):
        student_env([walk, geared])
    for field, steps in (("future_frames", (1,)), ("velocity_history", (1,))):
        sighted = (None, EnvConfig(motions=("run",), action_mode="residual", **{field: steps}))
        with pytest.raises(DistillError, match=field):
            student_env([walk, sighted])


def test_teachers_that_see_beyond_the_skill_one_hot_read_their_own_observation():
    """Future frames and past velocities come after the student's skill one-hot: a teacher
    that observed them reads the student's observation less the one-hot, block for block."""
    layout = {"action_mode": "residual", "future_frames": (2,), "velocity_history": (1, 3)}
    teachers = [
        (_net(EnvConfig(motions=(m,), **layout).obs_dim, i), EnvConfig(motions=(m,), **layout))
        for i, m in enumerate(("walk", "run"))
    ]
    env_config = student_env(teachers)
    assert env_config.future_frames == (2,) and env_config.velocity_history == (1, 3)
    env = BobVecEnv(env_config, 4, seed=2)
    obs = torch.as_tensor(env.reset())
    assert set(env.state.motion) == {0, 1}  # both teachers label
    models = [model for model, _ in teachers]
    check_teachers(_net(env_config.obs_dim, 5), models)  # fits: one-hot aside, the same size
    mean, value = teacher_labels(models, obs, env.state.motion)
    skill_end = 102 + 2
    for i, m in enumerate(env.state.motion):
        own = torch.cat([obs[i, :102], obs[i, skill_end:]])  # the one-motion layout
        assert own.shape[0] == models[m].obs_dim
        assert torch.allclose(mean[i], models[m].mean_action(own[None])[0])
        assert torch.allclose(value[i], models[m].value(own[None])[0])
    with pytest.raises(DistillError, match="less its skill one-hot"):
        check_teachers(_net(env_config.obs_dim + 1, 5), models)


def test_the_student_imitates_each_reference_as_its_teacher_learnt_it():
    """A teacher trained on its clip solved by IK (env.limit_ik) teaches on that reference;
    one that named other motions, or none, on the clamped one."""
    walk = (None, EnvConfig(motions=("walk",), limit_ik=("jump",)))
    jump = (None, EnvConfig(motions=("jump",), limit_ik=("jump",)))
    run = (None, EnvConfig(motions=("run",)))
    assert student_env([walk, run, jump]).limit_ik == ("jump",)
    assert student_env([walk, run]).limit_ik == ()


def test_distill_writes_a_policy_folder_that_play_reads(tmp_path, capsys):
    out = tmp_path / "student"
    argv = ["distill", "--teacher", "policies/walk", "--out", str(out), "--hidden", "32,32"]
    argv += ["--iterations", "2", "--envs", "4", "--steps-per-iteration", "8"]
    assert main(argv) == 0
    model, version, env = load_policy(out)
    assert version == 2 and env.motions == ("walk",) and model.hidden_sizes == (32, 32)
    assert main(["distill", "--teacher", str(tmp_path / "nothing"), "--out", str(out)]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_a_round_in_which_no_episode_ended_says_so():
    stats = {"round": 2, "action_loss": 0.01, "value_loss": 0.5, "learning_rate": 1e-3}
    stats["episode_steps"] = {}
    assert round_line(stats, 4).endswith("; episodes -")
    stats["episode_steps"] = {"walk": 120.0}
    assert round_line(stats, 4).endswith("; episodes walk 2.00 s")
