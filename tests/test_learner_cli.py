"""Service flags, generated from the configs, and recipes reach the configs the services run."""

import argparse
import dataclasses
import json
import types
import typing
from pathlib import Path

import pytest

from services.actor import service as actor
from services.actor.service import ActorConfig
from services.curriculum import service as curriculum
from services.curriculum.service import CurriculumServiceConfig
from services.evaluator import service as evaluator
from services.evaluator.service import EvaluatorConfig
from services.flags import DEST
from services.learner import service as learner
from services.learner.service import LearnerConfig, add_arguments, config_from_args
from shared.configs import field_docs, replace_fields
from shared.env.config import EnvConfig
from shared.recipes import RECIPES, Recipe
from shared.rl.config import PPOConfig


def _config(tmp_path, *argv):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return config_from_args(parser.parse_args(["--run-dir", str(tmp_path), *argv]))


def test_defaults_are_the_papers(tmp_path):
    config = _config(tmp_path)
    assert config.env.action_mode == "range" and config.env.torque_limits == "paper"
    assert config.ppo.init_log_std == -1.0


def test_flags_reach_the_env_and_ppo_configs(tmp_path):
    config = _config(
        tmp_path,
        "--action-mode",
        "residual",
        "--torque-limits",
        "deepmimic",
        "--init-log-std",
        "-2.3",
    )
    assert config.env.action_mode == "residual" and config.env.torque_limits == "deepmimic"
    assert config.ppo.init_log_std == -2.3
    # what the actors receive: the env config survives the trip through a plain dict
    assert EnvConfig.from_dict(config.env.to_dict()) == config.env


def test_a_recipe_sets_its_fields_and_a_given_flag_wins(tmp_path):
    dynamic = _config(tmp_path, "--recipe", "dynamic")
    assert dynamic.recipe == "dynamic"
    assert dynamic.env.velocity_feedforward and dynamic.env.action_mode == "residual"
    assert dynamic.ppo.gamma == 0.99 and dynamic.ppo.init_log_std == -2.3
    assert _config(tmp_path, "--recipe", "dynamic", "--gamma", "0.95").ppo.gamma == 0.95
    # a skill recipe trains its own clip unless --motion says otherwise
    assert _config(tmp_path, "--recipe", "jump").env.motions == ("jump",)
    assert _config(tmp_path, "--recipe", "jump", "--motion", "walk").env.motions == ("walk",)
    assert _config(tmp_path, "--recipe", "commands").env.motions == ("walk",)
    # a recipe changes nothing it does not name
    strong, paper = _config(tmp_path, "--recipe", "strong"), _config(tmp_path)
    assert strong.ppo.target_kl == 0.05
    assert strong.ppo.noise_correlation == 0.5 and paper.ppo.noise_correlation == 0.0
    assert strong.ppo.critic_learning_rate == 1e-3 and paper.ppo.critic_learning_rate is None
    unnamed = dataclasses.replace(
        strong.ppo,
        gamma=0.95,
        init_log_std=-1.0,
        target_kl=0.02,
        noise_correlation=0.0,
        critic_learning_rate=None,
    )
    assert unnamed == paper.ppo
    assert strong.env.commands == paper.env.commands and strong.env.reward == paper.env.reward


def test_every_recipe_builds_and_a_misspelt_field_is_refused():
    for recipe in RECIPES.values():
        recipe.apply(EnvConfig(), PPOConfig())
    with pytest.raises(ValueError, match="no field 'gama'"):
        Recipe("typo", ppo={"gama": 0.9})
    with pytest.raises(ValueError, match="no field 'weight'"):
        Recipe("typo", env={"reward": {"weight": 1.0}})
    with pytest.raises(ValueError, match="names its clips in `motions`"):
        Recipe("clips", env={"motions": ("run",)})
    nested = Recipe("nested", env={"reward": {"end_effector_weight": 0.15}})
    env = nested.apply(EnvConfig(), PPOConfig())[0]
    assert env.reward.end_effector_weight == 0.15 and env.reward.pose_weight == 0.72


SKILL_RECIPES = {  # recipe: (policy folder, the flags of its last stage besides the recipe)
    "walk-push": ("walk-push", ("--lr", "1e-4")),
    "run": ("run", ("--lr", "1e-4")),  # the recipe names its clip: no --motion
    "jump": ("jump", ("--lr", "1e-5")),
    "punch": ("punch", ("--lr", "1e-4")),
    "commands": ("commands", ("--lr", "1e-4")),
}


