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


def cmd_demo(args: argparse.Namespace) -> int:
    from minebl_ros.core.metrics import MetricsError, summarize
    from minebl_ros.ros.live import LiveRunError, run_live

    scenario = args.scenario or "default"
    print(f"demo: {len(NODES)} nodes as processes over DDS, scenario '{scenario}', {args.duration:.0f} s")
    try:
        run = run_live(_pipeline(args), args.duration)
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
    print(
        f"availability: {summary.count} poses for {run.frames} frames "
        f"({summary.count / max(run.frames, 1):.0%}); "
        f"latency camera-to-pose median {1000 * np.median(run.latencies):.0f} ms; "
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
    demo.add_argument("--duration", type=float, default=20.0, help="seconds to run")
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
