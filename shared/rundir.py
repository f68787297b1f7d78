"""The layout of a run directory, the one place that names its files.

``runs/<run>/`` (or ``--run-dir``) holds::

    checkpoints/          ckpt-*.safetensors + .json (shared.rl.checkpoint names them)
    tb/  tb_eval/         TensorBoard events of the learner and of the evaluator
    <service>_config.json each service's resolved config
    learner.lock          the learner's flock, learner_epoch.json its incarnation id
    curriculum.json       the curriculum state
    eval_history.jsonl    one line per evaluation
    distill_history.json  `bobmimic distill`'s rounds (losses, episode lengths per motion)
    logs/<name>.log       one log per process that `bobmimic up` starts

A policy folder (``policies/*``, `bobmimic distill --out`) is the flat form of one: its
checkpoints and ``learner_config.json`` side by side in the folder itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

RUNS = Path("runs")
"""Where run directories go by default, relative to the working directory."""


@dataclass(frozen=True)
class RunDir:
    """The paths of one run directory (or policy folder) at root."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @classmethod
    def of(cls, run: str, path: str | Path | None = None) -> RunDir:
        """Return the run directory at path, by default runs/<run>."""
        return cls(Path(path) if path else RUNS / run)

    @property
    def checkpoints(self) -> Path:
        """Return the learner's checkpoint folder."""
        return self.root / "checkpoints"

    def checkpoint_folder(self) -> Path:
        """Return checkpoints/ where there is one, else the root (a policy folder's are flat)."""
        return self.checkpoints if self.checkpoints.is_dir() else self.root

    @property
    def tb(self) -> Path:
        """Return the learner's TensorBoard folder."""
        return self.root / "tb"

    @property
    def tb_eval(self) -> Path:
        """Return the evaluator's TensorBoard folder."""
        return self.root / "tb_eval"

    def config(self, service: str) -> Path:
        """Return the file a service writes its resolved config to."""
        return self.root / f"{service}_config.json"

    def lock(self, service: str) -> Path:
        """Return the lock file that lets one instance of a service use this directory."""
        return self.root / f"{service}.lock"

    def epoch(self, service: str) -> Path:
        """Return the file that keeps a service's incarnation id."""
        return self.root / f"{service}_epoch.json"

    @property
    def curriculum_state(self) -> Path:
        """Return the curriculum service's persisted state."""
        return self.root / "curriculum.json"

    @property
    def eval_history(self) -> Path:
        """Return the evaluator's history, one JSON line per evaluation."""
        return self.root / "eval_history.jsonl"

    @property
    def distill_history(self) -> Path:
        """Return `bobmimic distill`'s rounds, one JSON list (a distilled policy folder)."""
        return self.root / "distill_history.json"

    @property
    def logs(self) -> Path:
        """Return the folder of the process logs."""
        return self.root / "logs"

    def log(self, name: str) -> Path:
        """Return the log file of one process (a service or actor-<i>)."""
        return self.logs / f"{name}.log"