@pytest.mark.parametrize("name", sorted(SKILL_RECIPES))
def test_a_skill_recipe_is_the_setup_its_policy_folder_trained_under(tmp_path, name):
    folder, flags = SKILL_RECIPES[name]
    saved = json.loads(Path(f"policies/{folder}/learner_config.json").read_text())
    config = _config(tmp_path, "--recipe", name, *flags)
    assert config.env == EnvConfig.from_dict(saved["env"])
    assert config.ppo == replace_fields(PPOConfig(), saved["ppo"])


def test_set_reaches_any_field_and_wins_over_recipe_and_flags(tmp_path):
    config = _config(
        tmp_path,
        "--recipe",
        "strong",
        "--gamma",
        "0.9",
        "--set",
        "env.reward.end_effector_weight=0.15",
        "--set",
        "env.reward.pose_weight=0.65",
        "--set",
        "ppo.gamma=0.97",
        "--set",
        "ppo.hidden_sizes=[512, 256]",
        "--set",
        "ppo.critic_hidden_sizes=[1024,1024]",
        "--set",
        "batch_samples=4096",
    )
    assert config.env.reward.end_effector_weight == 0.15 and config.env.reward.pose_weight == 0.65
    assert config.env.reward.com_weight == 0.11  # its neighbours stay
    assert config.ppo.gamma == 0.97 and config.ppo.hidden_sizes == (512, 256)
    assert config.ppo.critic_hidden_sizes == (1024, 1024)
    assert config.batch_samples == 4096 and config.env.action_mode == "residual"
    with pytest.raises(ValueError, match="no field 'rewards'"):
        _config(tmp_path, "--set", "env.rewards.pose_weight=1")
    with pytest.raises(ValueError, match="FIELD.PATH=VALUE"):
        _config(tmp_path, "--set", "env.reward.pose_weight")


# ---- flags generated from the configs (services.flags) ------------------------------------

POLICIES = sorted(Path(__file__).resolve().parents[1].glob("policies/*/learner_config.json"))
SERVICES = {
    "learner": (learner, LearnerConfig),
    "actor": (actor, ActorConfig),
    "evaluator": (evaluator, EvaluatorConfig),
    "curriculum": (curriculum, CurriculumServiceConfig),
}


def _parse(module, *argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    return parser.parse_args(list(argv))


def _leaves(config, prefix=""):
    """Yield (dotted path, field's class, annotation, value) of every plain field of a config."""
    hints = typing.get_type_hints(type(config))
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            yield from _leaves(value, f"{prefix}{f.name}.")
        else:
            yield prefix + f.name, type(config), hints[f.name], value


def _other(hint, value, choices) -> list[str]:
    """Return command-line words for a valid value of a field other than its default."""
    if choices:
        return [next(c for c in choices if c != value)]
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        (hint,) = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) is tuple:
        kind = typing.get_args(hint)[0]
        return [str(x / 2) for x in value] if kind is float else ["run" if kind is str else "8"]
    if value is None:
        return {int: ["7"], float: ["0.25"], str: ["policies/walk"]}[hint]
    if hint is int:
        return [str(value + 1)]
    return [str(value / 2 or 0.5)] if hint is float else [f"{value}2"]


def _changes(old, new, prefix="") -> set[str]:
    """Return the dotted paths of the fields that differ between two configs."""
    out = set()
    for f in dataclasses.fields(old):
        a, b = getattr(old, f.name), getattr(new, f.name)
        if dataclasses.is_dataclass(a):
            out |= _changes(a, b, f"{prefix}{f.name}.")
        elif a != b:
            out.add(prefix + f.name)
    return out


@pytest.mark.parametrize("name", SERVICES)
def test_every_field_is_a_flag_that_reaches_it_and_changes_nothing_else(name):
    module, cls = SERVICES[name]
    base = module.config_from_args(_parse(module))
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    choices = {a.dest[len(DEST) :]: a.choices for a in parser._actions if a.dest.startswith(DEST)}
    for path, _, hint, value in _leaves(base):
        if path == "recipe":  # it sets other fields: test_a_recipe_sets_its_fields...
            continue
        flag = "--" + path.replace("_", "-")
        argv = [f"--no-{flag[2:]}" if value else flag] if hint is bool else [flag]
        if hint is not bool:
            argv += _other(hint, value, choices[path])
        config = module.config_from_args(_parse(module, *argv))
        # a run of another name keeps its own files; an unnamed run is named after its motions
        moved = {"run": {"run", "run_dir"}, "env.motions": {"env.motions", "run"}}
        moved = moved if name == "learner" else {}
        assert _changes(base, config) == moved.get(path, {path}), argv


