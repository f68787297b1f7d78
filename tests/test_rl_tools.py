"""Device resolution, TensorBoard logging, benchmarks, config validation, import hygiene."""

import subprocess
import sys
import warnings

import pytest
import torch

from services.bench.learner import bench_learner, bench_policy_forward
from shared.rl.config import PPOConfig
from shared.rl.device import resolve_device
from shared.rl.tblog import UpdateLogger


def test_resolve_device():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="unknown device|unsupported device"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            resolve_device("cuda")


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="activation"):
        PPOConfig(activation="sigmoid")
    with pytest.raises(ValueError, match="kl_mode"):
        PPOConfig(kl_mode="never")
    with pytest.raises(ValueError, match="surrogate"):
        PPOConfig(surrogate="vtrace")
    assert PPOConfig(hidden_sizes=[32, 32]).hidden_sizes == (32, 32)  # lists become tuples


def test_update_logger_writes_events(tmp_path):
    logger = UpdateLogger(tmp_path)
    logger.log(1, {"loss": 0.5, "explained_variance": float("nan")})
    logger.close()
    assert list(tmp_path.glob("events.out.tfevents.*"))


def test_update_logger_without_tensorboard_is_a_no_op(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # import raises
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        logger = UpdateLogger(tmp_path)
    assert not logger.enabled and "TensorBoard logging disabled" in str(caught[0].message)
    logger.log(1, {"loss": 0.5})
    logger.close()
    assert not list(tmp_path.iterdir())


def test_bench_smoke():
    small = PPOConfig(hidden_sizes=(16,), epochs=1, device="cpu")
    result = bench_learner(threads=1, seconds=0.0, batch_size=1024, config=small)
    assert result["batch_size"] == 1024.0 and result["samples_per_s"] > 0
    assert result["threads"] == 1.0 and result["updates"] == 1.0
    forward = bench_policy_forward(batch_sizes=(1, 4), seconds=0.01)
    assert set(forward) == {"threads", "batch_1_samples_per_s", "batch_4_samples_per_s"}


def test_package_never_imports_zenoh_or_services():
    code = (
        "import sys, shared.rl, shared.rl.synthetic; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('zenoh', 'services')]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
