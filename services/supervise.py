"""Child processes that `bobmimic up` keeps alive, and that never outlive it.

Each child gets a parent-death signal (Linux ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` set between fork
and exec), so a ``kill -9`` of `up` stops every service instead of orphaning it. A child that
dies is restarted after a back-off that doubles with each consecutive fast failure and resets
once a run lasted `RestartPolicy.healthy_s`; after `max_fast_failures` fast failures in a row,
or at once when a child exits with REFUSED, `check` raises `GaveUp`, and `up` stops everything
and exits non-zero. Each child also counts the CPU its processes used (`Child.sample_cpu`, from
/proc: it, every process under it, and what it reaped), over its restarts, for `up` to say
where the cores went.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

PR_SET_PDEATHSIG = 1
REFUSED = 2
"""Exit status of a service that refuses to start as it is configured (its log says why):
restarting it cannot help, so `up` stops at once."""


@dataclass(frozen=True)
class RestartPolicy:
    """When a dead child is started again, and when `up` gives up on it."""

    backoff_s: float = 2.0
    """Delay before the first restart; it doubles with each further consecutive fast failure."""
    max_backoff_s: float = 60.0
    """Longest delay between two restarts."""
    healthy_s: float = 120.0
    """A run at least this long was healthy: its death resets the back-off and the count."""
    max_fast_failures: int = 5
    """Give up after this many consecutive deaths, each within healthy_s of its start."""


KILLED = (-signal.SIGKILL, -signal.SIGTERM, -signal.SIGINT)
"""Return codes of a child stopped by a signal from outside (an operator, the chaos soak, the
OOM killer): restarted, never counted toward giving up. A crash loop exits with an error code
or dies by its own fault (SIGSEGV, SIGABRT) within seconds of each start, and is counted. The
first chaos soak stopped after 6 minutes when five kills of one actor, each within healthy_s of
its restart, were counted as its failures."""


class GaveUp(RuntimeError):
    """A child kept failing fast; the message says which, how often and where its log is."""


def die_with_parent() -> Callable[[], None] | None:
    """Return a preexec_fn that makes the child get SIGTERM when this process dies (Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    libc = ctypes.CDLL(None, use_errno=True)  # loaded before the fork: the child only calls it
    parent = os.getpid()

    def preexec() -> None:
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the prctl: do not run orphaned
            os._exit(1)

    return preexec


@dataclass
class Child:
    """One service process that `up` keeps alive."""

    name: str
    argv: list[str]
    log: Path
    policy: RestartPolicy = field(default_factory=RestartPolicy)
    process: subprocess.Popen | None = None
    restarts: int = 0
    fast_failures: int = 0
    next_start: float = 0.0
    started: list[float] = field(default_factory=list)
    cpu_banked: float = 0.0
    """CPU seconds of the earlier processes of this child (before its restarts)."""
    cpu_last: float = 0.0
    """CPU seconds of the current process (and those under it) when last sampled."""
    cpu_pid: int | None = None

    @property
    def cpu_seconds(self) -> float:
        """CPU seconds this child's processes used, as last sampled (`sample_cpu`)."""
        return self.cpu_banked + self.cpu_last

    def sample_cpu(self) -> None:
        """Read the CPU seconds of the running process and those under it (a process that has
        gone keeps its last reading; a new one, after a restart, starts its own)."""
        if self.process is None:
            return
        if self.process.pid != self.cpu_pid:
            self.cpu_banked, self.cpu_last = self.cpu_banked + self.cpu_last, 0.0
            self.cpu_pid = self.process.pid
        seconds = tree_cpu_seconds(self.process.pid)
        if seconds is not None:
            self.cpu_last = max(self.cpu_last, seconds)

    def start(self) -> None:
        """Start (or restart) the process, appending to its log; it dies with this process."""
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log, "ab") as log:
            self.process = subprocess.Popen(
                self.argv,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # Ctrl-C reaches `up` only, which stops children in order
                preexec_fn=die_with_parent(),
                # torch's pools at one thread for the services; numpy's OpenBLAS is capped for
                # every bobmimic process where the package loads (services/__init__.py)
                env={**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"},
            )
        self.started = [*self.started[-9:], time.monotonic()]

    def check(self) -> str | None:
        """Restart the process if it died, after its back-off; return a note when it died.

        Raise GaveUp after policy.max_fast_failures consecutive fast failures.
        """
        if self.process is None or self.process.poll() is None:
            return None
        now = time.monotonic()
        if self.next_start == 0.0:
            return self._died(now)
        if now >= self.next_start:
            self.next_start = 0.0
            self.start()
        return None

    def _died(self, now: float) -> str:
        """Count a death, schedule the restart and return the note; raise GaveUp if hopeless."""
        policy, code = self.policy, self.process.returncode
        if code == REFUSED:
            raise GaveUp(f"{self.name} refused to start: {last_line(self.log)} (see {self.log})")
        ran = now - (self.started[-1] if self.started else now)
        own_failure = ran < policy.healthy_s and code not in KILLED
        self.fast_failures = self.fast_failures + 1 if own_failure else 0
        if self.fast_failures >= policy.max_fast_failures:
            raise GaveUp(
                f"{self.name} failed {self.fast_failures} times in a row, each within "
                f"{policy.healthy_s:.0f} s of its start (last exit code {code}); giving up: "
                f"see {self.log}"
            )
        self.restarts += 1
        delay = policy.backoff_s * 2.0 ** max(self.fast_failures - 1, 0)
        self.next_start = now + min(policy.max_backoff_s, delay)
        return f"{self.name} exited with {code} after {ran:.0f} s; restarting (see {self.log})"

    def stop(self, timeout: float = 30.0) -> None:
        """Send SIGTERM, wait, then SIGKILL."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(signal.SIGTERM)
        try:
            self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


def tree_cpu_seconds(pid: int) -> float | None:
    """Return the user + system CPU seconds of process ``pid``, of every live process under it
    and of those it has reaped, from /proc (Linux); None where ``pid`` cannot be read."""
    own = _cpu_of(pid)
    if own is None:
        return None
    return own + sum(_cpu_of(child) or 0.0 for child in _descendants(pid))


def _cpu_of(pid: int) -> float | None:
    """Return a process' utime + stime + cutime + cstime (its own and its reaped children's
    CPU) in seconds, or None where it cannot be read."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) ": field 3 onwards
    ticks = sum(int(f) for f in fields[11:15])  # utime, stime, cutime, cstime: fields 14-17
    return ticks / os.sysconf("SC_CLK_TCK")


