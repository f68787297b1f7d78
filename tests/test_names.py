"""Each shared name is spelled in one place (DESIGN section 8): bus keys in shared/wire/keys.py,
the files of a run directory in shared/rundir.py."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted(p for folder in ("shared", "services") for p in (ROOT / folder).rglob("*.py"))
RULES = {
    "shared/wire/keys.py": re.compile(r"keys\.root\(|f[\"']bobmimic/"),
    "shared/rundir.py": re.compile(
        r"/ f?[\"']([\w{}-]+(_config\.json|\.lock|\.log|\.jsonl)"
        r"|checkpoints|tb|tb_eval|logs|curriculum\.json|learner_epoch\.json"
        r"|distill_history\.json)[\"']"
    ),
}


@pytest.mark.parametrize("home", sorted(RULES))
def test_names_are_spelled_only_in_their_module(home: str) -> None:
    found = [
        f"{path.relative_to(ROOT)}:{n}: {line.strip()}"
        for path in SOURCES
        if path != ROOT / home
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if RULES[home].search(line)
    ]
    assert not found, f"spelled outside {home}:\n" + "\n".join(found)


def test_a_run_directory_and_a_policy_folder(tmp_path: Path) -> None:
    from shared.rundir import RunDir

    assert RunDir.of("walk").root == Path("runs/walk")
    assert RunDir.of("walk", tmp_path) == RunDir(str(tmp_path))
    flat = RunDir(tmp_path)
    assert flat.checkpoint_folder() == tmp_path  # a policy folder: checkpoints side by side
    flat.checkpoints.mkdir()
    assert flat.checkpoint_folder() == tmp_path / "checkpoints"
