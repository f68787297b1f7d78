"""One spawned worker process that runs evaluation jobs, one at a time, off the service's thread.

The service hands a job (weights blob, env config dict, mass scales, episodes, seed, an optional
push) to `submit`
and collects the outcome with `result()` without blocking, so it keeps answering queries and
reading the bus while MuJoCo runs. The process is started lazily, reused between jobs (its
reference-trajectory cache survives), restarted after a crash, and terminated by `close()`.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import signal
import time
from dataclasses import dataclass
from multiprocessing.process import BaseProcess
from typing import Any

JOIN_S = 5.0


@dataclass(frozen=True)
class Job:
    """One evaluation: the policy, where to run it, and how much."""

    blob: bytes
    """Serialised weights (shared.rl.weights_to_bytes)."""
    env: dict[str, Any]
    """The run's EnvConfig as a dict."""
    mass_scales: tuple[float, ...]
    """Mass scales to evaluate every motion at, in order."""
    episodes: int
    """Episodes per motion and scale."""
    seed: int
    """Seed of the evaluation environments."""
    push_force: float = 0.0
    """With a force (N): also ``push_episodes`` episodes per motion under one push each."""
    push_episodes: int = 0
    """Episodes per motion under the push."""


@dataclass(frozen=True)
class Outcome:
    """What a job produced: figures per scale, or the error that stopped it."""

    figures: list[dict[str, dict[str, float]]] | None
    """One {motion: figures} per mass scale, None on error."""
    pushed: dict[str, dict[str, float]] | None
    """{motion: figures} under the push (empty without one), None on error."""
    error: str | None
    """Why the job failed, None on success."""
    seconds: float
    """Wall time the job took in the worker."""


def _serve(jobs: mp.Queue, results: mp.Queue) -> None:
    """Run jobs from the queue until a None arrives (the worker process's main)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the group: the service stops us
    from services.evaluator.evaluate import Push, evaluate_weights

    while (job := jobs.get()) is not None:
        start = time.perf_counter()
        push = Push(job.push_force) if job.push_force > 0 else None
        try:
            figures, pushed = evaluate_weights(
                job.blob, job.env, job.mass_scales, job.episodes, job.seed, push, job.push_episodes
            )
            outcome = Outcome(figures, pushed, None, time.perf_counter() - start)
        except Exception as err:  # a bad blob or config must not kill the worker
            error = f"{type(err).__name__}: {err}"
            outcome = Outcome(None, None, error, time.perf_counter() - start)
        results.put(outcome)


class EvalWorker:
    """A lazily started spawn-context process with a job queue and a result queue."""

    def __init__(self) -> None:
        self._ctx = mp.get_context("spawn")
        self._jobs: mp.Queue | None = None
        self._results: mp.Queue | None = None
        self._proc: BaseProcess | None = None
        self.busy = False

    def submit(self, job: Job) -> None:
        """Hand a job to the worker (starting it if needed); one job at a time."""
        if self.busy:
            raise RuntimeError("the evaluation worker is busy")
        if self._proc is None or not self._proc.is_alive():
            self._start()
        self._jobs.put(job)
        self.busy = True

    def result(self) -> Outcome | None:
        """Return the finished job's outcome, or None while it runs (or when idle)."""
        if not self.busy:
            return None
        try:
            outcome = self._results.get_nowait()
        except queue.Empty:
            if self._proc.is_alive():
                return None
            outcome = Outcome(None, None, f"worker died (exit code {self._proc.exitcode})", 0.0)
            self._proc = None
        self.busy = False
        return outcome

    def close(self) -> None:
        """Stop the worker: finish politely when idle, terminate a running job."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if self.busy:
            proc.terminate()
        else:
            self._jobs.put(None)
        proc.join(JOIN_S)
        if proc.is_alive():
            proc.kill()
            proc.join(JOIN_S)
        self.busy = False

    def _start(self) -> None:
        self._jobs, self._results = self._ctx.Queue(), self._ctx.Queue()
        self._jobs.cancel_join_thread()  # a dead worker must not make this process hang at exit
        self._proc = self._ctx.Process(
            target=_serve, args=(self._jobs, self._results), name="bobmimic-eval", daemon=True
        )
        self._proc.start()
