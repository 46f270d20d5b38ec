"""`minebl`: run the pipeline, run it on the simulator or a bag and score it (demo, eval), play and record bags."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from minebl_ros.core.errors import MineblError
from minebl_ros.launch.pipeline import NODES, Pipeline, apply_local_dds_defaults, default_param_files, scenario_setup

if TYPE_CHECKING:
    from minebl_ros.evaluate import BagRun, ReplayInputs


EXIT_ERROR = 1
"""Exit code of a command that failed on a fault it can name (MineblError): one line, no traceback."""


class CliError(MineblError, ValueError):
    """A bad combination of options: printed as one line, exit code EXIT_ERROR."""


def one_line(exc: BaseException) -> str:
    """An error's message on one line (a YAML parser's message spans several)."""
    return " ".join(str(exc).split())


def _pipeline(args: argparse.Namespace, nodes=NODES) -> Pipeline:
    files, overrides = scenario_setup(args.scenario) if args.scenario else (default_param_files(), {})
    if args.params:
        files = [Path(p) for p in args.params]
    log_dir = Path(args.log_dir) if getattr(args, "log_dir", None) else None
    return Pipeline(param_files=files, overrides=overrides, nodes=nodes, log_dir=log_dir)


def _interrupt(*_: object) -> None:
    raise KeyboardInterrupt


def cmd_run(args: argparse.Namespace) -> int:
    from minebl_ros.launch.supervisor import RestartPolicy, Supervisor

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


def _replay_inputs(args: argparse.Namespace, bag: Path) -> ReplayInputs:
    """evaluate.replay_inputs from the command line's --params, --anchors, --camera-ns and --remap."""
    from minebl_ros.evaluate import replay_inputs

    inputs = replay_inputs(
        bag,
        params=[Path(p) for p in args.params] if args.params else None,
        anchors=Path(args.anchors) if getattr(args, "anchors", None) else None,
        camera_ns=getattr(args, "camera_ns", None),
        remaps=getattr(args, "remap", None),
    )
    print(f"{args.command}: {inputs.source.note()}", flush=True)
    return inputs


def _check_rate(rate: float) -> None:
    if not 0.1 <= rate <= 10.0:
        raise CliError(f"--rate must be within 0.1 and 10, got {rate:g}")


def _bag_run(args: argparse.Namespace, inputs: ReplayInputs | None = None) -> BagRun:
    """evaluate.bag_pipeline from the command line: the pipeline without camera_node, and its player."""
    from minebl_ros.evaluate import bag_pipeline

    _check_rate(args.rate)
    inputs = inputs if inputs is not None else _replay_inputs(args, Path(args.bag))
    return bag_pipeline(
        inputs,
        Path(args.log_dir),
        rate=args.rate,
        params=[Path(p) for p in args.params] if args.params else None,
        scenario=args.scenario,
        note=lambda m: print(f"{args.command}: {m}", flush=True),
    )


def cmd_demo(args: argparse.Namespace) -> int:
    from minebl_ros.core.metrics import MetricsError, summarize
    from minebl_ros.launch.live import run_live

    if args.bag:
        pipe, duration, player = _bag_run(args)
        print(f"demo: 3 nodes as processes over DDS, fed by bag '{args.bag}' at {args.rate:g}x")
    else:
        pipe, duration, player = _pipeline(args), args.duration, None
        scenario = args.scenario or "default"
        print(f"demo: {len(NODES)} nodes as processes over DDS, scenario '{scenario}', {args.duration:.0f} s")
    run = run_live(pipe, duration, player_factory=player)
    try:
        summary = summarize(run.errors, run.yaw_errors)
    except MetricsError as exc:
        raise CliError(
            f"no localization to score: {exc} ({run.poses} poses, {run.frames} ground-truth poses; "
            f"node logs in {args.log_dir})"
        ) from exc
    print(f"localization error vs ground truth: {summary.format()}")
    if run.pipeline_latencies.size:
        latency = f"image publication to pose median {1000 * np.median(run.pipeline_latencies):.1f} ms"
        if not args.bag:  # a bag's stamps are its recording's
            latency += f" (before it, the simulator's frame cost {1000 * np.median(run.camera_latencies):.0f} ms)"
    else:
        latency = "latency n/a (no colour image seen)"
    print(
        f"availability: {summary.count} poses for {run.frames} frames "
        f"({summary.count / max(run.frames, 1):.0%}); {latency}; "
        f"mean position NEES {np.mean(run.nees) / 3:.2f}; node exit codes {run.exit_codes}"
    )
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    from minebl_ros import replay
    from minebl_ros.bag.reader import bag_info
    from minebl_ros.launch.live import close_context, ros_context, spin_until
    from minebl_ros.ros.player import BagPlayer

    bag = replay.require_bag(Path(args.bag))
    remap = replay.topic_map(bag_info(bag).topics, args.camera_ns, args.remap)
    ctx, executor = ros_context()
    player = None
    try:
        player = BagPlayer(
            bag,
            remap=remap,
            with_anchors=args.with_anchors,
            rate=args.rate,
            loop=args.loop,
            topics=args.topics,
            clock=args.clock,
            start=args.start,
            duration=args.duration,
            progress=True,
            context=ctx,
        )
        executor.add_node(player)
        if player.skipped:
            print(f"play: {player.skipped_note()}", flush=True)
        print(
            f"play: {args.bag}, {len(player.qos)} topics at {args.rate:g}x"
            f"{' with /clock' if args.clock else ''}{' (looping)' if args.loop else ''}; Ctrl-C stops",
            flush=True,
        )
        player.start()
        try:
            spin_until(executor, player.done.is_set, None)
        except KeyboardInterrupt:
            print("play: interrupted")
        print(f"play: published {player.published} messages")
    finally:
        close_context(ctx, executor, [player])
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    from minebl_ros.launch.live import close_context, ros_context, spin_until
    from minebl_ros.ros.recorder import BagRecorder

    ctx, executor = ros_context()
    recorder = None
    stop = {"now": False}
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    try:
        recorder = BagRecorder(Path(args.out), topics=args.topics, context=ctx)
        executor.add_node(recorder)
        what = ", ".join(args.topics) if args.topics else "all topics"
        print(f"record: {what} -> {args.out}; Ctrl-C stops", flush=True)
        try:
            spin_until(executor, lambda: stop["now"], args.duration if args.duration > 0 else None)
        except KeyboardInterrupt:
            pass
        recorder.close()
        counts = ", ".join(f"{t} {n}" for t, n in sorted(recorder.counts.items())) or "nothing"
        print(f"record: wrote {recorder.total} messages to {args.out} ({counts})")
    finally:
        signal.signal(signal.SIGTERM, previous)
        close_context(ctx, executor, [recorder])
    return 0


