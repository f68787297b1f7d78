"""The `bobmimic` command line: one entry point, one subcommand per job (DESIGN section 2).

The top of the import graph: it may import every service module and `shared`; nothing imports
it. Each service or user command lives in its own module with ``add_arguments(parser)`` and
``main(args)`` (`SERVICES`); the small ones are handled here. ``python -m services.cli`` is the
same as the ``bobmimic`` console script.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Callable
from pathlib import Path

from shared.assets import AssetError

Handler = Callable[[argparse.Namespace], int]
POLICY_ARGUMENT = "policy folder (policies/*), run directory, checkpoints folder, ckpt-*.json"
"""What `play` and `export` accept as a policy (`shared.policy.load_policy`)."""


def _assets_flag(parser: argparse.ArgumentParser) -> None:
    """Add the shared --assets flag."""
    parser.add_argument(
        "--assets",
        metavar="DIR",
        help="assets directory with deepmimic/ and bob/ (default: $BOBMIMIC_ASSETS, "
        "else ../shared/assets next to the repository)",
    )


def cmd_retarget(args: argparse.Namespace) -> int:
    """Retarget a clip onto Bob; render it beside the humanoid, save it, print its figures."""
    from shared.motion.clip import load_clip
    from shared.motion.retarget import build_reference

    clip = load_clip(args.motion, args.assets)
    reference = build_reference(clip, limit_ik=args.limit_ik, mend=args.mend_seam)
    if args.save:
        reference.save(args.save)
    if args.out:
        from shared.motion.render import write_media
        from shared.motion.replay import midpoint_target, render_replay, replay_poses

        model, poses = replay_poses(clip, reference, args.assets, cycles=args.cycles)
        images = render_replay(
            model,
            poses[:: args.stride],
            midpoint_target(model),
            args.width,
            args.height,
            quiet=args.json,
        )
        write_media(images, args.out, fps=1.0 / (reference.dt * args.stride))
    if args.json:
        print(json.dumps(reference.stats, indent=2))
    else:
        stats, seam = reference.stats, reference.stats["seam"]
        mended = (
            f"; seam mended between frames {seam['frame']} and {seam['frame'] + 1} (the pelvis' "
            f"step {seam['root_step_rad']:.2f} -> {seam['mended_root_step_rad']:.2f} rad, median "
            f"{seam['median_root_step_rad']:.2f})"
            if seam
            else ""
        )
        print(
            f"{stats['motion']}: {stats['frames']} frames, {stats['duration_s']:.2f} s, "
            f"loop={stats['loop']}; 3-hinge error {stats['max_rotation_error_rad']:.1e} rad, "
            f"ankle projection {stats['ankle_projection_error_rad']:.3f} rad, "
            f"{100 * stats['limit_violation_fraction']:.1f} % of angles clamped, "
            f"feet: penetration {1000 * stats['foot_penetration_m']:.1f} mm, "
            f"float {1000 * stats['foot_float_m']:.1f} mm; FK vs MuJoCo "
            f"{stats['fk_agreement_m']:.1e} m"
            + mended
            + (f"; wrote {args.out}" if args.out else "")
        )
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    """Run a trained policy and render it, or show it live in MuJoCo's viewer."""
    from services.play import GHOST_PLACES, PlayPush, display_problem, play, render_policy, view
    from shared.policy import PolicyError

    try:
        push = None
        if args.push is not None:
            push = PlayPush(args.push, args.push_at, args.push_toward)
        if args.viewer:
            if push is not None:
                print(
                    "bobmimic play: --push is for --out or a printed episode, not --viewer",
                    file=sys.stderr,
                )
                return 2
            problem = display_problem()
            if problem:
                print(
                    f"bobmimic play --viewer: {problem}; render a video with --out FILE.mp4",
                    file=sys.stderr,
                )
                return 2
            view(args.checkpoint, args.motion, args.mass_scale, ghost_offset=args.ghost_offset)
            return 0
        if args.out:
            summary = render_policy(
                args.checkpoint,
                args.motion,
                args.out,
                args.seconds,
                ghost=args.ghost != "none",
                width=args.width,
                height=args.height,
                ghost_offset=GHOST_PLACES.get(args.ghost, 0.0),
                mass_scale=args.mass_scale,
                progress=None if args.json else "render",
                stride=args.stride,
                push=push,
            )
        else:
            summary = play(
                args.checkpoint, args.motion, args.seconds, None, args.mass_scale, push=push
            )
    except PolicyError as error:
        print(f"bobmimic play: {error}", file=sys.stderr)
        return 2
    print(
        json.dumps(summary, indent=2)
        if args.json
        else f"{summary['motion']}: {summary['seconds']:.1f} s "
        f"({'fell' if summary['fell'] else 'did not fall'}), return {summary['return']:.1f}, "
        f"body error {summary['body_pos_error_mm']:.0f} mm, policy v{summary['version']}"
        + (
            f", pushed {push.newtons:.0f} N toward {push.toward_deg:.0f} deg at {push.at_s:g} s"
            if push
            else ""
        )
        + (f"; wrote {summary['out']} and {summary['summary_file']}" if args.out else "")
    )
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """Export a policy as ONNX (normaliser inside) and check it against torch."""
    from shared.export import export
    from shared.policy import PolicyError

    try:
        summary = export(args.policy, args.onnx, args.motion, args.steps)
    except PolicyError as error:
        print(f"bobmimic export: {error}", file=sys.stderr)
        return 2
    print(
        json.dumps(summary, indent=2)
        if args.json
        else f"wrote {summary['onnx']} ({summary['bytes']} bytes, policy v{summary['version']}): "
        f"obs [batch, {summary['obs'][1]}] -> action [batch, {summary['action'][1]}]; "
        f"onnxruntime vs torch on {summary['checked_observations']} observations of "
        f"{', '.join(summary['checked_motions'])}: max |difference| "
        f"{summary['max_abs_difference']:.1e}"
    )
    return 0


