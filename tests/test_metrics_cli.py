"""`bobmimic metrics` says what went wrong: login problems, and what it wrote or printed."""

import contextlib
import io
import json

import pytest

from services.cli import main
from services.evaluator.client import format_table
from shared.rl.tblog import UpdateLogger
from shared.rundir import RunDir
from tests.support import free_endpoint


@pytest.fixture
def anonymous(monkeypatch):
    """Clear the Zenoh credentials the shell may hold."""
    for name in ("USER", "PASSWORD", "PASSWORD_FILE"):
        monkeypatch.delenv(f"BOBMIMIC_ZENOH_{name}", raising=False)
    return monkeypatch


def metrics(*flags: str, out: io.StringIO | None = None) -> tuple[int, str]:
    """Run `bobmimic metrics` against a port with no router; return (exit code, stderr)."""
    err = io.StringIO()
    with contextlib.redirect_stdout(out or io.StringIO()), contextlib.redirect_stderr(err):
        code = main(["metrics", "--connect", free_endpoint(), "--timeout", "1", *flags])
    return code, err.getvalue()


def test_a_missing_password_file_is_named_not_taken_for_a_missing_router(anonymous, tmp_path):
    missing = tmp_path / "operator-password"
    anonymous.setenv("BOBMIMIC_ZENOH_USER", "operator")
    anonymous.setenv("BOBMIMIC_ZENOH_PASSWORD_FILE", str(missing))
    code, err = metrics()
    assert code == 1 and err.count("\n") == 1
    assert f"cannot read BOBMIMIC_ZENOH_PASSWORD_FILE={missing}: No such file" in err
    assert "no router reachable" not in err


def test_no_router_says_the_credentials_may_be_refused_only_when_there_are_some(anonymous):
    code, err = metrics()
    assert code == 1 and "no router reachable at" in err and "credentials" not in err
    anonymous.setenv("BOBMIMIC_ZENOH_USER", "operator")
    anonymous.setenv("BOBMIMIC_ZENOH_PASSWORD", "wrong")
    code, err = metrics()
    assert code == 1 and err.count("\n") == 1 and "no router reachable at" in err
    assert "or the router refused these credentials: check BOBMIMIC_ZENOH_USER" in err


def test_plot_from_a_run_directory_names_both_files_it_writes(anonymous, tmp_path):
    run = RunDir(tmp_path)
    walk = {"return": 1.0, "episode_length_s": 2.0, "success_rate": 0.5, "episode_fraction": 0.2}
    walk |= {"body_pos_error_mm": 300.0, "joint_angle_error_rad": 0.3}
    entry = {"evaluated_version": 1, "generated_at": 1.0, "env_steps": 1000, "eval": {"walk": walk}}
    run.eval_history.write_text(json.dumps(entry) + "\n")
    tb = UpdateLogger(run.tb)
    for step in (1000, 2000):
        tb.log(step, {"train_episode_length": step / 100})
    tb.close()
    out = io.StringIO()
    code, err = metrics("--plot", str(tmp_path / "curves.png"), "--run-dir", str(tmp_path), out=out)
    assert code == 0, err
    training = tmp_path / "curves_training.png"
    assert training.exists() and str(training) in out.getvalue()
    assert str(tmp_path / "curves.png") in out.getvalue()


def test_counters_print_as_integers_and_figures_with_three_digits():
    table = format_table({"updates": 1420.0, "env_steps": 11_000_000.0, "policy_lag": 0.4567})
    rows = dict(line.rsplit(None, 1) for line in table.splitlines() if line and " " in line)
    assert rows["updates"] == "1420" and rows["env steps"] == "11000000"
    assert rows["policy lag"] == "0.457" and rows["mass scale"] == "-"


def test_plot_of_a_distilled_policy_folder_draws_its_rounds(anonymous, tmp_path):
    folder = RunDir(tmp_path)
    rounds = [
        {"round": 1, "samples": 2048, "action_loss": 1.7, "value_loss": 13.4,
         "episode_steps": {"jump": 55.0}},
        {"round": 2, "samples": 4096, "action_loss": 0.7, "value_loss": 8.1,
         "episode_steps": {"walk": 120.0, "jump": 60.0}},
    ]  # fmt: skip
    folder.distill_history.write_text(json.dumps(rounds))
    folder.config("learner").write_text(json.dumps({"env": {"control_dt": 1 / 60}}))
    out = io.StringIO()
    png = tmp_path / "distill.png"
    code, err = metrics("--plot", str(png), "--run-dir", str(tmp_path), out=out)
    assert code == 0, err
    assert out.getvalue().strip() == f"wrote {png} (2 distillation rounds)"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_corrupt_distillation_history_is_a_one_line_error(anonymous, tmp_path):
    folder = RunDir(tmp_path)
    folder.distill_history.write_text('[{"round": 1, "action_lo')  # cut short by a crash
    folder.config("learner").write_text(json.dumps({"env": {"control_dt": 1 / 60}}))
    code, err = metrics("--plot", str(tmp_path / "distill.png"), "--run-dir", str(tmp_path))
    assert code == 1 and err.count("\n") == 1
    assert f"{tmp_path} holds no readable distillation rounds" in err
    assert not (tmp_path / "distill.png").exists()
