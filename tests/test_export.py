"""`bobmimic export`: the ONNX file acts as the torch policy, on real observations and in play."""

import contextlib
import io
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime", reason="onnxruntime is in the [onnx] extra")
import onnx  # noqa: E402

from services.cli import main  # noqa: E402
from services.play import play  # noqa: E402
from shared.env import observation  # noqa: E402
from shared.env.config import EnvConfig  # noqa: E402
from shared.env.vec_env import BobVecEnv  # noqa: E402
from shared.export import INPUT, OUTPUT, OnnxPolicy, write_onnx  # noqa: E402
from shared.policy import load_policy  # noqa: E402
from shared.rl.model import ActorCritic  # noqa: E402

POLICIES = Path(__file__).resolve().parents[1] / "policies"


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> tuple[Path, dict]:
    """Export the skill selector (three motions, one-hot) through the command line, once."""
    out = tmp_path_factory.mktemp("onnx") / "skills.onnx"
    printed = io.StringIO()
    argv = ["export", str(POLICIES / "skills"), "--onnx", str(out), "--steps", "20", "--json"]
    with contextlib.redirect_stdout(printed):
        assert main(argv) == 0
    return out, json.loads(printed.getvalue())


def test_onnx_matches_torch_on_observations_of_the_onnx_policy_driving_the_env(exported):
    path, summary = exported
    model, _, env_config = load_policy(POLICIES / "skills")
    policy = OnnxPolicy(path)
    env = BobVecEnv(env_config, 6, seed=3)  # each episode's motion drawn from the three
    obs, rows = env.reset(), []
    for _ in range(40):
        rows.append(obs)
        obs = env.step(policy(obs))[0]
    obs = np.concatenate(rows)
    with torch.no_grad():
        expected = model.mean_action(torch.from_numpy(obs)).numpy()
        unnormalised = model.actor(torch.from_numpy(obs)).numpy()
    got = policy(obs)
    assert got.shape == (240, 26) and got.dtype == np.float32
    assert np.abs(got - expected).max() < 1e-5
    assert np.abs(got - unnormalised).max() > 0.1  # the normaliser is in the graph, and matters
    with torch.no_grad():  # one row at a time too, as play and a robot run it
        rows = [model.mean_action(torch.from_numpy(row[None])).numpy() for row in obs[::12]]
    single = np.concatenate([policy(row[None]) for row in obs[::12]])
    assert single.shape == (20, 26) and np.abs(single - np.concatenate(rows)).max() < 1e-5
    assert summary["max_abs_difference"] < 1e-5 and summary["checked_motions"] == list(
        env_config.motions
    )


def test_the_file_documents_its_input_output_and_observation_table(exported):
    path, _ = exported
    proto = onnx.load(path)
    (inp,), (out,) = proto.graph.input, proto.graph.output
    assert inp.name == INPUT and out.name == OUTPUT
    assert [d.dim_param or d.dim_value for d in inp.type.tensor_type.shape.dim] == ["batch", 105]
    assert [d.dim_param or d.dim_value for d in out.type.tensor_type.shape.dim] == ["batch", 26]
    meta = {p.key: p.value for p in proto.metadata_props}
    table = [line for line in observation.__doc__.splitlines() if line.startswith("| 56:100")]
    assert table and table[0] in meta["observation"]
    assert json.loads(meta["motions"]) == ["walk", "run", "jump"]
    assert len(json.loads(meta["action_joints"])) == 26 == int(meta["act_dim"])
    assert len(json.loads(meta["observation_joints"])) == 44


def test_the_onnx_policy_plays_a_whole_episode_as_the_checkpoint_does(exported):
    path, _ = exported
    from_onnx = play(path, "walk", seconds=10.0, out=None, seed=1)
    from_torch = play(POLICIES / "skills", "walk", seconds=10.0, out=None, seed=1)
    assert from_onnx["steps"] == from_torch["steps"] == 600 and not from_onnx["fell"]
    # Actions agree to float32 rounding (about 3e-7 at batch 1), and 600 steps of contact
    # dynamics amplify that: measured on policies/walk, returns 309.1 and 308.8.
    assert from_onnx["return"] == pytest.approx(from_torch["return"], rel=0.01)
    assert from_onnx["body_pos_error_mm"] == pytest.approx(from_torch["body_pos_error_mm"], 0.05)
    assert from_onnx["version"] == from_torch["version"]  # the checkpoint's, carried in the file


def test_the_export_shows_none_of_torchs_own_deprecation_warnings(tmp_path):
    """torch's exporter warns about its own LeafSpec use: nothing a user can act on."""
    model = ActorCritic(observation.observation_dim(False, 1), 26, (16, 16))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        write_onnx(model, EnvConfig(), 1, tmp_path / "small.onnx")
    assert not [w for w in caught if "LeafSpec" in str(w.message)]
