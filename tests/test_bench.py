"""`bobmimic bench` smoke test: figures come out, finite and in a sane range (not timed)."""

import math

import pytest

from services.bench import run_benchmarks


def test_physics_and_env_figures():
    results = run_benchmarks(["physics", "env"], quick=True)
    assert results["physics"]["mj_step_per_s"] > 100
    for n in (1, 8, 32):
        ratio = results["env"][f"env_to_physics_ratio_n{n}"]
        assert math.isfinite(ratio) and 0.0 < ratio <= 1.0  # a share of the wall time


def test_unknown_part_is_a_clear_error():
    with pytest.raises(SystemExit, match="unknown part"):
        run_benchmarks(["warp-drive"])


@pytest.mark.parametrize(
    ("parts", "header"),
    [
        (["physics"], "bench: physics ..."),
        (["env"], "bench: env ..."),
        (None, "bench: physics and env ..."),
    ],
)
def test_the_header_names_only_the_parts_asked_for(monkeypatch, capsys, parts, header):
    import services.bench.env

    figures = {"mj_step_per_s": 1.0, "substeps": 4}
    monkeypatch.setattr(services.bench.env, "bench_env", lambda *_args, **_kw: figures)
    if parts is None:  # every part: stop after physics and env
        monkeypatch.setattr("services.bench.PARTS", ("physics", "env"))
    run_benchmarks(parts, quick=True)
    assert capsys.readouterr().err.splitlines()[0] == header