@pytest.mark.parametrize("name", SERVICES)
def test_help_has_every_fields_docstring(name):
    module, cls = SERVICES[name]
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    unbreak = lambda text: text.replace("- ", "-")  # noqa: E731 (argparse wraps at hyphens)
    text = unbreak(" ".join(parser.format_help().split()))
    for path, owner, _, _ in _leaves(cls()):
        doc = unbreak(field_docs(owner)[path.rpartition(".")[2]])
        assert f"--{path.replace('_', '-')}" in text and doc in text, path


def test_the_old_flag_names_still_reach_their_fields(tmp_path):
    cases = {
        ("--batch", "4096"): ("batch_samples", 4096),
        ("--max-lag", "2"): ("max_policy_lag", 2),
        ("--no-resume",): ("resume", False),
        ("--threads", "2"): ("threads", 2),
        ("--checkpoint-every", "5"): ("checkpoint_every", 5),
        ("--init-from", "policies/walk"): ("init_from", "policies/walk"),
        ("--motion", "walk", "--motion", "run"): ("env.motions", ("walk", "run")),
        ("--commands",): ("env.commands.enabled", True),
        ("--episode-seconds", "20"): ("env.termination.episode_seconds", 20.0),
        ("--balance-motions",): ("env.balance_motions", True),
        ("--velocity-feedforward",): ("env.velocity_feedforward", True),
        ("--lr", "1e-4"): ("ppo.learning_rate", 1e-4),
        ("--minibatch", "512"): ("ppo.minibatch_size", 512),
        ("--device", "cuda"): ("ppo.device", "cuda"),
        ("--target-kl", "none"): ("ppo.target_kl", None),
        ("--kl-mode", "adaptive_lr"): ("ppo.kl_mode", "adaptive_lr"),
        ("--epochs", "3"): ("ppo.epochs", 3),
        ("--batch=1024",): ("batch_samples", 1024),  # as compose spells them
    }
    for argv, (path, expected) in cases.items():
        config = _config(tmp_path, *argv)
        for name in path.split("."):
            config = getattr(config, name)
        assert config == expected, argv
    assert _config(tmp_path, "--run-dir", "runs/x/").run_dir == "runs/x"  # as Path spelt it
    actor_args = _parse(actor, "--id", "a1", "--envs", "4")  # the id is the constructor's
    actor_config = actor.config_from_args(actor_args)
    assert actor_args.id == "a1" and actor_config.envs == 4 and actor_config.seed is None
    with pytest.raises(SystemExit):  # choices stay checked
        _config(tmp_path, "--action-mode", "sideways")


def test_a_new_run_name_moves_the_run_directory_unless_it_is_given(tmp_path):
    assert _config(tmp_path).run_dir == str(tmp_path)
    renamed = config_from_args(_parse(learner, "--run", "walk-x"))
    assert renamed.run == "walk-x" and renamed.run_dir == str(Path("runs") / "walk-x")
    both = config_from_args(_parse(learner, "--run", "a", "--run-dir", "/tmp/b"))
    assert both.run_dir == "/tmp/b"


@pytest.mark.parametrize("path", POLICIES, ids=lambda p: p.parent.name)
def test_a_shipped_learner_config_is_a_valid_config_file(path):
    data = json.loads(path.read_text())
    config = config_from_args(_parse(learner, "--config", str(path)))
    resolved = json.loads(json.dumps(dataclasses.asdict(config)))

    def agree(file: dict, ours: dict) -> None:
        for key, value in file.items():
            if isinstance(value, dict):
                agree(value, ours[key])
            else:
                assert ours[key] == value, key

    agree({k: v for k, v in data.items() if k in resolved}, resolved)
    assert isinstance(config.env.motions, tuple)  # JSON lists become the fields' tuples
    # a flag given wins over the file, and the file's recipe is not applied again
    tuned = config_from_args(_parse(learner, "--config", str(path), "--gamma", "0.5"))
    assert tuned.ppo.gamma == 0.5 and dataclasses.replace(tuned.ppo, gamma=config.ppo.gamma) == (
        config.ppo
    )


