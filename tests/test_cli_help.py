"""`bobmimic` help says what each command accepts, as the README's walk-through uses it."""

import argparse

import pytest

from services.cli import build_parser

POLICY = "policy folder (policies/*), run directory, checkpoints folder, ckpt-*.json"


def help_of(command: str) -> str:
    """Return a subcommand's help with its line wrapping undone."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return " ".join(sub.choices[command].format_help().split())


@pytest.mark.parametrize(
    ("command", "accepts"), [("play", f"{POLICY} or exported .onnx"), ("export", POLICY)]
)
def test_play_and_export_say_they_take_a_policy_folder(command, accepts):
    assert accepts in help_of(command)
