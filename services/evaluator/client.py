"""`bobmimic metrics`: ask the evaluator for the latest metrics, print them, or plot the history.

Without options it prints a table (system figures, then the evaluation per motion); ``--json``
prints the metrics document as one JSON object; ``--plot FILE.png`` draws learning curves from
the evaluator's history (or from ``--run-dir DIR/eval_history.jsonl`` without a bus; for a
policy folder that `bobmimic distill` wrote, its rounds). Exit code 1 with a one-line error when
no evaluator answers.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from services.evaluator.history import load_history
from shared.rundir import RunDir
from shared.wire import keys
from shared.wire.bus import ZenohBus, credentials, default_endpoint
from shared.wire.messages import validate
from shared.wire.runs import RunChoiceError, choose_run, live_runs

SYSTEM_ROWS = (
    ("weights version", "weights_version"),
    ("evaluated version", "evaluated_version"),
    ("env steps", "env_steps"),
    ("samples consumed", "samples_consumed"),
    ("updates", "updates"),
    ("policy lag", "policy_lag"),
    ("live actors", "live_actors"),
    ("mass scale", "mass_scale"),
    ("curriculum stage", "curriculum_stage"),
    ("dropped", "dropped"),
)
EVAL_COLUMNS = (
    ("success", "success_rate"),
    ("fraction", "episode_fraction"),
    ("length s", "episode_length_s"),
    ("return", "return"),
    ("body mm", "body_pos_error_mm"),
    ("rel mm", "body_pos_error_relative_mm"),
    ("joint rad", "joint_angle_error_rad"),
    ("speed m/s", "speed_error_mps"),
    ("heading rad", "heading_error_rad"),
)
EVAL_TABLES = (
    ("at full mass", "eval"),
    ("at curriculum scale", "eval_at_curriculum_scale"),
    ("under one {force} N push per episode, full mass", "eval_under_push"),
)
CURVES = (
    ("return", "imitation return", "return"),
    ("episode_length_s", "episode length (s)", "length"),
    ("episode_fraction", "fraction of the episode survived", "fraction"),
    ("success_rate", "success rate", "success"),
    ("body_pos_error_mm", "body position error (mm, world)", "mm"),
    ("joint_angle_error_rad", "joint angle error (rad)", "rad"),
)


class NoAnswer(RuntimeError):
    """No evaluator answered the query."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the metrics command's options to parser."""
    parser.add_argument(
        "--connect",
        action="append",
        help=f"router endpoint (default {default_endpoint()}, the router of `bobmimic up`)",
    )
    parser.add_argument(
        "--run",
        help="run name (key prefix bobmimic/<run>); default: the one run on the router whose "
        "evaluator is up (the runs are listed when there are several)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON document")
    parser.add_argument("--plot", metavar="FILE.png", help="draw learning curves into FILE.png")
    parser.add_argument(
        "--run-dir",
        type=Path,
        help="plot from DIR/eval_history.jsonl instead of asking (a distilled policy folder: "
        "its DAgger rounds, from DIR/distill_history.json)",
    )
    parser.add_argument(
        "--compare",
        type=Path,
        nargs="+",
        metavar="RUN_DIR",
        help="with --plot: draw these runs' histories against env steps on shared axes",
    )
    parser.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for answers")


def query(
    connect: Sequence[str], run: str | None, name: str, timeout: float
) -> tuple[str, dict[str, Any]]:
    """Return (run, body of the metrics document `name` its evaluator serves); raise NoAnswer.

    Without a run name, the run is the only one on the router with a live evaluator.
    """
    try:
        login = credentials()  # read first: a missing password file is no missing router
    except ValueError as err:
        raise NoAnswer(str(err)) from None
    try:
        with ZenohBus(connect=list(connect), connect_timeout_s=timeout) as bus:
            run = run or find_run(bus, timeout)
            key = keys.metrics(run, name)
            answers = bus.get(key, timeout=timeout)
    except NoAnswer:
        raise
    except Exception as err:  # zenoh raises its ZError when no router is reachable
        raise NoAnswer(unreachable(connect, err, bool(login))) from None
    for data in answers:
        msg = validate("metrics", data)
        if msg is not None:
            return run, msg.payload["body"]
    raise NoAnswer(f"no evaluator answered on {key} within {timeout:g} s")


