"""The retargeted references kept on disk: read back equal bit for bit, keyed by everything that
builds them, and a file that is broken, wrong or unwritable costs a rebuild, never a run."""

import dataclasses
import logging
import shutil

import numpy as np
import pytest

from shared.assets import assets_dir
from shared.env import reference as env_reference
from shared.motion import cache
from shared.motion.clip import load_clip
from shared.motion.retarget import build_reference
from shared.robot.constants import CONTROL_DT


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    """An empty cache directory of this test's own, and no references kept in the process."""
    folder = tmp_path / "cache"
    monkeypatch.setenv(cache.ENV_VAR, str(folder))
    monkeypatch.setattr(env_reference, "_REFERENCES", {})
    return folder


@pytest.fixture(scope="module")
def built():
    """The walk's reference as `build_reference` makes it."""
    return build_reference(load_clip("walk"), CONTROL_DT)


def _forget():
    """Drop the process's references, as a new process starts without them."""
    env_reference._REFERENCES.clear()


def _refuse_to_build(monkeypatch):
    def build(*args, **kwargs):
        raise AssertionError("built, where the cache holds the reference")

    monkeypatch.setattr(env_reference, "build_reference", build)


def assert_same(a, b):
    for name in ("qpos", "qvel", "body_pos", "cycle_offset"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name
    assert (a.motion, a.loop, a.dt, a.duration) == (b.motion, b.loop, b.dt, b.duration)
    assert a.joint_names == b.joint_names and a.stats == b.stats
    t = np.linspace(-0.3, 3 * a.duration, 257)
    for x, y in zip(a.at(t), b.at(t), strict=True):
        assert np.array_equal(x, y)


def test_a_cached_reference_reads_back_equal_bit_for_bit(cache_dir, built, monkeypatch):
    first = env_reference.reference_for("walk", CONTROL_DT, None)
    assert [p.suffix for p in cache_dir.iterdir()] == [".npz"]
    _forget()
    _refuse_to_build(monkeypatch)
    second = env_reference.reference_for("walk", CONTROL_DT, None)
    assert second is not first
    assert_same(first, built)
    assert_same(second, built)


def test_the_key_names_every_input(cache_dir, tmp_path):
    walk = cache.reference_key("walk", CONTROL_DT, None, False)
    assert walk == cache.reference_key("walk", CONTROL_DT, None, False)
    others = {
        cache.reference_key("walk", CONTROL_DT / 2, None, False),
        cache.reference_key("walk", CONTROL_DT, None, True),
        cache.reference_key("run", CONTROL_DT, None, False),
    }
    # The same clip but one number changed, in an assets directory of its own.
    copy = tmp_path / "assets"
    clip = "deepmimic/motions/humanoid3d_walk.txt"
    (copy / clip).parent.mkdir(parents=True)
    text = (assets_dir() / clip).read_text()
    shutil.copy(assets_dir() / clip, copy / clip)
    assert cache.reference_key("walk", CONTROL_DT, str(copy), False) == walk
    (copy / clip).write_text(text.replace("0.0", "0.001", 1))
    others.add(cache.reference_key("walk", CONTROL_DT, str(copy), False))
    assert walk not in others and len(others) == 4


@pytest.mark.parametrize("damage", ["truncated", "not_npz", "wrong_motion", "nan"])
def test_a_broken_or_wrong_file_is_built_again(cache_dir, built, caplog, damage):
    env_reference.reference_for("walk", CONTROL_DT, None)
    (path,) = cache_dir.iterdir()
    if damage == "truncated":  # a kill -9 in the middle of a write that did not use a rename
        path.write_bytes(path.read_bytes()[:5000])
    elif damage == "not_npz":
        path.write_text("garbage")
    elif damage == "wrong_motion":
        cache.write_reference(path, build_reference(load_clip("run"), CONTROL_DT))
    else:
        qvel = built.qvel.copy()
        qvel[3, 7] = np.nan
        cache.write_reference(path, dataclasses.replace(built, qvel=qvel))
    _forget()
    with caplog.at_level(logging.WARNING, logger="shared.motion.cache"):
        again = env_reference.reference_for("walk", CONTROL_DT, None)
    assert "rebuilding the walk reference" in caplog.text and path.name in caplog.text
    assert_same(again, built)
    assert_same(cache.read_reference(path, "walk", CONTROL_DT), built)  # replaced by a whole one


def test_off_means_no_files(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.ENV_VAR, "off")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(env_reference, "_REFERENCES", {})
    assert cache.cache_dir() is None
    env_reference.reference_for("walk", CONTROL_DT, None)
    assert list(tmp_path.iterdir()) == []


def test_an_unwritable_cache_warns_and_goes_on(tmp_path, monkeypatch, built, caplog):
    blocked = tmp_path / "file"
    blocked.write_text("a file where the cache's directory would be")
    monkeypatch.setenv(cache.ENV_VAR, str(blocked / "references"))
    monkeypatch.setattr(env_reference, "_REFERENCES", {})
    with caplog.at_level(logging.WARNING, logger="shared.motion.cache"):
        reference = env_reference.reference_for("walk", CONTROL_DT, None)
    assert "could not cache the walk reference" in caplog.text
    assert_same(reference, built)
