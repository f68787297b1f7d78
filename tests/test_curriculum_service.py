"""Curriculum service: episodes in, versioned updates out, persistence, hostile input."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import pytest

from services.curriculum.rules import CurriculumConfig
from services.curriculum.service import CurriculumService, CurriculumServiceConfig
from shared.rundir import RunDir
from shared.wire import keys
from shared.wire.bus import Delivery, InProcBus, InProcHub, ZenohBus, start_router
from shared.wire.messages import Message, encode, validate
from shared.wire.metrics import value
from tests.support import free_endpoint, wait_for

RUN = "t"
PAPER = CurriculumConfig(rule="longest")


def episode(length: int, mass_scale: float, actor: str = "a1") -> bytes:
    """Return an encoded episode summary."""
    return encode(
        "episode",
        {
            "actor_id": actor,
            "length": length,
            "return": 1.0,
            "motion": "walk",
            "mass_scale": mass_scale,
            "terminated": True,
            "policy_version": 0,
        },
    )


def forged_episode(**overrides: object) -> bytes:
    """Return an episode message with fields overridden past the encoder's checks."""
    msg = msgpack.unpackb(episode(40, 0.01), raw=False)
    msg["payload"].update(overrides)
    return msgpack.packb(msg, use_bin_type=True)


def updates(sink: queue.Queue[Delivery]) -> list[Message]:
    """Drain sink and return the curriculum messages in it."""
    out = []
    while not sink.empty():
        msg = validate("curriculum", sink.get_nowait().data)
        assert msg is not None
        out.append(msg)
    return out


@pytest.fixture
def hub() -> InProcHub:
    return InProcHub()


def service_config(run_dir: Path, rules: CurriculumConfig = PAPER) -> CurriculumServiceConfig:
    """Return the service config of RUN in run_dir with rules."""
    return CurriculumServiceConfig(run=RUN, run_dir=str(run_dir), rules=rules)


def started(hub: InProcHub, run_dir: Path, rules: CurriculumConfig = PAPER) -> CurriculumService:
    """Return a started service on its own InProcBus handle of hub."""
    service = CurriculumService(InProcBus(hub), service_config(run_dir, rules), "c1")
    service.start()
    return service


def test_episodes_in_updates_out(hub: InProcHub, tmp_path: Path) -> None:
    actor = InProcBus(hub)
    sink = actor.subscribe(keys.curriculum(RUN))
    service = started(hub, tmp_path)
    for length, scale in [(10, 0.01), (40, 0.01), (45, 0.26), (50, 0.26)]:
        actor.publish(keys.episodes(RUN, "a1"), episode(length, scale))
    assert service.poll(0.1) == 4
    got = [
        (m.payload["version"], m.payload["stage"], m.payload["mass_scale"]) for m in updates(sink)
    ]
    assert got == [(1, 0, 0.01), (2, 1, 0.26), (3, 2, 0.51)]
    latest = actor.get(keys.curriculum(RUN))
    assert validate("curriculum", latest[0]).payload["version"] == 3
    assert actor.alive(keys.alive_all(RUN, "curriculum")) == [keys.alive(RUN, "curriculum", "c1")]
    assert value("bobmimic_mass_scale") == 0.51 and value("bobmimic_curriculum_stage") == 2


def test_episodes_at_an_old_scale_are_counted_and_ignored(hub: InProcHub, tmp_path: Path) -> None:
    service = started(hub, tmp_path)
    service.handle(Delivery(keys.episodes(RUN, "a1"), episode(40, 0.01)))
    before = value("bobmimic_curriculum_episodes_total", outcome="other_scale")
    assert service.handle(Delivery(keys.episodes(RUN, "a1"), episode(500, 0.01))) is None
    assert value("bobmimic_curriculum_episodes_total", outcome="other_scale") == before + 1
    assert service.curriculum.state.stage == 1