def unreachable(connect: Sequence[str], err: Exception, login: bool) -> str:
    """Return the one-line reason no session opened; with credentials, they may be the cause."""
    reason = f"no router reachable at {', '.join(connect)} ({type(err).__name__})"
    if login and isinstance(err, zenoh.ZError):  # a router refusing a login looks the same
        reason += (
            " (or the router refused these credentials: check BOBMIMIC_ZENOH_USER / "
            "BOBMIMIC_ZENOH_PASSWORD(_FILE))"
        )
    return reason


def find_run(bus: ZenohBus, timeout: float) -> str:
    """Return the one run on the bus with a live evaluator; raise NoAnswer listing the runs."""
    try:
        return choose_run(live_runs(bus, timeout=min(timeout, 2.0)), needs="evaluator")
    except RunChoiceError as err:
        raise NoAnswer(str(err)) from None


def _cell(v: Any) -> str:
    """Format one value for the table."""
    if v is None:
        return "-"
    if isinstance(v, float) and v.is_integer():  # counters travel as floats: 1420, not 1.42e+03
        return str(int(v))
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.0f}"
    if isinstance(v, dict):
        return ", ".join(f"{k}={n}" for k, n in v.items()) or "0"
    return str(v)


def format_table(doc: dict[str, Any]) -> str:
    """Return the metrics document as a readable table: system figures, then per motion."""
    lines = [f"{label:<18} {_cell(doc.get(name))}" for label, name in SYSTEM_ROWS]
    for title, group in EVAL_TABLES:
        figures = doc.get(group) or {}
        if not figures:
            continue
        columns = [(h, n) for h, n in EVAL_COLUMNS if any(n in f for f in figures.values())]
        width = max(len("motion"), *map(len, figures))
        force = next(iter(figures.values())).get("push_force_n")
        title = title.format(force=_cell(force))
        lines += ["", f"evaluation {title}"]
        lines.append(" ".join([f"{'motion':<{width}}", *(f"{h:>11}" for h, _ in columns)]))
        for motion, figs in figures.items():
            cells = (f"{_cell(figs.get(n)):>11}" for _, n in columns)
            lines.append(" ".join([f"{motion:<{width}}", *cells]))
    if not doc.get("eval"):
        lines += ["", "no evaluation yet"]
    return "\n".join(lines)


def read_history(path: Path) -> list[dict[str, Any]]:
    """Return the evaluations in a history file (or a run directory holding one)."""
    path = RunDir(path).eval_history if path.is_dir() else path
    if not path.exists():
        raise FileNotFoundError(f"no evaluation history at {path}")
    return load_history(path)


def _x_axis(history: list[dict[str, Any]]) -> tuple[list[float], str]:
    """Return env steps as the x values, or weights versions where steps are unknown."""
    steps = [entry.get("env_steps") for entry in history]
    if all(isinstance(s, (int, float)) for s in steps):
        return [float(s) for s in steps], "env steps"
    return [float(entry["evaluated_version"]) for entry in history], "weights version"


def _series(
    history: list[dict[str, Any]], motion: str, name: str, group: str = "eval"
) -> list[float]:
    """Return one figure of one motion over the history (NaN where it is missing)."""
    values = [(entry.get(group) or {}).get(motion, {}).get(name) for entry in history]
    return [float("nan") if v is None else float(v) for v in values]


def _push_force(history: list[dict[str, Any]], motion: str) -> float | None:
    """Return the force of the pushed evaluations of one motion in the history, if any."""
    for entry in reversed(history):
        force = (entry.get("eval_under_push") or {}).get(motion, {}).get("push_force_n")
        if force is not None:
            return force
    return None


