"""Zenoh key expressions of a run, all under ``bobmimic/<run>/`` (the one place that spells them).

Concrete keys take names (run, actor, service, instance id) that must be single, non-empty key
chunks: no ``/``, no wildcard or reserved characters. The ``*_all`` helpers return wildcard
expressions for subscribers, queries and liveliness lookups.
"""

from __future__ import annotations

PREFIX = "bobmimic"
_FORBIDDEN = set("/*$?#@ ")


def chunk(name: str) -> str:
    """Return name if it is a valid single key chunk, else raise ValueError."""
    if not name or _FORBIDDEN & set(name):
        raise ValueError(f"{name!r} is not a valid key chunk (empty, or has one of '/*$?#@ ')")
    return name


def root(run: str) -> str:
    """Return the key prefix of a run."""
    return f"{PREFIX}/{chunk(run)}"


def config(run: str) -> str:
    """Return the key of the run's environment config (learner queryable)."""
    return f"{root(run)}/config"


def traj(run: str, actor: str) -> str:
    """Return the key an actor publishes trajectory chunks on."""
    return f"{root(run)}/traj/{chunk(actor)}"


def traj_all(run: str) -> str:
    """Return the expression matching every actor's trajectory key."""
    return f"{root(run)}/traj/*"


def episodes(run: str, actor: str) -> str:
    """Return the key an actor publishes episode summaries on."""
    return f"{root(run)}/episodes/{chunk(actor)}"


def episodes_all(run: str) -> str:
    """Return the expression matching every actor's episode key."""
    return f"{root(run)}/episodes/*"


def weights(run: str) -> str:
    """Return the key of policy weights (publications and the learner queryable)."""
    return f"{root(run)}/weights"


def curriculum(run: str) -> str:
    """Return the key of curriculum updates (publications and the curriculum queryable)."""
    return f"{root(run)}/curriculum"


def metrics(run: str, name: str) -> str:
    """Return the key of one metrics document, e.g. metrics(run, "latest")."""
    return f"{root(run)}/metrics/{chunk(name)}"


def metrics_all(run: str) -> str:
    """Return the expression matching every metrics key."""
    return f"{root(run)}/metrics/**"


def alive(run: str, service: str, instance: str) -> str:
    """Return the liveliness token key of one service instance."""
    return f"{root(run)}/alive/{chunk(service)}/{chunk(instance)}"


def alive_all(run: str, service: str | None = None) -> str:
    """Return the expression matching liveliness tokens of one service, or of all services."""
    return f"{root(run)}/alive/{chunk(service)}/*" if service else f"{root(run)}/alive/**"


def last_chunk(key: str) -> str:
    """Return the last chunk of a key: the actor or instance id of traj, episodes, alive keys."""
    return key.rsplit("/", 1)[-1]


def status(run: str, service: str, instance: str) -> str:
    """Return the key of one service instance's status (publications and queryable)."""
    return f"{root(run)}/status/{chunk(service)}/{chunk(instance)}"


def learner_status(run: str) -> str:
    """Return the key the learner publishes its status on (its instance also answers `status`)."""
    return f"{root(run)}/status/learner"


def status_all(run: str, service: str) -> str:
    """Return the expression matching the status of every instance of a service."""
    return f"{root(run)}/status/{chunk(service)}/*"


def alive_every_run() -> str:
    """Return the expression matching the liveliness tokens of every run on the router."""
    return f"{PREFIX}/*/alive/**"


def run_and_service(alive_key: str) -> tuple[str, str]:
    """Return (run, service) of a liveliness token key ``bobmimic/<run>/alive/<service>/<id>``."""
    parts = alive_key.split("/")
    if len(parts) != 5 or parts[0] != PREFIX or parts[2] != "alive":
        raise ValueError(f"{alive_key!r} is not a liveliness token key")
    return parts[1], parts[3]