def test_restart_resumes_the_persisted_stage(hub: InProcHub, tmp_path: Path) -> None:
    first = started(hub, tmp_path)
    first.handle(Delivery(keys.episodes(RUN, "a1"), episode(40, 0.01)))
    first.handle(Delivery(keys.episodes(RUN, "a1"), episode(30, 0.26)))
    first.bus.close()
    saved = json.loads(RunDir(tmp_path).curriculum_state.read_text())
    assert saved == {"version": 2, "stage": 1, "mass_scale": 0.26, "best_length": 30}
    actor = InProcBus(hub)
    sink = actor.subscribe(keys.curriculum(RUN))
    second = started(hub, tmp_path)
    assert second.curriculum.state == first.curriculum.state
    assert [m.payload["version"] for m in updates(sink)] == [2]
    # a later, shifted schedule must not lower the announced scale either
    shifted = started(hub, tmp_path, CurriculumConfig(rule="longest", start_scale=0.001))
    assert shifted.curriculum.state.mass_scale >= 0.26


def test_corrupt_state_file_refuses_to_start(tmp_path: Path) -> None:
    RunDir(tmp_path).curriculum_state.write_text("{not json")
    with pytest.raises(ValueError):
        CurriculumService(InProcBus(), service_config(tmp_path))


def test_malformed_episodes_are_counted_not_raised(hub: InProcHub, tmp_path: Path) -> None:
    actor = InProcBus(hub)
    service = started(hub, tmp_path)
    bad = {
        "decode": b"\xc1 not msgpack",
        "kind": encode("curriculum", {"version": 1, "stage": 0, "mass_scale": 1.0}),
        "range": forged_episode(mass_scale=2.0),
        "nonfinite": forged_episode(length=40, **{"return": float("nan")}),
    }
    before = {
        cause: value("bobmimic_messages_rejected_total", kind="episode", cause=cause)
        for cause in bad
    }
    for data in bad.values():
        actor.publish(keys.episodes(RUN, "a1"), data)
    assert service.poll(0.1) == len(bad)
    for cause in bad:
        after = value("bobmimic_messages_rejected_total", kind="episode", cause=cause)
        assert after == before[cause] + 1, cause
    assert service.curriculum.state.stage == 0


MAIN = (
    "import argparse, sys\n"
    "from services.curriculum.service import add_arguments, main\n"
    "p = argparse.ArgumentParser(); add_arguments(p)\n"
    "sys.exit(main(p.parse_args(sys.argv[1:])))\n"
)


def test_zenoh_end_to_end_through_main(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    with start_router([endpoint]), ZenohBus(connect=[endpoint]) as actor:
        sink = actor.subscribe(keys.curriculum(RUN))
        proc = subprocess.Popen(
            [
                sys.executable,
                "-c",
                MAIN,
                "--connect",
                endpoint,
                "--run",
                RUN,
                "--run-dir",
                str(tmp_path),
                "--rule",
                "longest",
                "--id",
                "c9",
            ],
            env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
        )
        try:
            first = validate("curriculum", sink.get(timeout=20).data)
            assert first.payload["version"] == 1
            live = [keys.alive(RUN, "curriculum", "c9")]
            assert wait_for(lambda: actor.alive(keys.alive_all(RUN), timeout=0.3) == live)
            actor.publish(keys.episodes(RUN, "a1"), episode(41, 0.01))
            second = validate("curriculum", sink.get(timeout=10).data)
            assert (second.payload["version"], second.payload["mass_scale"]) == (2, 0.26)
            answers = actor.get(keys.curriculum(RUN))
            assert [validate("curriculum", a).payload["version"] for a in answers] == [2]
        finally:
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=10) == 0
        assert wait_for(lambda: actor.alive(keys.alive_all(RUN), timeout=0.3) == [])
    assert json.loads(RunDir(tmp_path).curriculum_state.read_text())["stage"] == 1


def test_the_state_is_announced_again_for_actors_that_missed_it(
    hub: InProcHub, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An actor that subscribed after the last announcement (it gave up waiting at its start)
    hears the state within REANNOUNCE_S, without a stage change; before that, nothing."""
    monkeypatch.setattr("services.curriculum.service.REANNOUNCE_S", 0.3)
    service = started(hub, tmp_path)
    late = InProcBus(hub).subscribe(keys.curriculum(RUN))
    service.poll(0.0)
    assert updates(late) == []  # just announced by start()
    time.sleep(0.35)
    service.poll(0.0)
    (again,) = updates(late)
    assert (again.payload["version"], again.payload["mass_scale"]) == (1, 0.01)