def _panel(ax: Any, history: list[dict[str, Any]], x: list[float], curve: tuple[str, ...]) -> None:
    """Draw one figure per motion on ax, with the mass scale on a twin axis."""
    name, title, ylabel = curve
    for motion in sorted({m for entry in history for m in entry.get("eval", {})}):
        (line,) = ax.plot(x, _series(history, motion, name), marker=".", label=motion)
        if name == "body_pos_error_mm":
            relative = _series(history, motion, "body_pos_error_relative_mm")
            ax.plot(x, relative, "--", color=line.get_color(), label=f"{motion} root-relative")
        force = _push_force(history, motion) if name == "success_rate" else None
        if force is not None:
            pushed = _series(history, motion, name, "eval_under_push")
            label = f"{motion} under one {_cell(force)} N push"
            ax.plot(x, pushed, "--", marker=".", color=line.get_color(), label=label)
    scale = [entry.get("mass_scale") for entry in history]
    twin = ax.twinx()
    twin.step(x, [float("nan") if s is None else s for s in scale], "k:", where="post", alpha=0.5)
    twin.set_ylim(0.0, 1.05)
    twin.set_ylabel("mass scale (dotted)", color="0.4")
    ax.set_title(title)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small")


def _save(fig: Any, out_path: str | Path) -> Path:
    """Lay a figure out, write it as a PNG at ``out_path`` and close it; return the path."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out = Path(out_path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_history(history: list[dict[str, Any]], out_path: str | Path) -> Path:
    """Draw learning curves (one line per motion, mass scale on a twin axis) into a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, xlabel = _x_axis(history)
    fig, axes = plt.subplots(2, 3, figsize=(15, 8), sharex=True)
    for ax, curve in zip(axes.flat, CURVES, strict=True):
        _panel(ax, history, x, curve)
    for ax in axes[-1]:
        ax.set_xlabel(xlabel)
    fig.suptitle(f"evaluation at full mass over {len(history)} evaluations")
    return _save(fig, out_path)


TRAINING_CURVES = (
    ("ppo/train_episode_length", "training episode length (steps)"),
    ("ppo/train_episode_return", "training episode return"),
    ("ppo/approx_kl", "approximate KL per update"),
    ("ppo/explained_variance", "value explained variance"),
)


def plot_training(run_dir: str | Path, out_path: str | Path) -> Path | None:
    """Draw the learner's TensorBoard curves (vs env steps) into a PNG; None without events."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    folder = RunDir(run_dir).tb
    if not folder.is_dir():
        return None
    events = EventAccumulator(str(folder), size_guidance={"scalars": 0})
    events.Reload()
    tags = set(events.Tags().get("scalars", []))
    if not tags:
        return None
    fig, axes = plt.subplots(1, len(TRAINING_CURVES), figsize=(18, 3.6))
    for ax, (tag, title) in zip(axes, TRAINING_CURVES, strict=True):
        if tag in tags:
            points = events.Scalars(tag)
            ax.plot([p.step / 1e6 for p in points], [p.value for p in points], lw=1)
        ax.set_title(title)
        ax.set_xlabel("env steps (millions)")
        ax.grid(alpha=0.3)
    return _save(fig, out_path)


COMPARE_CURVES = ("episode_length_s", "return", "success_rate", "body_pos_error_mm")


def plot_comparison(histories: dict[str, list[dict[str, Any]]], out_path: str | Path) -> Path:
    """Draw several runs' evaluations (one line per run and motion) against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    titles = {name: title for name, title, _ in CURVES}
    fig, axes = plt.subplots(1, len(COMPARE_CURVES), figsize=(20, 4.2))
    for ax, name in zip(axes, COMPARE_CURVES, strict=True):
        for label, history in histories.items():
            x = [float(entry.get("env_steps", float("nan"))) / 1e6 for entry in history]
            for motion in sorted({m for entry in history for m in entry.get("eval", {})}):
                ax.plot(x, _series(history, motion, name), label=f"{label} ({motion})")
        ax.set_title(titles[name])
        ax.set_xlabel("env steps (millions)")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    fig.suptitle("evaluation at full mass, runs compared at equal env steps")
    return _save(fig, out_path)


