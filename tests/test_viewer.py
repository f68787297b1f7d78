"""`bobmimic play --viewer`: one clear line where no window can open; live where one can."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from services.cli import main

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "walk"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="X11/Wayland variables")
def test_no_display_gives_one_line(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["play", str(POLICY), "--viewer"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert err.startswith("bobmimic play --viewer: no display") and "--out FILE.mp4" in err


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="X11 display names")
def test_a_display_that_does_not_answer_gives_one_line(monkeypatch, capsys):
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("DISPLAY", ":919")  # no X server serves this number
    assert main(["play", str(POLICY), "--viewer"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot open a window" in err and ":919" in err


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="needs xvfb-run (Debian: xvfb)")
def test_the_viewer_runs_the_policy_live_on_a_virtual_display():
    script = (
        "from services.play import display_problem, view; "
        "assert display_problem() is None; "
        f"print('shown', view({str(POLICY)!r}, 'walk', duration=1.0))"
    )
    done = subprocess.run(
        ["xvfb-run", "-a", "-s", "-screen 0 1280x720x24", sys.executable, "-c", script],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert int(done.stdout.split("shown")[-1]) > 0
