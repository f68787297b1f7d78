"""`retarget --save`: the .npz reads with numpy alone and is what docs/retargeted_clips.md says."""

import contextlib
import io
import math
import re
from pathlib import Path

import numpy as np
import pytest

from services.cli import main
from shared.motion.clip import load_clip
from shared.motion.retarget import build_reference
from shared.robot.model import joint_table, load_model

DOC = Path(__file__).resolve().parents[1] / "docs" / "retargeted_clips.md"


def documented_keys() -> dict[str, tuple[str, str]]:
    """Return {key: (dtype, shape)} from the table of docs/retargeted_clips.md."""
    rows = re.findall(r"^\| `(\w+)` \| (\w+) \| ([^|]*) \|", DOC.read_text(), flags=re.M)
    return {key: (dtype, shape.strip()) for key, dtype, shape in rows}


def sample(clip, t: float) -> np.ndarray:
    """Return Bob's qpos at time t by the documented rule, with numpy only."""
    dt, duration = float(clip["dt"]), float(clip["duration"])
    wrap = str(clip["loop"]) == "wrap"
    cycles = np.floor(t / duration) if wrap else 0.0
    tau = t - cycles * duration if wrap else np.clip(t, 0.0, duration)
    i = min(int(tau / dt), len(clip["qpos"]) - 2)
    w = tau / dt - i
    qpos = (1 - w) * clip["qpos"][i] + w * clip["qpos"][i + 1]
    qpos[3:7] /= np.linalg.norm(qpos[3:7])
    qpos[:3] += cycles * clip["cycle_offset"]
    return qpos


@pytest.mark.parametrize("motion", ["walk", "jump"])  # a wrap clip and a none clip
def test_saved_clip_reads_with_numpy_alone_as_documented(tmp_path, motion):
    path = tmp_path / f"{motion}.npz"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["retarget", "--motion", motion, "--save", str(path)]) == 0
    clip = np.load(path, allow_pickle=False)  # numpy alone: no pickled objects inside
    documented = documented_keys()
    assert sorted(clip.files) == sorted(documented)
    rows = math.ceil(float(clip["duration"]) / float(clip["dt"]) - 1e-9) + 1
    sizes = {"T": rows}
    for key, (dtype, shape) in documented.items():
        want = tuple(sizes.get(n) or int(n) for n in re.findall(r"\w+", shape))
        assert clip[key].shape == want, key
        assert clip[key].dtype.kind == ("U" if dtype == "str" else "f"), key
    assert str(clip["motion"]) == motion and float(clip["dt"]) == pytest.approx(1 / 60)
    assert tuple(clip["joint_names"]) == joint_table().names
    model = load_model()
    assert list(clip["body_names"]) == [model.body(b).name for b in range(1, model.nbody)]
    assert np.allclose(np.linalg.norm(clip["qpos"][:, 3:7], axis=1), 1.0)

    reference = build_reference(load_clip(motion))  # the environment's own sampling
    for t in (0.0, 0.31, float(clip["duration"]) + 0.45):  # the last one a cycle later
        assert np.allclose(sample(clip, t), reference.at(np.array([t]))[0][0], atol=1e-9)
