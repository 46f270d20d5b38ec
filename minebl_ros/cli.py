"""`minebl`: run the pipeline, run it on the simulator or a bag and score it (demo, eval), play and record bags."""

from __future__ import annotations

import argparse
import os
import signal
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


def _interrupt(*_: object) -> None:
    raise KeyboardInterrupt


def cmd_run(args: argparse.Namespace) -> int:
    from minebl_ros.ros.supervisor import RestartPolicy, Supervisor

    nodes = [n for n in NODES if not (args.no_camera and n == "camera_node")]
    pipe = _pipeline(args, nodes)
    pipe.warm_spares = not args.no_spares
    sup = Supervisor(pipe, RestartPolicy(max_s=args.max_backoff), log=lambda m: print(m, flush=True))
    signal.signal(signal.SIGTERM, _interrupt)
    sup.start()
    running = ", ".join(f"{n} (pid {pid})" for n, pid in sup.pids().items())
    print(f"running {running}; ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}; Ctrl-C stops", flush=True)
    try:
        deadline = time.monotonic() + args.duration if args.duration > 0 else None
        while deadline is None or time.monotonic() < deadline:
            sup.poll()
            time.sleep(0.02)  # poll period of the supervisor (not a synchronisation)
    except KeyboardInterrupt:
        pass
    finally:
        sup.stop()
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
    if not bag.exists():
        raise CliError(f"bag '{bag}' does not exist")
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
    # The bag's anchor map first, so a --params file with a map of its own overrides it.
    files = [anchors_file, *([default_param_files()[1]] if not args.params else [Path(p) for p in args.params])]
    if "ranging_node" not in overrides and not args.params:
        raise CliError(f"bag '{bag}' names no scenario; pass --scenario for its dock pose (or --params)")
    clock = bool(getattr(args, "clock", False))
    if clock:
        for node in NODES[1:]:
            overrides.setdefault(node, {})["use_sim_time"] = "true"
    pipe = Pipeline(param_files=files, overrides=overrides, nodes=NODES[1:], log_dir=log_dir)

    def player(ctx):
        return BagPlayer(bag, rate=args.rate, exclude=["/minebl/anchors"], clock=clock, context=ctx)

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


def _spin_until_done(executor, done, duration: float | None) -> None:
    deadline = time.monotonic() + duration if duration else None
    while not done() and (deadline is None or time.monotonic() < deadline):
        executor.spin_once(timeout_sec=0.1)