def _descendants(pid: int) -> list[int]:
    """Return every live process under ``pid`` (its children's children too)."""
    found, todo = [], [pid]
    while todo:
        parent = todo.pop()
        try:
            tasks = list(Path(f"/proc/{parent}/task").iterdir())
        except OSError:
            continue
        for task in tasks:
            try:
                children = [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
            found += children
            todo += children
    return found


def cpu_summary(procs: list[Child], own_seconds: float, wall_s: float) -> str:
    """Return one line: each child's CPU over the run and `up`'s own (``own_seconds``: the
    router, where it runs one, and the status line), in cores on average (CPU seconds over
    ``wall_s``), with their sum beside the machine's cores."""
    wall = max(wall_s, 1e-9)
    cells = [f"{c.name} {c.cpu_seconds / wall:.2f}" for c in procs]
    cells.append(f"up itself {own_seconds / wall:.2f}")
    total = (sum(c.cpu_seconds for c in procs) + own_seconds) / wall
    return (
        f"CPU over the run's {wall_s:.0f} s, in cores on average: "
        + ", ".join(cells)
        + f"; {total:.2f} in all of the machine's {os.cpu_count()}"
    )


def read_cpu_summary(text: str) -> dict[str, float]:
    """Return the cores of each child named in the last `cpu_summary` line of ``text`` (an
    `up` log), `up`'s own as ``up`` and their sum as ``total``; empty when there is none."""
    lines = [line for line in text.splitlines() if "CPU over the run's " in line]
    if not lines:
        return {}
    body = lines[-1].split("in cores on average: ", 1)[1]
    cells, total = body.rsplit("; ", 1)
    cores = {}
    for cell in cells.split(", "):
        name, _, value = cell.rpartition(" ")
        cores["up" if name == "up itself" else name] = float(value)
    return {**cores, "total": float(total.split(" ", 1)[0])}


def last_line(log: Path) -> str:
    """Return the last non-empty line of a log (its last 4 kB), or a note that there is none."""
    try:
        with open(log, "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - 4096))
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return next((line.strip() for line in reversed(lines) if line.strip()), "(empty log)")