def cmd_bag_reindex(args: argparse.Namespace) -> int:
    from minebl_ros.ros.recorder import reindex

    got = reindex(Path(args.bag), force=args.force)
    if not got.rebuilt:
        print(f"bag reindex: {args.bag} opens as it is ({got.total} messages); nothing to do (--force rebuilds)")
        return 0
    cut = "; the end of the file, cut off mid-record, was dropped" if got.truncated else ""
    print(f"bag reindex: rebuilt {args.bag}: {got.total} messages on {len(got.counts)} topics{cut}")
    return 0


EVAL_EXIT_BOUND = 3
"""Exit code of `minebl eval` when a bound is exceeded (1: the evaluation itself failed)."""


def cmd_eval(args: argparse.Namespace) -> int:
    """Evaluate into a fresh directory beside --out, moved into place only once complete: a failed
    run leaves an existing output directory as it was (its logs go to <out>.failed)."""
    import shutil
    import tempfile

    from minebl_ros.replay import require_bag

    bag = require_bag(Path(args.bag))
    _check_rate(args.rate)
    out = Path(args.out) if args.out else Path("eval") / bag.name
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    work.chmod(0o777 & ~umask)  # mkdtemp's 0700 would otherwise become the output directory's mode
    try:
        code = _eval_into(args, bag, work, out)
    except BaseException as exc:
        if not any(work.iterdir()):
            work.rmdir()
            raise
        failed = out.with_name(out.name + ".failed")
        shutil.rmtree(failed, ignore_errors=True)
        work.rename(failed)
        if isinstance(exc, MineblError):
            kept = f"{out} is as it was" if out.exists() else f"nothing written to {out}"
            raise CliError(f"{exc} ({kept}; this run's files are in {failed})") from exc
        raise
    old = out.with_name(f".{out.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if out.exists():
        out.rename(old)
    work.rename(out)
    shutil.rmtree(old, ignore_errors=True)
    shutil.rmtree(out.with_name(out.name + ".failed"), ignore_errors=True)
    return code


def _eval_into(args: argparse.Namespace, bag: Path, work: Path, out: Path) -> int:
    """The evaluation with every file written under work (summary paths name out, where it lands)."""
    from minebl_ros import evaluate as ev

    mode = "offline" if args.offline else "live"
    inputs = _replay_inputs(args, bag)
    truth = ev.ground_truth_source(
        bag, args.truth_topic, args.truth_frame, Path(args.truth_file) if args.truth_file else None
    )
    data = ev.bag_ground_truth(bag, inputs.remap, truth)
    data.truth_max_gap_ns = int(args.truth_max_gap * 1e9)
    if not data.frames:
        raise CliError(f"bag '{bag}' has no camera frames to replay")
    params = [Path(p) for p in args.params] if args.params else None
    if args.offline:
        t0 = time.monotonic()
        setup = ev.offline_setup(inputs, params, args.scenario)
        data.poses, data.targets, data.range_frames = ev.run_offline_bag(bag, setup, remap=inputs.remap)
        wall = time.monotonic() - t0
    else:
        args.log_dir = str(work / "logs")
        wall = ev.eval_live(data, _bag_run(args, inputs), work, domain_id=args.domain_id)
    summary = ev.evaluate(data, name=bag.name, mode=mode)
    summary["wall_time_s"] = wall
    summary["anchor_map"] = inputs.source.note()
    if not args.offline:
        summary["recorded"] = str(out / "recorded")
    ev.write_report(summary, work)
    print(f"eval ({mode}) of {bag}: " + ev.format_summary(summary).replace("\n", "\n  "))
    print(f"wrote {out / 'summary.json'}, {out / 'error_cdf.png'}, {out / 'error_over_time.png'}")
    failures = ev.check_bounds(summary, args.max_median, args.max_p95)
    if failures:
        print(f"minebl eval: FAIL {bag.name} ({mode}): " + "; ".join(failures), file=sys.stderr)
        return EVAL_EXIT_BOUND
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="minebl", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    def bag_topics(sp: argparse.ArgumentParser) -> None:
        sp.add_argument(
            "--camera-ns", default=None, help="the bag's camera namespace, e.g. /d455 (played as /camera/camera)"
        )
        sp.add_argument(
            "--remap", action="append", default=None, metavar="FROM:=TO", help="play bag topic FROM as TO (repeatable)"
        )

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
    demo.add_argument("--anchors", default=None, help="anchor map file: parameter YAML or CSV id,x,y,z[,sigma]")
    bag_topics(demo)
    demo.set_defaults(func=cmd_demo)

    play = sub.add_parser("play", help="publish a rosbag2 bag on its topics, paced by its recorded times")
    play.add_argument("bag", help="bag directory (MCAP or sqlite3)")
    play.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    play.add_argument("--loop", action="store_true", help="play again from the start when done")
    play.add_argument("--clock", action="store_true", help="publish the bag's time on /clock (use_sim_time)")
    play.add_argument("--topics", nargs="+", default=None, help="play only these topics")
    play.add_argument("--start", type=float, default=0.0, help="skip this many seconds of the bag")
    play.add_argument("--duration", type=float, default=None, help="play this many seconds of the bag")
    play.add_argument(
        "--with-anchors", action="store_true", help="also play /minebl/anchors (left out unless named in --topics)"
    )
    bag_topics(play)
    play.set_defaults(func=cmd_play)

    record = sub.add_parser("record", help="record live topics to a rosbag2 MCAP bag")
    record.add_argument("out", help="bag directory to create (must not exist)")
    record.add_argument("--topics", nargs="+", default=None, help="topics to record (default: all that appear)")
    record.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: Ctrl-C)")
    record.set_defaults(func=cmd_record)

    bag = sub.add_parser("bag", help="bag tools").add_subparsers(dest="bag_command", required=True)
    reidx = bag.add_parser("reindex", help="rebuild a killed recording's index and metadata.yaml from its MCAP")
    reidx.add_argument("bag", help="bag directory (written by minebl record)")
    reidx.add_argument("--force", action="store_true", help="rebuild even when the bag opens")
    reidx.set_defaults(func=cmd_bag_reindex)

    ev = sub.add_parser("eval", help="replay a bag through the nodes, record and score them against ground truth")
    ev.add_argument("bag", help="bag directory with camera topics (and ground truth to score against)")
    ev.add_argument("--params", action="append", help="parameter file (repeatable; default: from the bag)")
    ev.add_argument("--scenario", default=None, help="scenario for the dock pose (default: the bag's)")
    ev.add_argument("--out", default=None, help="output directory (default: eval/<bag name>)")
    ev.add_argument("--max-median", type=float, default=None, help="fail when the median position error (m) exceeds")
    ev.add_argument("--max-p95", type=float, default=None, help="fail when the p95 position error (m) exceeds")
    ev.add_argument("--offline", action="store_true", help="run the core pipeline in-process, without DDS")
    ev.add_argument("--rate", type=float, default=1.0, help="playback speed factor (live)")
    ev.add_argument(
        "--clock", action="store_true", help="accepted for compatibility: live eval always runs on the bag clock"
    )
    ev.add_argument("--domain-id", type=int, default=None, help="ROS domain id for the run (default: environment)")
    ev.add_argument("--anchors", default=None, help="anchor map file: parameter YAML or CSV id,x,y,z[,sigma]")
    bag_topics(ev)
    ev.add_argument(
        "--truth-topic",
        default=None,
        help="ground truth topic: PoseStamped, PoseWithCovarianceStamped, Odometry, or TF with --truth-frame",
    )
    ev.add_argument("--truth-frame", default=None, help="the robot's TF child frame (of map) on --truth-topic (/tf)")
    ev.add_argument("--truth-file", default=None, help="ground truth CSV: stamp_ns,x,y,z[,qx,qy,qz,qw]")
    ev.add_argument(
        "--truth-max-gap",
        type=float,
        default=0.2,
        help="interpolate truth between samples at most this far apart (s); else pair within 1 ms",
    )
    ev.set_defaults(func=cmd_eval)

    sub.add_parser("sim-bag", help="write a simulator scenario to a rosbag2 MCAP bag (minebl sim-bag --help)")
    sub.add_parser("survey", help="extend the anchor map from drives: new balls and distractors (minebl survey --help)")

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
    except MineblError as exc:
        print(f"minebl {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
