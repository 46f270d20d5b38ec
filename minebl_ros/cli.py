"""`minebl`: run the pipeline, or run it on the simulator and score it (demo)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from minebl_ros.pipeline import NODES, Pipeline, apply_local_dds_defaults, default_param_files, scenario_setup


class CliError(Exception):
    """A user-facing failure: printed as one line, exit code 1, no traceback."""


def _pipeline(args: argparse.Namespace, nodes=NODES) -> Pipeline:
    files, overrides = scenario_setup(args.scenario) if args.scenario else (default_param_files(), {})
    if args.params:
        files = [Path(p) for p in args.params]
    log_dir = Path(args.log_dir) if getattr(args, "log_dir", None) else None
    return Pipeline(param_files=files, overrides=overrides, nodes=nodes, log_dir=log_dir)


def cmd_run(args: argparse.Namespace) -> int:
    nodes = [n for n in NODES if not (args.no_camera and n == "camera_node")]
    pipe = _pipeline(args, nodes)
    pipe.start()
    print(f"running {', '.join(nodes)} (ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}); Ctrl-C stops")
    try:
        deadline = time.monotonic() + args.duration if args.duration > 0 else None
        while deadline is None or time.monotonic() < deadline:
            dead = pipe.dead()
            if dead:
                raise CliError(f"node exited: {dead}")
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        pipe.stop()
    return 0


def _bag_pipeline(args: argparse.Namespace) -> tuple[Pipeline, float, object]:
    """The pipeline without camera_node, parameterised from what the bag recorded, and its player."""
    import yaml

    from minebl_ros.bag.reader import BagError, bag_info, read_anchor_map
    from minebl_ros.ros.player import BagPlayer

    bag = Path(args.bag)
    try:
        info = bag_info(bag)
        amap = read_anchor_map(bag)
    except BagError as exc:
        raise CliError(str(exc)) from exc
    if amap is None:
        raise CliError(f"bag '{bag}' records no anchor map on /minebl/anchors; pass --params with one")
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    anchors_file = log_dir / "bag_anchors.yaml"
    anchors_file.write_text(
        yaml.safe_dump(
            {
                "/**": {
                    "ros__parameters": {
                        "anchor_ids": list(amap.ids),
                        "anchor_positions": [float(x) for x in amap.positions.reshape(-1)],
                        "anchor_radius": float(amap.radius),
                    }
                }
            }
        )
    )
    scenario = args.scenario or info.custom_data.get("minebl.scenario")
    files, overrides = scenario_setup(scenario) if scenario else ([], {})
    overrides.pop("camera_node", None)
    files = [anchors_file, default_param_files()[1]] if not args.params else [Path(p) for p in args.params]
    if "ranging_node" not in overrides:
        raise CliError(f"bag '{bag}' names no scenario; pass --scenario for its dock pose")
    pipe = Pipeline(param_files=files, overrides=overrides, nodes=NODES[1:], log_dir=log_dir)

    def player(ctx):
        return BagPlayer(bag, rate=args.rate, exclude=["/minebl/anchors"], context=ctx)

    duration = info.duration_ns * 1e-9 / args.rate + 60.0
    return pipe, duration, player


def cmd_demo(args: argparse.Namespace) -> int:
    from minebl_ros.core.metrics import MetricsError, summarize
    from minebl_ros.ros.live import LiveRunError, run_live

    if args.bag:
        pipe, duration, player = _bag_pipeline(args)
        print(f"demo: 3 nodes as processes over DDS, fed by bag '{args.bag}' at {args.rate:g}x")
    else:
        pipe, duration, player = _pipeline(args), args.duration, None
        scenario = args.scenario or "default"
        print(f"demo: {len(NODES)} nodes as processes over DDS, scenario '{scenario}', {args.duration:.0f} s")
    try:
        run = run_live(pipe, duration, player_factory=player)
    except LiveRunError as exc:
        raise CliError(str(exc)) from exc
    try:
        summary = summarize(run.errors, run.yaw_errors)
    except MetricsError as exc:
        raise CliError(
            f"no localization to score: {exc} ({run.poses} poses, {run.frames} ground-truth poses; "
            f"node logs in {args.log_dir})"
        ) from exc
    print(f"localization error vs ground truth: {summary.format()}")
    latency = "n/a for a bag" if args.bag else f"{1000 * np.median(run.latencies):.0f} ms"
    print(
        f"availability: {summary.count} poses for {run.frames} frames "
        f"({summary.count / max(run.frames, 1):.0%}); "
        f"latency camera-to-pose median {latency}; "
        f"mean position NEES {np.mean(run.nees) / 3:.2f}; node exit codes {run.exit_codes}"
    )
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from minebl_ros.bench import run

    return run(Path(args.out))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="minebl", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--params", action="append", help="parameter file (repeatable; default: the bundled ones)")
        sp.add_argument("--scenario", default=None, help="simulator scenario name or YAML path")
        sp.add_argument("--log-dir", default="log/minebl", help="directory for the node logs")

    run = sub.add_parser("run", help="run the pipeline, one process per node")
    common(run)
    run.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: until Ctrl-C)")
    run.add_argument(
        "--no-camera", action="store_true", help="leave out camera_node (a real RealSense driver feeds it)"
    )
    run.set_defaults(func=cmd_run)

    demo = sub.add_parser("demo", help="run the pipeline on the simulator and print the localization error")
    common(demo)
    demo.add_argument("--duration", type=float, default=20.0, help="seconds to run (live simulator)")
    demo.add_argument("--bag", default=None, help="play this bag in place of camera_node (e.g. bags/tunnel)")
    demo.add_argument("--rate", type=float, default=1.0, help="bag playback speed factor")
    demo.set_defaults(func=cmd_demo)

    sub.add_parser("sim-bag", help="write a simulator scenario to a rosbag2 MCAP bag (minebl sim-bag --help)")

    bench = sub.add_parser("bench", help="benchmarks -> BENCHMARKS.md and bench/results.json")
    bench.add_argument("--out", default=".", help="directory to write BENCHMARKS.md and bench/ into")
    bench.set_defaults(func=cmd_bench)
    return p


PASSTHROUGH = {"sim-bag": "minebl_ros.bag.simbag"}
"""Subcommands whose arguments belong to the module that implements them."""


def main(argv: list[str] | None = None) -> int:
    apply_local_dds_defaults(os.environ)
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in PASSTHROUGH:
        import importlib

        module = importlib.import_module(PASSTHROUGH[argv[0]])
        return module.main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (CliError, FileNotFoundError, ValueError) as exc:
        print(f"minebl {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
