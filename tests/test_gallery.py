"""`bobmimic gallery`: a row per policy folder and motion, a ghost GIF each, between markers."""

import contextlib
import io
import json
import shutil
from pathlib import Path

import imageio.v3 as iio

from services.cli import main
from services.gallery import END, START, train_command
from shared.rundir import RunDir

POLICIES = Path(__file__).resolve().parents[1] / "policies"


def test_gallery_writes_a_row_and_a_gif_per_policy_between_the_markers(tmp_path):
    shutil.copytree(POLICIES / "walk", tmp_path / "policies" / "walk")
    (tmp_path / "policies" / "empty").mkdir()  # no checkpoint: not a policy, no row
    readme = tmp_path / "README.md"
    readme.write_text(f"# intro\n\n{START}\nold table\n{END}\n\n## after\n")
    argv = ["gallery", "--root", str(tmp_path), "--episodes", "2", "--seconds", "0.4"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(argv) == 0
    text = readme.read_text()
    assert text.startswith("# intro\n\n" + START) and text.endswith(END + "\n\n## after\n")
    assert "old table" not in text
    (row,) = [line for line in text.splitlines() if line.startswith("| `policies/")]
    cells = [cell.strip() for cell in row.strip("|").split("|")]
    assert cells[:3] == [
        "`policies/walk` v1252",
        "walk",
        "![walk walk](docs/gallery/walk_walk.gif)",
    ]
    assert 0.0 <= float(cells[3]) <= 1.0 and cells[4].endswith(" mm") and cells[5].endswith(" s")
    assert cells[6] == "10.3 M" and cells[7] == "`bobmimic up --motion walk --recipe strong`"
    frames = iio.imread(tmp_path / "docs" / "gallery" / "walk_walk.gif", index=None)
    assert frames.shape[1:3] == (202, 360) and len(frames) == 6  # 24 steps, one frame in 4
    assert row in (tmp_path / "docs" / "gallery.md").read_text()


def test_folders_given_by_name_replace_their_rows_and_keep_the_others(tmp_path):
    shutil.copytree(POLICIES / "walk", tmp_path / "policies" / "walk")
    readme = tmp_path / "README.md"
    old = [
        "| `policies/aardvark` v1 | walk | gif | 0.10 | 1 / 1 mm | 1.00 s | - | cmd |",
        "| `policies/walk` v1 | walk | old walk row | 0.10 | 1 / 1 mm | 1.00 s | - | cmd |",
        "| `policies/zebra` v2 | run | gif | 0.20 | 2 / 2 mm | 2.00 s | - | cmd |",
        "| `policies/zebra` v2 | jump | gif | 0.30 | 3 / 3 mm | 3.00 s | - | cmd |",
    ]
    readme.write_text(f"{START}\nheader\n" + "\n".join(old) + f"\n{END}\n")
    argv = ["gallery", str(tmp_path / "policies" / "walk"), "--root", str(tmp_path)]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([*argv, "--episodes", "1", "--seconds", "0.2"]) == 0
    rows = [line for line in readme.read_text().splitlines() if line.startswith("| `policies/")]
    assert [row.split("`")[1] for row in rows] == [
        "policies/aardvark",
        "policies/walk",
        "policies/zebra",
        "policies/zebra",
    ]
    assert rows[0] == old[0] and rows[2:] == old[2:]  # untouched, the zebra's motions in order
    assert rows[1].startswith("| `policies/walk` v1252 | walk | ![walk walk]")
    assert rows == [
        line
        for line in (tmp_path / "docs" / "gallery.md").read_text().splitlines()
        if line.startswith("| `policies/")
    ]


def test_the_training_command_comes_from_the_config_where_no_file_gives_it(tmp_path):
    config = {"env": {"motions": ["run"]}, "recipe": "dynamic"}
    RunDir(tmp_path).config("learner").write_text(json.dumps(config))
    assert train_command(tmp_path) == "`bobmimic up --motion run --recipe dynamic`"
    RunDir(tmp_path).config("learner").write_text(json.dumps({**config, "recipe": None}))
    assert "not recorded" in train_command(tmp_path)