def test_a_written_config_read_back_is_the_same_config(tmp_path):
    config = _config(
        tmp_path,
        *("--recipe", "dynamic", "--motion", "walk", "--motion", "run", "--commands"),
        *("--set", "ppo.hidden_sizes=[512, 256]", "--set", "env.reward.com_weight=0.2"),
    )
    written = tmp_path / "learner_config.json"
    written.write_text(json.dumps(dataclasses.asdict(config)))
    assert config_from_args(_parse(learner, "--config", str(written))) == config
    # a recipe named on the command line goes over the file; the flags given over both
    paper = tmp_path / "paper.json"
    paper.write_text(json.dumps(dataclasses.asdict(_config(tmp_path))))
    strong = config_from_args(_parse(learner, "--config", str(paper), "--recipe", "strong"))
    assert strong.recipe == "strong" and strong.env.action_mode == "residual"
    assert strong.ppo.gamma == 0.99
    argv = ("--config", str(paper), "--recipe", "strong", "--gamma", "0.9")
    assert config_from_args(_parse(learner, *argv)).ppo.gamma == 0.9


def test_a_config_file_with_an_unknown_sub_config_field_is_refused(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"env": {"reward": {"pose_wieght": 1.0}}}))
    with pytest.raises(ValueError, match="no field 'pose_wieght'"):
        config_from_args(_parse(learner, "--config", str(bad)))


def test_a_run_resumes_only_the_problem_its_checkpoints_learnt(tmp_path):
    """A learner refuses (RunMismatch, exit 2 under `up`) to resume checkpoints learnt under
    another action space or servo, and resumes across a changed reward weight, or another
    recipe of the same problem (a skill recipe after the one it builds on)."""
    from services.learner.service import LearnerService, RunMismatch
    from shared.wire.bus import InProcBus

    def started(*flags: str) -> LearnerService:
        parser = argparse.ArgumentParser()
        add_arguments(parser)
        args = parser.parse_args(["--run", "walk", "--run-dir", str(tmp_path), *flags])
        return LearnerService(InProcBus(), config_from_args(args), "l1")

    first = started("--recipe", "paper")
    first.start()
    assert first.checkpoint()
    first.close()
    mismatch = started("--recipe", "strong")
    with pytest.raises(RunMismatch, match=r"env.action_mode 'range' -> 'residual'"):
        mismatch.start()
    mismatch.close()
    tweaked = started("--recipe", "paper", "--set", "env.reward.com_weight=0.2")
    tweaked.start()  # a reward weight is not another problem: it resumes
    assert tweaked.version == first.version
    tweaked.close()
    fresh = started("--recipe", "strong", "--no-resume")
    fresh.start()
    assert fresh.version == 0
    assert fresh.checkpoint()
    fresh.close()
    pushed = started("--recipe", "walk-push")  # strong's servos and actions: the same problem
    pushed.start()
    assert pushed.version == fresh.version and pushed.config.env.perturbations.push_force == 500
    pushed.close()
    with pytest.raises(RunMismatch, match=r"env.velocity_feedforward False -> True"):
        started("--recipe", "run").start()  # the dynamic servos: another problem
    wider = started("--recipe", "walk-push", "--set", "ppo.critic_hidden_sizes=[512,512]")
    with pytest.raises(RunMismatch, match=r"ppo.critic_hidden_sizes \(\) -> \(512, 512\)"):
        wider.start()  # its checkpoints hold another value network
    wider.close()


def test_a_resumed_run_learns_at_the_rates_its_flags_give(tmp_path):
    """The optimiser's state in a checkpoint carries the rates it was saved with; `--lr` and
    the critic's own rate on a resume are the ones it trains at (a lower rate for a line's last
    stage), while the rate that kl_mode adaptive_lr adapted goes on from where it got to."""
    from services.learner.service import LearnerService
    from shared.wire.bus import InProcBus

    def started(*flags: str) -> LearnerService:
        parser = argparse.ArgumentParser()
        add_arguments(parser)
        args = parser.parse_args(["--run", "walk", "--run-dir", str(tmp_path), *flags])
        learner = LearnerService(InProcBus(), config_from_args(args), "l1")
        learner.start()
        return learner

    def rates(learner: LearnerService) -> list[float]:
        return [group["lr"] for group in learner.ppo.optimizer.param_groups]

    first = started("--recipe", "strong")
    assert rates(first) == [3e-4, 1e-3]
    assert first.checkpoint()
    first.close()
    lower = started("--recipe", "strong", "--lr", "1e-4", "--set", "ppo.critic_learning_rate=5e-4")
    assert lower.version == first.version and rates(lower) == [1e-4, 5e-4]
    lower.ppo.optimizer.param_groups[0]["lr"] = 2e-5  # as adaptive_lr would have left it
    assert lower.checkpoint()
    lower.close()
    adaptive = started("--recipe", "strong", "--set", "ppo.kl_mode=adaptive_lr")
    assert rates(adaptive) == [2e-5, 1e-3]
    adaptive.close()