def _ros_context():
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    ctx = Context()
    rclpy.init(args=[], context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    return ctx, SingleThreadedExecutor(context=ctx)


def _close_context(ctx, executor, nodes) -> None:
    import rclpy

    for n in nodes:
        if n is not None:
            executor.remove_node(n)
            n.destroy_node()
    executor.shutdown()
    rclpy.try_shutdown(context=ctx)


def cmd_play(args: argparse.Namespace) -> int:
    from minebl_ros.bag.types import BagError
    from minebl_ros.ros.player import BagPlayer, PlayerError

    ctx, executor = _ros_context()
    player = None
    try:
        try:
            player = BagPlayer(
                Path(args.bag),
                rate=args.rate,
                loop=args.loop,
                topics=args.topics,
                clock=args.clock,
                start=args.start,
                duration=args.duration,
                progress=True,
                context=ctx,
            )
        except (PlayerError, BagError) as exc:
            raise CliError(str(exc)) from exc
        executor.add_node(player)
        print(
            f"play: {args.bag}, {len(player.qos)} topics at {args.rate:g}x"
            f"{' with /clock' if args.clock else ''}{' (looping)' if args.loop else ''}; Ctrl-C stops",
            flush=True,
        )
        player.start()
        try:
            _spin_until_done(executor, player.done.is_set, None)
        except KeyboardInterrupt:
            print("play: interrupted")
        print(f"play: published {player.published} messages")
    finally:
        _close_context(ctx, executor, [player])
    return 0


def cmd_record(args: argparse.Namespace) -> int:

    from minebl_ros.ros.recorder import BagRecorder, RecorderError

    ctx, executor = _ros_context()
    recorder = None
    stop = {"now": False}
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    try:
        try:
            recorder = BagRecorder(Path(args.out), topics=args.topics, context=ctx)
        except RecorderError as exc:
            raise CliError(str(exc)) from exc
        executor.add_node(recorder)
        what = ", ".join(args.topics) if args.topics else "all topics"
        print(f"record: {what} -> {args.out}; Ctrl-C stops", flush=True)
        try:
            _spin_until_done(executor, lambda: stop["now"], args.duration if args.duration > 0 else None)
        except KeyboardInterrupt:
            pass
        recorder.close()
        counts = ", ".join(f"{t} {n}" for t, n in sorted(recorder.counts.items())) or "nothing"
        print(f"record: wrote {recorder.total} messages to {args.out} ({counts})")
    finally:
        signal.signal(signal.SIGTERM, previous)
        _close_context(ctx, executor, [recorder])
    return 0


def _param_value(files: list[Path], node: str, key: str):
    """A parameter as the node would get it from these files (later files and node sections win)."""
    import yaml

    value = None
    for f in files:
        doc = yaml.safe_load(Path(f).read_text()) or {}
        for section in ("/**", node, f"/{node}"):
            params = (doc.get(section) or {}).get("ros__parameters") or {}
            if key in params:
                value = params[key]
    return value


def _offline_setup(args: argparse.Namespace, bag: Path):
    import ast

    from minebl_ros.bag.reader import bag_info, read_anchor_map
    from minebl_ros.core.transforms import Transform
    from minebl_ros.evaluate import OfflineSetup

    info = bag_info(bag)
    amap = read_anchor_map(bag)
    if amap is None:
        raise CliError(f"bag '{bag}' records no anchor map on /minebl/anchors")
    scenario = args.scenario or info.custom_data.get("minebl.scenario")
    files, overrides = scenario_setup(scenario) if scenario else ([], {})
    files = [default_param_files()[1]] if not args.params else [Path(p) for p in args.params]
    initial = _param_value(files, "ranging_node", "initial_pose")
    if "ranging_node" in overrides:
        initial = ast.literal_eval(overrides["ranging_node"]["initial_pose"])
    if initial is None:
        raise CliError(f"bag '{bag}' names no scenario; pass --scenario for its dock pose (or --params)")
    cib = _param_value(files, "ranging_node", "camera_in_base")
    if cib is None and "minebl.camera_in_base" in info.custom_data:
        cib = [float(x) for x in info.custom_data["minebl.camera_in_base"].split()]
    min_score = _param_value(files, "detector_node", "min_score")
    return OfflineSetup(
        anchors=amap,
        initial_pose=Transform.from_xyzquat([float(x) for x in initial]),
        camera_in_base=Transform.from_xyzquat([float(x) for x in cib]),
        min_score=0.2 if min_score is None else float(min_score),
    )


EVAL_EXIT_BOUND = 3
"""Exit code of `minebl eval` when a bound is exceeded (1: the evaluation itself failed)."""


def cmd_eval(args: argparse.Namespace) -> int:
    from minebl_ros import evaluate as ev
    from minebl_ros.bag.types import BagError

    bag = Path(args.bag)
    if not bag.exists():
        raise CliError(f"bag '{bag}' does not exist")
    out = Path(args.out) if args.out else Path("eval") / bag.name
    out.mkdir(parents=True, exist_ok=True)
    mode = "offline" if args.offline else "live"
    try:
        data = ev.bag_ground_truth(bag)
        if not data.frames:
            raise CliError(f"bag '{bag}' has no camera frames to replay")
        if args.offline:
            t0 = time.monotonic()
            data.poses, data.targets, data.range_frames = ev.run_offline_bag(bag, _offline_setup(args, bag))
            wall = time.monotonic() - t0
        else:
            wall = _eval_live(args, bag, out, data)
    except BagError as exc:
        raise CliError(str(exc)) from exc
    summary = ev.evaluate(data, name=bag.name, mode=mode)
    summary["wall_time_s"] = wall
    if not args.offline:
        summary["recorded"] = str(out / "recorded")
    ev.write_report(summary, out)
    print(f"eval ({mode}) of {bag}: " + ev.format_summary(summary).replace("\n", "\n  "))
    print(f"wrote {out / 'summary.json'}, {out / 'error_cdf.png'}, {out / 'error_over_time.png'}")
    failures = ev.check_bounds(summary, args.max_median, args.max_p95)
    if failures:
        print(f"minebl eval: FAIL {bag.name} ({mode}): " + "; ".join(failures), file=sys.stderr)
        return EVAL_EXIT_BOUND
    return 0


def _eval_live(args: argparse.Namespace, bag: Path, out: Path, data) -> float:
    import shutil

    from minebl_ros import evaluate as ev
    from minebl_ros.bag.reader import bag_info
    from minebl_ros.ros.player import PlayerError
    from minebl_ros.ros.recorder import RecorderError, ReplayError, replay_and_record

    args.log_dir = str(out / "logs")
    pipe, timeout, player_factory = _bag_pipeline(args)
    if getattr(args, "domain_id", None) is not None:
        from minebl_ros.pipeline import ros_env

        pipe.env = ros_env(args.domain_id)
    recorded = out / "recorded"
    if recorded.exists():
        shutil.rmtree(recorded)
    t0 = time.monotonic()
    try:
        player, recorder, codes = replay_and_record(
            pipe, player_factory, recorded, ev.OUTPUT_TOPICS, timeout, domain_id=getattr(args, "domain_id", None)
        )
    except (ReplayError, PlayerError, RecorderError) as exc:
        raise CliError(str(exc)) from exc
    wall = time.monotonic() - t0
    bad = {n: c for n, c in codes.items() if c != 0}
    if bad:
        raise CliError(f"node exit codes {bad} (logs in {args.log_dir})")
    data.poses, data.targets, data.range_frames = ev.recorded_outputs(recorded)
    data.latencies = [
        t_recv - player.frame_times[s]
        for t_recv, s in recorder.receive_times.get(ev.POSE_TOPIC, [])
        if s in player.frame_times
    ]
    bag_info(recorded)  # the recorded bag must be readable
    return wall


def cmd_bench(args: argparse.Namespace) -> int:
    from minebl_ros.bench import rerun, run

    return rerun(Path(args.out), args.only) if args.only else run(Path(args.out))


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
    run.add_argument(
        "--no-spares",
        action="store_true",
        help="keep no pre-imported spare process per node (saves memory; a restart then takes ~1 s longer)",
    )
    run.add_argument(
        "--max-backoff", type=float, default=10.0, help="longest wait (s) before restarting a node that keeps dying"
    )
    run.set_defaults(func=cmd_run)

    demo = sub.add_parser("demo", help="run the pipeline on the simulator and print the localization error")
    common(demo)
    demo.add_argument("--duration", type=float, default=20.0, help="seconds to run (live simulator)")
    demo.add_argument("--bag", default=None, help="play this bag in place of camera_node (e.g. bags/tunnel)")
    demo.add_argument("--rate", type=float, default=1.0, help="bag playback speed factor")
    demo.set_defaults(func=cmd_demo)

    play = sub.add_parser("play", help="publish a rosbag2 bag on its topics, paced by its recorded times")
    play.add_argument("bag", help="bag directory (MCAP or sqlite3)")
    play.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    play.add_argument("--loop", action="store_true", help="play again from the start when done")
    play.add_argument("--clock", action="store_true", help="publish the bag's time on /clock (use_sim_time)")
    play.add_argument("--topics", nargs="+", default=None, help="play only these topics")
    play.add_argument("--start", type=float, default=0.0, help="skip this many seconds of the bag")
    play.add_argument("--duration", type=float, default=None, help="play this many seconds of the bag")
    play.set_defaults(func=cmd_play)

    record = sub.add_parser("record", help="record live topics to a rosbag2 MCAP bag")
    record.add_argument("out", help="bag directory to create (must not exist)")
    record.add_argument("--topics", nargs="+", default=None, help="topics to record (default: all that appear)")
    record.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: Ctrl-C)")
    record.set_defaults(func=cmd_record)

    ev = sub.add_parser("eval", help="replay a bag through the nodes, record and score them against ground truth")
    ev.add_argument("bag", help="bag directory with camera topics (and ground truth to score against)")
    ev.add_argument("--params", action="append", help="parameter file (repeatable; default: from the bag)")
    ev.add_argument("--scenario", default=None, help="scenario for the dock pose (default: the bag's)")
    ev.add_argument("--out", default=None, help="output directory (default: eval/<bag name>)")
    ev.add_argument("--max-median", type=float, default=None, help="fail when the median position error (m) exceeds")
    ev.add_argument("--max-p95", type=float, default=None, help="fail when the p95 position error (m) exceeds")
    ev.add_argument("--offline", action="store_true", help="run the core pipeline in-process, without DDS")
    ev.add_argument("--rate", type=float, default=1.0, help="playback speed factor (live)")
    ev.add_argument("--clock", action="store_true", help="publish /clock from the bag (live)")
    ev.add_argument("--domain-id", type=int, default=None, help="ROS domain id for the run (default: environment)")
    ev.set_defaults(func=cmd_eval)

    sub.add_parser("sim-bag", help="write a simulator scenario to a rosbag2 MCAP bag (minebl sim-bag --help)")
    sub.add_parser("survey", help="extend the anchor map from drives: new balls and distractors (minebl survey --help)")

    bench = sub.add_parser("bench", help="benchmarks -> BENCHMARKS.md and bench/results.json")
    bench.add_argument("--out", default=".", help="directory to write BENCHMARKS.md and bench/ into")
    bench.add_argument(
        "--only",
        default=None,
        metavar="SECTION",
        help="measure one section again (detection_heldout, ranging_denoise, transport_soak_dds, survey) into the"
        " existing bench/results.json",
    )
    bench.set_defaults(func=cmd_bench)
    return p


PASSTHROUGH = {"sim-bag": "minebl_ros.bag.simbag", "survey": "minebl_ros.survey_cli"}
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