def plot_distill(history: list[dict[str, Any]], out_path: str | Path, control_dt: float) -> Path:
    """Draw `bobmimic distill`'s rounds into a PNG: the student's action and value losses, and
    the mean length of the episodes that it ended in each round, per motion."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rounds = [entry["round"] for entry in history]
    fig, (losses, lengths) = plt.subplots(1, 2, figsize=(12, 4))
    for name in ("action_loss", "value_loss"):
        losses.semilogy(rounds, [entry[name] for entry in history], label=name.replace("_", " "))
    losses.set_title("regression on the teachers' labels")
    for motion in sorted({m for entry in history for m in entry["episode_steps"]}):
        ended = [entry for entry in history if motion in entry["episode_steps"]]
        seconds = [entry["episode_steps"][motion] * control_dt for entry in ended]
        lengths.plot([entry["round"] for entry in ended], seconds, marker=".", lw=1, label=motion)
    lengths.set_title("mean length of the student's episodes ended in each round (s)")
    for ax in (losses, lengths):
        ax.set_xlabel("DAgger round")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    fig.suptitle(f"distillation over {len(history)} rounds")
    return _save(fig, out_path)


def _plot_distilled(folder: RunDir, args: argparse.Namespace) -> int:
    """Plot a distilled policy folder's rounds (it has no evaluation history)."""
    try:
        rounds = json.loads(folder.distill_history.read_text())
        control_dt = json.loads(folder.config("learner").read_text())["env"]["control_dt"]
        out = plot_distill(rounds, args.plot, control_dt)
    except (ValueError, KeyError, TypeError) as err:  # JSONDecodeError is a ValueError
        raise NoAnswer(f"{folder.root} holds no readable distillation rounds ({err!r})") from err
    if args.json:
        print(json.dumps({"plot": str(out), "distill_rounds": len(rounds)}))
    else:
        print(f"wrote {out} ({len(rounds)} distillation rounds)")
    return 0


def _plot(args: argparse.Namespace, connect: list[str]) -> int:
    if args.compare:
        histories = {path.name: read_history(path) for path in args.compare}
        empty = [name for name, history in histories.items() if not history]
        if empty:
            raise NoAnswer(f"no evaluation yet in {', '.join(empty)}: nothing to compare")
        out = plot_comparison(histories, args.plot)
        print(f"wrote {out} ({', '.join(f'{n}: {len(h)}' for n, h in histories.items())})")
        return 0
    if args.run_dir:
        folder = RunDir(args.run_dir)
        if folder.distill_history.is_file() and not folder.eval_history.exists():
            return _plot_distilled(folder, args)
        history = read_history(args.run_dir)
    else:
        history = query(connect, args.run, "history", args.timeout)[1].get("history", [])
    if not history:
        raise NoAnswer("the history holds no evaluation yet: nothing to plot")
    out = plot_history(history, args.plot)
    training = None
    if args.run_dir:  # the learner's own curves sit beside the history in the run directory
        training = plot_training(args.run_dir, out.with_name(f"{out.stem}_training{out.suffix}"))
    if args.json:
        extra = {"training_plot": str(training)} if training else {}
        print(json.dumps({"plot": str(out), "evaluations": len(history), **extra}))
    else:
        also = f" and {training} (the learner's training curves)" if training else ""
        print(f"wrote {out} ({len(history)} evaluations){also}")
    return 0


def main(args: argparse.Namespace) -> int:
    """Print the evaluator's latest metrics (table or JSON), or plot its history."""
    connect = [args.connect] if isinstance(args.connect, str) else args.connect
    connect = connect or [default_endpoint()]
    try:
        if args.compare and not args.plot:
            raise NoAnswer("--compare draws a plot: add --plot FILE.png")
        if args.plot:
            return _plot(args, connect)
        run, doc = query(connect, args.run, "latest", args.timeout)
    except (NoAnswer, FileNotFoundError) as err:
        print(f"bobmimic metrics: {err}", file=sys.stderr)
        return 1
    print(
        json.dumps(doc, indent=2, sort_keys=True)
        if args.json
        else f"{'run':<18} {run}\n{format_table(doc)}"
    )
    return 0