def cmd_model(args: argparse.Namespace) -> int:
    """Regenerate Bob's committed MJCF from the `.rbs`."""
    from shared.robot.mjcf import main

    main((["--assets", args.assets] if args.assets else []) + ["--out", args.out])
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """Run a Zenoh router (the eclipse-zenoh wheel itself) until interrupted."""
    import signal
    import threading
    from pathlib import Path

    from shared.wire.bus import start_router

    extra = json.loads(Path(args.config).read_text()) if args.config else {}
    if args.connect:  # mesh with other routers (past one machine)
        extra["connect/endpoints"] = args.connect
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with start_router(args.listen, extra=extra) as router:
        print(f"bobmimic router listening on {', '.join(router.endpoints)}", flush=True)
        stop.wait()
    return 0


def _service(module: str) -> Handler:
    """Return a handler that runs ``services.<module>``'s main with the parsed arguments."""

    def handler(args: argparse.Namespace) -> int:
        import importlib

        return importlib.import_module(f"services.{module}").main(args)

    return handler


SERVICES = {
    "curriculum": (
        "curriculum.service",
        "run the mass-curriculum service",
        "Track episode lengths and announce mass-scale stages (paper 3.6).",
    ),
    "up": (
        "up",
        "run everything locally: router, learner, curriculum, evaluator, actors",
        "Start the whole system on this machine (DESIGN section 2) and show a live status.",
    ),
    "learner": (
        "learner.service",
        "run the PPO learner service",
        "Consume trajectory chunks, train PPO, broadcast weights, checkpoint.",
    ),
    "actor": (
        "actor.service",
        "run one stateless actor process",
        "Run Bob rollouts with the latest weights and publish trajectory chunks.",
    ),
    "evaluator": (
        "evaluator.service",
        "run the evaluator service",
        "Evaluate each new policy and answer metric queries (Zenoh and Prometheus).",
    ),
    "evaluate": (
        "evaluate",
        "evaluate a trained policy offline",
        "Run deterministic evaluation episodes of a policy folder or run directory (full "
        "mass, random start phase, optional pushes) and print the evaluator's figures.",
    ),
    "rescue": (
        "rescue",
        "could the pushed episodes a policy fails have been saved by any actions?",
        "Replay each pushed evaluation episode a policy fails and search, by the cross-entropy "
        "method, for offsets to its actions over a window from the push's start that carry the "
        "episode to its end under the evaluator's rule: a rescue shows the push can be caught by "
        "Bob's body from there, so what is missing is the policy's.",
    ),
    "starts": (
        "starts",
        "which part of a reset state a policy cannot start from",
        "Roll a policy out from an early phase and start episodes at the asked phases from the "
        "clip's state, from Bob's own state, and from his own state with one part (root, "
        "driven or held joints; angles or velocities) taken from the clip's: how long each "
        "lasted shows which part a failing start phase cannot be started from.",
    ),
    "distill": (
        "distill",
        "one skill-selector policy from single-skill teachers",
        "Train a policy over several motions (the skill one-hot in its state) by DAgger from "
        "one trained policy per motion; write it as a policy folder that PPO can go on from.",
    ),
    "metrics": (
        "evaluator.client",
        "ask the evaluator for the latest metrics",
        "Print the evaluator's latest figures, as a table or JSON, or plot the history.",
    ),
    "gallery": (
        "gallery",
        "regenerate the README's gallery of shipped policies",
        "For every policies/* folder and motion: a GIF with the reference ghost, the "
        "evaluator's figures and the training command, written to docs/gallery.md and between "
        "the README's gallery markers.",
    ),
}


def cmd_bench(args: argparse.Namespace) -> int:
    """Run the benchmarks and print their figures (ratios measured in this run)."""
    from services.bench import run_benchmarks
    from services.bench.walk import KeepRunsExists

    candidates = [shlex.split(flags) for flags in args.candidate]
    if candidates and "time-to-walk" not in args.parts:
        raise SystemExit("bobmimic bench: --candidate is for time-to-walk; name that part")
    try:
        results = run_benchmarks(
            args.parts or None,
            args.quick,
            candidates,
            walk_limit_s=60.0 * args.walk_minutes,
            keep_runs=Path(args.keep_runs) if args.keep_runs else None,
            actor_envs=args.actor_envs,
        )
    except KeepRunsExists as error:
        raise SystemExit(f"bobmimic bench: {error}") from None
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser, every subcommand with its options."""
    parser = argparse.ArgumentParser(
        prog="bobmimic",
        description="Teach the Bob biped to imitate DeepMimic motion clips with PPO, as a "
        "distributed system over Eclipse Zenoh.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    retarget = sub.add_parser(
        "retarget",
        help="replay a clip on Bob beside the DeepMimic humanoid",
        description="Retarget a DeepMimic clip onto Bob (Table 1 mapping, hinge decomposition, "
        "leg-length scaling) and render, save or report it.",
    )
    retarget.add_argument("--motion", default="walk", help="clip name, e.g. walk, run, jump")
    retarget.add_argument(
        "--out", metavar="FILE", help="render to .mp4/.gif (video) or .png (sheet)"
    )
    retarget.add_argument("--save", metavar="FILE.npz", help="write the reference trajectory")
    retarget.add_argument("--json", action="store_true", help="print the retarget figures as JSON")
    retarget.add_argument(
        "--limit-ik",
        action="store_true",
        help="solve the frames past Bob's joint limits by whole-body IK instead of clamping them "
        "(what env.limit_ik does for the motions it names)",
    )
    retarget.add_argument(
        "--mend-seam",
        action="store_true",
        help="spread the clip's largest frame-to-frame jump, where its halves were stitched, over "
        "0.2 s on each side first (what env.mend_seams does for the motions it names)",
    )
    retarget.add_argument("--cycles", type=int, default=1, help="loops of a wrap clip to render")
    retarget.add_argument("--stride", type=int, default=2, help="render every Nth control step")
    retarget.add_argument("--width", type=int, default=480, help="frame width in pixels")
    retarget.add_argument("--height", type=int, default=320, help="frame height in pixels")
    _assets_flag(retarget)
    retarget.set_defaults(handler=cmd_retarget)

    play = sub.add_parser(
        "play",
        help="run a trained policy and render it",
        description="Run a policy (a policy folder, a run directory, its checkpoints/ folder or "
        "an exported .onnx file) deterministically; print how long Bob lasted and render a video "
        "with the reference pose as a ghost and the figures on the frames (and in FILE.json "
        "beside it).",
    )
    play.add_argument("checkpoint", help=f"{POLICY_ARGUMENT} or exported .onnx")
    play.add_argument("--motion", help="which of the policy's motions (default: drawn)")
    play.add_argument("--out", metavar="FILE", help="render to .mp4/.gif or a .png sheet")
    play.add_argument("--seconds", type=float, default=10.0, help="longest episode to run")
    play.add_argument("--mass-scale", type=float, default=1.0, help="mass scale to run at")
    play.add_argument("--json", action="store_true", help="print the summary as JSON")
    play.add_argument(
        "--push",
        type=float,
        metavar="NEWTONS",
        help="one 0.2 s horizontal push on the pelvis of this force (the evaluator's test; "
        "training's own random pushes are always off in play)",
    )
    play.add_argument(
        "--push-at", type=float, default=2.0, metavar="S", help="when the push starts (s)"
    )
    play.add_argument(
        "--push-toward",
        type=float,
        default=90.0,
        metavar="DEG",
        help="the push's direction against Bob's heading: 0 ahead, 90 to his left",
    )
    play.add_argument(
        "--ghost",
        choices=("over", "beside", "none"),
        default="over",
        help="draw the reference pose as a translucent ghost over Bob, beside him, or not",
    )
    play.add_argument(
        "--stride", type=int, default=2, help="control steps per frame (2: 30 frames a second)"
    )
    play.add_argument("--width", type=int, default=640, help="frame width in pixels")
    play.add_argument("--height", type=int, default=360, help="frame height in pixels")
    play.add_argument(
        "--viewer", action="store_true", help="run live in MuJoCo's viewer (needs a display)"
    )
    play.set_defaults(handler=cmd_play)

    export = sub.add_parser(
        "export",
        help="export a policy as ONNX, normaliser inside",
        description="Write the actor's deterministic mean action as an ONNX graph (input obs "
        "[batch, obs_dim] float32, output action [batch, act_dim]) with the running observation "
        "normaliser and clip baked in and the observation table in its metadata; then check it "
        "in onnxruntime against torch on observations of the policy driving the environment.",
    )
    export.add_argument("policy", help=POLICY_ARGUMENT)
    export.add_argument("--onnx", required=True, metavar="FILE", help="the .onnx file to write")
    export.add_argument(
        "--motion",
        action="append",
        help="motion whose observations the check uses (repeatable; default: all the policy's)",
    )
    export.add_argument("--steps", type=int, default=100, help="control steps checked per motion")
    export.add_argument("--json", action="store_true", help="print the summary as JSON")
    export.set_defaults(handler=cmd_export)

    model = sub.add_parser("model", help="regenerate Bob's MJCF from bob.rbs")
    model.add_argument("--out", default=None, help="output file (default: the committed model)")
    _assets_flag(model)
    model.set_defaults(handler=cmd_model)

    router = sub.add_parser("router", help="run a Zenoh router (for compose and multi-machine)")
    router.add_argument(
        "--listen",
        action="append",
        default=None,
        help="endpoint to listen on (repeatable; default tcp/0.0.0.0:7447)",
    )
    router.add_argument(
        "--config",
        metavar="FILE.json",
        help="extra Zenoh config as a JSON map of path -> value (auth, ACL)",
    )
    router.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="another router to mesh with (repeatable), e.g. tcp/MAIN_HOST:7447",
    )
    router.set_defaults(handler=cmd_router)

    import importlib

    for name, (module, summary, description) in SERVICES.items():
        service = sub.add_parser(name, help=summary, description=description)
        importlib.import_module(f"services.{module}").add_arguments(service)
        service.set_defaults(handler=_service(module))

    bench = sub.add_parser(
        "bench",
        help="measure speed as ratios to raw physics",
        description="Benchmarks of DESIGN section 7, measured in one run on this machine.",
    )
    bench.add_argument(
        "parts",
        nargs="*",
        metavar="PART",
        help="parts to run: physics env learner actor system (default: these five; with actor, "
        "learner and system also the ceiling ratio), and time-to-walk (only when named: the "
        "README's main command until the evaluator's walk success reaches 0.9, up to "
        "--walk-minutes), "
        "sb3 (only when named: stable-baselines3 PPO on 16 SubprocVecEnv workers, the seed's "
        "stack; with system also the ratio of up's rate to it) and device (only when named: "
        "PPO samples/s on cuda at update sizes 8,192, 32,768 and 131,072)",
    )
    bench.add_argument(
        "--candidate",
        metavar="FLAGS",
        action="append",
        default=[],
        help="with time-to-walk: learner flags to measure against the main command, e.g. "
        '"--lr 6e-4" (one quoted string; repeat for more; the main command runs first, then '
        "again with each one's flags after --learner-args, and every run's figures and each "
        "candidate's ratios to the first are printed); --actor-set FIELD=VALUE, --evaluator-set "
        "FIELD=VALUE, --curriculum and --curriculum-set FIELD=VALUE among them go to up, e.g. "
        '"--actor-set noise_correlation=0.5"',
    )
    bench.add_argument(
        "--walk-minutes",
        type=float,
        default=20.0,
        help="time-to-walk gives up on a run after this many minutes (default 20)",
    )
    bench.add_argument(
        "--keep-runs",
        metavar="DIR",
        help="time-to-walk keeps each run's directory under DIR (a new folder): DIR/baseline, "
        "DIR/candidate-1, ..., for `metrics --plot --run-dir` and TensorBoard",
    )
    bench.add_argument(
        "--actor-envs",
        type=int,
        metavar="N",
        help="environments in the actor part's process (default: an actor's own, 32); more "
        "share the batch's numpy work among more physics",
    )
    bench.add_argument("--quick", action="store_true", help="shorter timings, for smoke tests")
    bench.add_argument("--json", action="store_true", help="print one JSON document")
    bench.set_defaults(handler=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the `bobmimic` command line."""
    args = build_parser().parse_args(argv)
    if args.command == "router" and not args.listen:
        args.listen = ["tcp/0.0.0.0:7447"]
    if getattr(args, "out", "") is None and args.command == "model":
        from shared.robot.mjcf import MODEL_PATH

        args.out = str(MODEL_PATH)
    try:
        return args.handler(args)
    except AssetError as error:
        print(f"bobmimic: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
